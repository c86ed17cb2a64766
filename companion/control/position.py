"""Position stage: x, y, z channels → collective thrust and attitude references (paper eqs. 9–11).

In acceleration units and NED (z down; CONTROL.md §3), with the horizontal commands first rotated
from north/east into the heading frame of the reference yaw ψ*:

.. math::

    v_f = \\cos ψ^* v_x + \\sin ψ^* v_y, \\qquad v_r = −\\sin ψ^* v_x + \\cos ψ^* v_y

    θ^* = \\arctan\\frac{−v_f \\cos φ}{g − v_z}, \\qquad φ^* = \\arctan\\frac{v_r}{g − v_z},
    \\qquad u = \\frac{m (g − v_z)}{\\cos φ \\cos θ}

with the measured φ, θ (at ψ* = 0 this is the paper's eq. 10–11 exactly; the paper's z points up).
Guards: ``g − v_z ≥ margin``, ``|φ*|, |θ*| ≤ tilt_max``, ``u ∈ [u_min, u_max]``. What was actually
commanded after those limits is turned back into accelerations and reported to the channels, so
their observers predict with the true input and their integrators freeze while limited.

:attr:`PositionStage.vertical_demand` is the last step's vertical command as a signed share of its limit
(+1 the most upward it may ask, −1 the most downward): what the flight's limit-cycle guard watches for a
vertical swing (:class:`~companion.flight.safety.LimitCycleDetector`).
"""
from __future__ import annotations

import math
from collections import deque

from companion.control.config import ControllerConfig
from companion.control.registry import controller_kind
from companion.control.template import Channel
from mavlink_bridge.common.frames import TILT_COSINE_FLOOR, Quaternion, Vector3, quat_normalize, quat_rotate

__all__ = ["PositionStage", "make_channel"]


def make_channel(config: ControllerConfig, name: str, dt: float, wrap: bool = False) -> Channel:
    """The channel ``name`` (a :class:`ControllerConfig` field) built by the registered ``config.kind``."""
    kind = controller_kind(config.kind)
    return kind.make_channel(kind, config, getattr(config, name), dt, wrap)


class PositionStage:
    """The x, y, z channels and the virtual control of eqs. 9–11 (module docstring)."""

    __slots__ = ("x", "y", "z", "mass", "g", "tilt_max", "u_min", "u_max", "gz_min",
                 "thrust_saturated", "tilt_saturated", "vertical_demand", "_vz_limit", "observer_input",
                 "thrust_tau", "thrust_delay", "_u_cmd",
                 "_u_eff", "_a_prev", "_u_line", "_t_line")

    def __init__(self, config: ControllerConfig, dt: float) -> None:
        self.x = make_channel(config, "position_xy", dt)
        self.y = make_channel(config, "position_xy", dt)
        self.z = make_channel(config, "position_z", dt)
        self.mass = config.model.mass_kg
        self.g = config.model.gravity_m_s2
        self.tilt_max = config.tilt_max_rad
        self.u_min = config.limits.thrust_min_n
        self.u_max = config.limits.thrust_max_n
        self.gz_min = config.limits.vertical_accel_margin_m_s2
        self.thrust_saturated = False
        self.tilt_saturated = False
        self.vertical_demand = 0.0  # the last step's −v_z over the z channel's accel_limit, ±1 at a thrust limit
        self._vz_limit = config.position_z.accel_limit  # m/s²
        self.observer_input = config.resolved_observer_input(False) if config.use_observer else "commanded"
        self.thrust_tau = config.response.thrust_time_constant_s
        self.thrust_delay = config.response.round_trip_s
        self._u_line: deque[tuple[float, float]] = deque()  # (time s, thrust N) of the commands in the dead time
        self._t_line = 0.0  # the dead-time line's own clock, s
        self._u_cmd: float | None = None  # N, the last step's command after its limits (None: none since reset)
        self._u_eff = 0.0  # the thrust the observer believes the rotors produce now (first-order lag)
        self._a_prev: tuple[float, float, float] | None = None

    def reset(self) -> None:
        """Forget the thrust in flight: the first command after this is taken as what the rotors already
        produce (the vehicle in equilibrium, as the channels' ξ̂ = 0 assumes). Starting the lag from zero
        thrust made the observer read a hovering vehicle as held up by g: ξ̂_z swung upward, the thrust fell
        and heavy_550 dropped 0.11 m at every start."""
        self._u_line.clear()
        self._t_line = 0.0
        self._u_cmd = None
        self._u_eff = 0.0
        self._a_prev = None

    def carry_from(self, old: PositionStage, thrust_scale: float = 1.0) -> None:
        """Take over the flight ``old`` was flying (a retune in the air: this stage's config from here on).

        ``thrust_scale`` is how many of this stage's newtons one of ``old``'s is: the rotor output a
        command of ``u`` N gave is ``thrust_scale · u`` in the new thrust map's terms (a new map from an
        identified hover thrust: new max thrust ÷ old). The thrust in flight is rescaled, and each
        channel's ξ̂ moves by what the old model's realised acceleration ``a`` loses to the new one
        (eq. 7 run forward, NED: ``a = g e₃ + F`` with the thrust's part ``F`` scaled,
        ``Δξ̂ = a − (g e₃ + thrust_scale F) = (1 − thrust_scale) F``): a vehicle the old map had
        hovering on ξ̂ hovers on the new map with ξ̂ = 0, at the same normalised thrust. ``a`` is the last
        period's realised acceleration, or the channels' commands for the ``commanded`` input."""
        k = thrust_scale
        self._u_line = deque((t, k * u) for t, u in old._u_line)
        self._t_line = old._t_line
        self._u_cmd = None if old._u_cmd is None else k * old._u_cmd
        self._u_eff = k * old._u_eff
        g = self.g
        a = old._a_prev if old._a_prev is not None else (old.x.v_applied, old.y.v_applied, old.z.v_applied)
        force = (a[0], a[1], a[2] - g)  # m/s², the thrust's part of the acceleration in the old model
        a_new = (k * force[0], k * force[1], g + k * force[2])
        self._a_prev = None if old._a_prev is None else a_new
        for new_ch, old_ch, f, an in zip((self.x, self.y, self.z), (old.x, old.y, old.z), force, a_new):
            new_ch.carry_from(old_ch, (1.0 - k) * f, an)
        self.thrust_saturated = old.thrust_saturated
        self.tilt_saturated = old.tilt_saturated
        self.vertical_demand = old.vertical_demand

    def thrust_applied(self, thrust_n: float) -> None:
        """Report the thrust the rotors produce (N), when the caller knows it (the offline simulator)."""
        if math.isfinite(thrust_n):
            self._u_cmd = thrust_n

    def realised_acceleration(self, q_nb: Quaternion, thrust_n: float) -> tuple[float, float, float]:
        """NED acceleration (m/s²) that thrust ``thrust_n`` along body −z at attitude ``q_nb`` gives
        (eq. 7 run forward in its rigid-body form, NED: ``a = g e₃ − (u/m) R(q) e₃``)."""
        w, x, y, z = q_nb
        n2 = w * w + x * x + y * y + z * z
        k = thrust_n / (self.mass * n2)
        return (-k * 2.0 * (x * z + w * y), -k * 2.0 * (y * z - w * x), self.g - k * (n2 - 2.0 * (x * x + y * y)))

    def _observe(self, q_nb: Quaternion, specific_force_frd: Vector3 | None, dt: float) -> None:
        """Tell the channels' observers what the vehicle realised over the last period (observer_input)."""
        u = self._u_cmd
        if u is None:
            return
        if self.thrust_delay > 0.0:  # the thrust that acts now was commanded thrust_delay ago
            self._t_line += dt
            line = self._u_line
            line.append((self._t_line, u))
            # a command is one period old when it first acts; 1e-9: a dead time of whole periods is met exactly
            cutoff = self._t_line + dt - self.thrust_delay + 1e-9
            while len(line) > 1 and line[1][0] <= cutoff:
                line.popleft()
            u = line[0][1]
        tau = self.thrust_tau
        u_eff = u if tau <= 0.0 else self._u_eff + (1.0 - math.exp(-dt / tau)) * (u - self._u_eff)
        self._u_eff = u_eff
        # realised_acceleration(q_nb, u_eff), written out: this runs every step
        w, x, y, z = q_nb
        n2 = w * w + x * x + y * y + z * z
        k = u_eff / (self.mass * n2)
        ax, ay, az = -2.0 * k * (x * z + w * y), -2.0 * k * (y * z - w * x), self.g - k * (n2 - 2.0 * (x * x + y * y))
        prev = self._a_prev
        self._a_prev = (ax, ay, az)
        # the trapezoid over the period (the first step has no previous: the present alone)
        if prev is None:
            mx, my, mz = ax, ay, az
        else:
            mx, my, mz = 0.5 * (ax + prev[0]), 0.5 * (ay + prev[1]), 0.5 * (az + prev[2])
        if self.observer_input == "accelerometer" and specific_force_frd is not None:
            f = quat_rotate(quat_normalize(q_nb), specific_force_frd)
            # measured NED acceleration R(q) f + g e3, less the realised one: the disturbance itself
            self.x.observe(mx, f[0] - ax)
            self.y.observe(my, f[1] - ay)
            self.z.observe(mz, f[2] + self.g - az)
        else:
            self.x.observe(mx)
            self.y.observe(my)
            self.z.observe(mz)

    def update(self, pos: tuple[float, float, float], vel: tuple[float, float, float], roll: float,
               pitch: float, ref_pos: tuple[float, float, float], ref_vel: tuple[float, float, float],
               ref_acc: tuple[float, float, float], yaw_ref: float, dt: float,
               adapt: bool, q_nb: Quaternion = (1.0, 0.0, 0.0, 0.0),
               specific_force_frd: Vector3 | None = None) -> tuple[float, float, float]:
        """One step; returns ``(thrust_n, roll_ref_rad, pitch_ref_rad)``.

        ``pos``, ``vel`` NED (m, m/s); ``roll``, ``pitch`` measured (rad); references NED (m, m/s,
        m/s²); ``yaw_ref`` ψ* (rad); ``dt`` s; ``q_nb`` the measured attitude and ``specific_force_frd``
        the accelerometer (m/s², FRD), for the ``attitude`` and ``accelerometer`` observer inputs.
        """
        if self.observer_input != "commanded":
            self._observe(q_nb, specific_force_frd, dt)
        vx = self.x.update(pos[0], vel[0], ref_pos[0], ref_vel[0], ref_acc[0], dt, adapt)
        vy = self.y.update(pos[1], vel[1], ref_pos[1], ref_vel[1], ref_acc[1], dt, adapt)
        vz = self.z.update(pos[2], vel[2], ref_pos[2], ref_vel[2], ref_acc[2], dt, adapt)
        cy, sy = math.cos(yaw_ref), math.sin(yaw_ref)
        v_f = cy * vx + sy * vy
        v_r = -sy * vx + cy * vy
        g = self.g
        gz = g - vz
        if gz < self.gz_min:
            gz = self.gz_min
        cphi = math.cos(roll)
        ctilt = cphi * math.cos(pitch)
        floor = TILT_COSINE_FLOOR  # far from level: do not let 1/cos blow the thrust demand up
        if ctilt < floor:
            ctilt = floor
        if cphi < floor:
            cphi = floor
        pitch_ref = math.atan(-v_f * cphi / gz)
        roll_ref = math.atan(v_r / gz)
        tmax = self.tilt_max
        tilt_sat = False
        if pitch_ref > tmax:
            pitch_ref, tilt_sat = tmax, True
        elif pitch_ref < -tmax:
            pitch_ref, tilt_sat = -tmax, True
        if roll_ref > tmax:
            roll_ref, tilt_sat = tmax, True
        elif roll_ref < -tmax:
            roll_ref, tilt_sat = -tmax, True
        m = self.mass
        u = m * gz / ctilt
        thr_sat = False
        if u > self.u_max:
            u, thr_sat = self.u_max, True
        elif u < self.u_min:
            u, thr_sat = self.u_min, True
        self.thrust_saturated = thr_sat
        self.tilt_saturated = tilt_sat
        if thr_sat:
            self.vertical_demand = 1.0 if u == self.u_max else -1.0
        elif g - vz < self.gz_min:
            self.vertical_demand = -1.0  # the vertical margin: the most downward it may ask
        else:
            self.vertical_demand = -vz / self._vz_limit
        if self._u_cmd is None:  # the first command after a reset: the thrust already in flight (reset())
            self._u_eff = u
            self._u_line.append((self._t_line, u))
        self._u_cmd = u
        if thr_sat or tilt_sat or gz != g - vz:
            self._report_applied(u, ctilt, cphi, roll_ref, pitch_ref, cy, sy)
        return u, roll_ref, pitch_ref

    def _report_applied(self, u: float, ctilt: float, cphi: float, roll_ref: float, pitch_ref: float,
                        cy: float, sy: float) -> None:
        """Turn the limited (u, φ*, θ*) back into the accelerations they command (eq. 7 inverted)."""
        gz_applied = u * ctilt / self.mass
        a_f = -gz_applied * math.tan(pitch_ref) / cphi
        a_r = gz_applied * math.tan(roll_ref)
        self.x.apply(cy * a_f - sy * a_r)
        self.y.apply(sy * a_f + cy * a_r)
        self.z.apply(self.g - gz_applied)

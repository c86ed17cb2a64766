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
"""
from __future__ import annotations

import math

from companion.control.config import ControllerConfig
from companion.control.registry import controller_kind
from companion.control.template import Channel
from mavlink_bridge.common.frames import TILT_COSINE_FLOOR

__all__ = ["PositionStage", "make_channel"]


def make_channel(config: ControllerConfig, name: str, dt: float, wrap: bool = False) -> Channel:
    """The channel ``name`` (a :class:`ControllerConfig` field) built by the registered ``config.kind``."""
    kind = controller_kind(config.kind)
    return kind.make_channel(kind, config, getattr(config, name), dt, wrap)


class PositionStage:
    """The x, y, z channels and the virtual control of eqs. 9–11 (module docstring)."""

    __slots__ = ("x", "y", "z", "mass", "g", "tilt_max", "u_min", "u_max", "gz_min",
                 "thrust_saturated", "tilt_saturated")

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

    def update(self, pos: tuple[float, float, float], vel: tuple[float, float, float], roll: float,
               pitch: float, ref_pos: tuple[float, float, float], ref_vel: tuple[float, float, float],
               ref_acc: tuple[float, float, float], yaw_ref: float, dt: float,
               adapt: bool) -> tuple[float, float, float]:
        """One step; returns ``(thrust_n, roll_ref_rad, pitch_ref_rad)``.

        ``pos``, ``vel`` NED (m, m/s); ``roll``, ``pitch`` measured (rad); references NED (m, m/s,
        m/s²); ``yaw_ref`` ψ* (rad); ``dt`` s.
        """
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

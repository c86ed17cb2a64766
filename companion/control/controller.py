"""The controller's public API: thrust-and-attitude (split over MAVLink) and the full six-channel scheme.

:class:`ThrustAttitudeController` runs the x, y, z channels (position stage, eqs. 9–11) and returns
collective thrust (N), the attitude setpoint ``q_nb`` and a body-rate feed-forward: what a companion
sends over MAVLink while the vehicle's own inner loop tracks the attitude. The roll and pitch
references pass through a :class:`ReferenceModel` (bandwidth ``limits.attitude_reference_rad_s``),
so the setpoint, its rate feed-forward and the attitude channels' references are smooth and
consistent with each other. :class:`PaperController`
adds the φ, θ, ψ channels and the torque law of eq. 11: the paper's whole scheme, for the offline
simulator against the bundled plant.

Both take ``update(t, state, reference, dt)`` with NED position and velocity, ``q_nb`` and FRD body
rates. A step with non-finite inputs or a non-positive/non-finite ``dt`` changes nothing and returns
the last safe output; so does a step whose output would be non-finite. Each is counted in the status.
``dt`` is clamped to ``[dt_min, dt_max]``; learning and integrators freeze when it was out of range,
while disarmed, and while landed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.control.attitude import AttitudeStage
from companion.control.channel import ChannelStatus
from companion.control.config import ControllerConfig
from companion.control.position import PositionStage
from mavlink_bridge.common.frames import (
    TILT_COSINE_FLOOR,
    Quaternion,
    Vector3,
    euler_from_quat,
    euler_rates_to_body_rates,
    fold_roll_pitch_rates,
    quat_from_euler,
    wrap_pi,
)

__all__ = ["ReferenceModel", "VehicleState", "Reference", "ThrustAttitudeSetpoint", "TorqueCommand", "ControllerStatus",
           "ThrustAttitudeController", "PaperController", "hover_reference"]


class VehicleState(NamedTuple):
    """What the controller measures: NED position (m), NED velocity (m/s), ``q_nb``, FRD rates (rad/s)."""

    position_ned_m: Vector3
    velocity_ned_m_s: Vector3
    q_nb: Quaternion
    angular_velocity_frd_rad_s: Vector3 = (0.0, 0.0, 0.0)
    armed: bool = True
    landed: bool = False
    rotor_speed_sum_rad_s: float = 0.0  # Ω = ω1 − ω2 + ω3 − ω4, if the rotor speeds are known
    specific_force_frd_m_s2: Vector3 | None = None  # the accelerometer (FRD, m/s²; (0, 0, −g) at hover)


class Reference(NamedTuple):
    """Trajectory reference: NED position (m), velocity (m/s), acceleration (m/s²), yaw (rad), yaw rate (rad/s)."""

    position_ned_m: Vector3
    velocity_ned_m_s: Vector3 = (0.0, 0.0, 0.0)
    acceleration_ned_m_s2: Vector3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0


def hover_reference(north_m: float, east_m: float, altitude_m: float, yaw_rad: float = 0.0) -> Reference:
    """A hover reference at an altitude (m above the NED origin, i.e. ``z_ned = −altitude``)."""
    return Reference((north_m, east_m, -altitude_m), yaw_rad=yaw_rad)


class ThrustAttitudeSetpoint(NamedTuple):
    """Output of the position stage: what goes into SET_ATTITUDE_TARGET (before thrust normalisation)."""

    thrust_n: float
    q_nb: Quaternion
    body_rate_ff_frd_rad_s: Vector3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    held: bool  # True when this is the last safe output repeated (invalid input or output)


class TorqueCommand(NamedTuple):
    """Output of the six-channel scheme: collective thrust (N) and FRD body torques (N·m)."""

    thrust_n: float
    torque_frd_n_m: Vector3
    setpoint: ThrustAttitudeSetpoint


@dataclass(frozen=True, slots=True)
class ControllerStatus:
    """The controller's internals after its last step."""

    t_s: float
    channels: dict[str, ChannelStatus]
    thrust_saturated: bool
    tilt_saturated: bool
    invalid_input_events: int
    nonfinite_output_events: int
    dt_out_of_range_events: int


class ReferenceModel:
    r"""Critically damped second-order reference model (the tracking differentiator of ADRC).

    .. math::

        \ddot x = ω_r^2 (r − x) − 2 ω_r \dot x

    discretised exactly with a zero-order hold on ``r``, ``e^{A t} = e^{−ω t}[[1 + ωt, t],
    [−ω² t, 1 − ωt]]``. It turns the position stage's attitude references (rough whenever ξ̂ is)
    into a smooth angle, rate and acceleration for the attitude channels and the rate feed-forward:
    a differentiated raw reference made the D-term jump, and every jump put the rotors' lag into the
    attitude observers' ξ̂ (a limit cycle under turbulence).
    """

    __slots__ = ("omega", "x", "v", "_dt", "_m")

    def __init__(self, omega_rad_s: float) -> None:
        self.omega = omega_rad_s
        self.x = 0.0
        self.v = 0.0
        self._dt = -1.0
        self._m = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0)

    def reset(self, x: float, v: float = 0.0) -> None:
        self.x, self.v = x, v

    def update(self, r: float, dt: float) -> tuple[float, float, float]:
        """Advance ``dt`` s toward ``r``; returns the shaped value, its rate and its acceleration."""
        if dt != self._dt:
            w = self.omega
            e = math.exp(-w * dt)
            self._m = (e * (1.0 + w * dt), e * dt, -e * w * w * dt, e * (1.0 - w * dt),
                       1.0 - e * (1.0 + w * dt), w * w * dt * e)
            self._dt = dt
        m00, m01, m10, m11, g0, g1 = self._m
        x, v = self.x, self.v
        self.x = m00 * x + m01 * v + g0 * r
        self.v = m10 * x + m11 * v + g1 * r
        w = self.omega
        return self.x, self.v, w * w * (r - self.x) - 2.0 * w * self.v


class ThrustAttitudeController:
    """x, y, z channels → thrust (N), attitude setpoint ``q_nb`` and body-rate feed-forward.

    Parameters
    ----------
    config : ControllerConfig
        Kind (``pid | ladrc | bsnn``), gains, observer, networks, nominal model, limits.
    dt : float
        Nominal loop period, s (the observers are discretised for it; another dt recomputes them).

    Examples
    --------
    >>> ctl = ThrustAttitudeController(ControllerConfig(kind="bsnn"), dt=0.01)
    >>> sp = ctl.update(0.0, VehicleState((0, 0, -1), (0, 0, 0), (1, 0, 0, 0)),
    ...                 hover_reference(0, 0, 1.0), 0.01)
    >>> round(sp.thrust_n, 2)  # m g at hover with the default 0.65 kg
    6.38
    """

    def __init__(self, config: ControllerConfig, dt: float) -> None:
        config.check()
        self.config = config
        self.dt_nominal = dt
        self.position = PositionStage(config, dt)
        lim = config.limits
        self._dt_min, self._dt_max = lim.dt_min_s, lim.dt_max_s
        self._roll_ref = ReferenceModel(lim.attitude_reference_rad_s)
        self._pitch_ref = ReferenceModel(lim.attitude_reference_rad_s)
        self._ref_accel = (0.0, 0.0)
        self._ref_accel_prev: Vector3 | None = None
        resp = config.response
        on = resp.compensate_latency
        self._behind_s = resp.telemetry_delay_s if on else 0.0
        dead = (max(0.0, resp.attitude_delay_s - resp.telemetry_delay_s) if resp.attitude_delay_s > 0.0
                else resp.setpoint_delay_s)  # setpoint to the vehicle's own attitude, in its time
        # not the attitude loop's time constant: the setpoint's rate feed-forward (ArduCopter takes it, PX4 gets
        # it folded into the attitude, profiles.py) makes the vehicle follow the shaped reference without that
        # lag; counted again it made the vehicle run behind on a circle (readme_zoo: the calm circle 10-80 %,
        # turbulence 5-48 %, 25 % heavier 2-68 % more bsnn error with it, docs/controller.md)
        self._lead_s = (dead + 2.0 / lim.attitude_reference_rad_s
                        if on and resp.attitude_time_constant_s > 0.0 else 0.0)
        self._compensating = self._lead_s > 0.0 or self._behind_s > 0.0
        self._t = 0.0
        self.invalid_input_events = 0
        self.nonfinite_output_events = 0
        self.dt_out_of_range_events = 0
        m, g = config.model.mass_kg, config.model.gravity_m_s2
        self._last = ThrustAttitudeSetpoint(min(max(m * g, lim.thrust_min_n), lim.thrust_max_n),
                                            (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, True)
        self._started = False

    @property
    def started(self) -> bool:
        """Whether a first valid step has reset the channels from a measurement."""
        return self._started

    @property
    def attitude_reference_derivatives(self) -> tuple[float, float, float, float]:
        """The shaped roll and pitch references' rates (rad/s) and accelerations (rad/s²) of the last step."""
        a = self._ref_accel
        return self._roll_ref.v, self._pitch_ref.v, a[0], a[1]

    def attitude_without_rates(self, sp: ThrustAttitudeSetpoint) -> Quaternion:
        """``sp``'s attitude for a vehicle whose attitude loop takes an attitude and no roll or pitch rate
        feed-forward (PX4's offboard attitude setpoint drops them): ``sp.q_nb`` turned on by
        ``sp.body_rate_ff_frd_rad_s`` over :attr:`~companion.control.config.ResponseConfig.rate_fold_lead_s`
        (:func:`~mavlink_bridge.common.frames.fold_roll_pitch_rates`), what ``companion fly`` sends PX4. A
        loop that takes the rates (ArduCopter) flies ``sp.q_nb`` with them instead. Sent without either, the
        feed-forward is lost: in a simulator apart from the product's (:mod:`companion.offline.independent`) a
        5 rad/s attitude loop limit-cycled on the defaults (0.19–0.41 m, 36–41° of tilt on a calm 1 m
        circle that needs 7°), and flew at 0.019 m with this."""
        return fold_roll_pitch_rates(sp.q_nb, sp.body_rate_ff_frd_rad_s, self.config.response.rate_fold_lead_s)

    def reset(self, state: VehicleState) -> None:
        """Restart every channel from the measured state (observers at the measurement, ξ̂ = 0)."""
        roll, pitch, _ = euler_from_quat(state.q_nb)
        for axis, ch in enumerate((self.position.x, self.position.y, self.position.z)):
            ch.reset(state.position_ned_m[axis], state.velocity_ned_m_s[axis])
        self.position.reset()
        self._roll_ref.reset(roll)
        self._pitch_ref.reset(pitch)
        self._started = True

    def carry_from(self, old: ThrustAttitudeController, thrust_scale: float = 1.0) -> None:
        """Take over the flight ``old`` was flying, under this controller's config (a retune in the air,
        after an identification hover): bumpless, the estimates and learnt gains carried over, not reset.

        The channels and the thrust in flight: :meth:`PositionStage.carry_from` (``thrust_scale``: this
        config's newtons per one of ``old``'s, a new thrust map). The shaped attitude references continue
        from where they are, at this config's bandwidth; the event counters add up."""
        self.position.carry_from(old.position, thrust_scale)
        for new_ref, old_ref in ((self._roll_ref, old._roll_ref), (self._pitch_ref, old._pitch_ref)):
            new_ref.reset(old_ref.x, old_ref.v)
        self._ref_accel, self._ref_accel_prev = old._ref_accel, old._ref_accel_prev
        self._t, self._started = old._t, old._started
        self.invalid_input_events += old.invalid_input_events
        self.nonfinite_output_events += old.nonfinite_output_events
        self.dt_out_of_range_events += old.dt_out_of_range_events
        last = old._last
        self._last = last._replace(thrust_n=thrust_scale * last.thrust_n)

    def _check_dt(self, dt: float) -> tuple[float, bool]:
        if dt < self._dt_min or dt > self._dt_max:
            self.dt_out_of_range_events += 1
            return (self._dt_min if dt < self._dt_min else self._dt_max), False
        return dt, True

    @staticmethod
    def _finite_inputs(state: VehicleState, ref: Reference, dt: float) -> bool:
        p, v, q, w = state.position_ned_m, state.velocity_ned_m_s, state.q_nb, state.angular_velocity_frd_rad_s
        rp, rv, ra = ref.position_ned_m, ref.velocity_ned_m_s, ref.acceleration_ned_m_s2
        f = state.specific_force_frd_m_s2
        if f is not None and not math.isfinite(f[0] + f[1] + f[2]):
            return False
        total = (p[0] + p[1] + p[2] + v[0] + v[1] + v[2] + q[0] + q[1] + q[2] + q[3] + w[0] + w[1] + w[2]
                 + rp[0] + rp[1] + rp[2] + rv[0] + rv[1] + rv[2] + ra[0] + ra[1] + ra[2]
                 + ref.yaw_rad + ref.yaw_rate_rad_s + state.rotor_speed_sum_rad_s + dt)
        qn = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
        return math.isfinite(total) and dt > 0.0 and qn > 1e-6

    def _latency_compensated(self, ref: Reference, dt: float) -> Reference:
        """The reference the position stage should track, given the link's delays (``ResponseConfig``):
        position and velocity of ``telemetry_delay_s`` ago (what the delayed measurement is compared
        with), and the acceleration feed-forward ``lead`` ahead (second-order Taylor from the reference's
        own derivatives; the jerk from the last two accelerations)."""
        a = ref.acceleration_ned_m_s2
        prev = self._ref_accel_prev
        self._ref_accel_prev = a
        j = (0.0, 0.0, 0.0) if prev is None else ((a[0] - prev[0]) / dt, (a[1] - prev[1]) / dt, (a[2] - prev[2]) / dt)
        d, lead = self._behind_s, self._lead_s
        p, v = ref.position_ned_m, ref.velocity_ned_m_s
        return Reference((p[0] - d * v[0] + 0.5 * d * d * a[0], p[1] - d * v[1] + 0.5 * d * d * a[1],
                          p[2] - d * v[2] + 0.5 * d * d * a[2]),
                         (v[0] - d * a[0], v[1] - d * a[1], v[2] - d * a[2]),
                         (a[0] + lead * j[0], a[1] + lead * j[1], a[2] + lead * j[2]), ref.yaw_rad, ref.yaw_rate_rad_s)

    def _position_step(self, t: float, state: VehicleState, ref: Reference, dt: float,
                       roll: float, pitch: float) -> ThrustAttitudeSetpoint | None:
        """The position stage proper; ``None`` when its output was not finite."""
        dt, dt_ok = self._check_dt(dt)
        adapt = dt_ok and state.armed and not state.landed
        yaw_ref = ref.yaw_rad
        if self._compensating:
            ref = self._latency_compensated(ref, dt)
        u, roll_ref, pitch_ref = self.position.update(
            state.position_ned_m, state.velocity_ned_m_s, roll, pitch, ref.position_ned_m,
            ref.velocity_ned_m_s, ref.acceleration_ned_m_s2, yaw_ref, dt, adapt, state.q_nb,
            state.specific_force_frd_m_s2)
        roll_r, droll, ddroll = self._roll_ref.update(roll_ref, dt)
        pitch_r, dpitch, ddpitch = self._pitch_ref.update(pitch_ref, dt)
        if not math.isfinite(u + roll_r + pitch_r + droll + dpitch + ddroll + ddpitch):
            self.nonfinite_output_events += 1
            return None
        self._ref_accel = (ddroll, ddpitch)
        ff = euler_rates_to_body_rates(roll_r, pitch_r, droll, dpitch, ref.yaw_rate_rad_s)
        self._t = t
        return ThrustAttitudeSetpoint(u, quat_from_euler(roll_r, pitch_r, yaw_ref), ff,
                                      roll_r, pitch_r, yaw_ref, False)

    def update(self, t: float, state: VehicleState, reference: Reference, dt: float) -> ThrustAttitudeSetpoint:
        """One control step at time ``t`` (s) after ``dt`` (s); see the module docstring for the guards."""
        return self._update(t, state, reference, dt)[0]

    def _update(self, t: float, state: VehicleState, reference: Reference,
                dt: float) -> tuple[ThrustAttitudeSetpoint, Vector3]:
        """:meth:`update`, and the measured Euler angles it computed (for the six-channel scheme)."""
        if not self._finite_inputs(state, reference, dt):
            self.invalid_input_events += 1
            return self._held(), (0.0, 0.0, 0.0)
        if not self._started:
            self.reset(state)
        euler = euler_from_quat(state.q_nb)
        sp = self._position_step(t, state, reference, dt, euler[0], euler[1])
        if sp is None:
            return self._held(), euler
        self._last = sp
        return sp, euler

    def _held(self) -> ThrustAttitudeSetpoint:
        last = self._last
        return ThrustAttitudeSetpoint(last.thrust_n, last.q_nb, (0.0, 0.0, 0.0), last.roll_rad,
                                      last.pitch_rad, last.yaw_rad, True)

    def _channels(self) -> dict[str, ChannelStatus]:
        pos = self.position
        return {"x": pos.x.status, "y": pos.y.status, "z": pos.z.status}

    def status(self) -> ControllerStatus:
        """The status record of the last step (built on demand)."""
        pos = self.position
        return ControllerStatus(self._t, self._channels(), pos.thrust_saturated, pos.tilt_saturated,
                                self.invalid_input_events, self.nonfinite_output_events,
                                self.dt_out_of_range_events)


class PaperController:
    """The paper's full scheme: a :class:`ThrustAttitudeController` for the position stage, composed with
    φ, θ, ψ channels and the torque law of eq. 11.

    ``update`` returns a :class:`TorqueCommand` (thrust in N, FRD torques in N·m). Report what the
    mixer could produce with :meth:`apply_actuation` so that observers and integrators see the truth.
    """

    def __init__(self, config: ControllerConfig, dt: float) -> None:
        # its attitude loop is its own and fast: by default (the "auto"s) the position observers predict with
        # the commanded input, which compensates that loop's lag, and the networks learn on the error in the
        # loops' band, not on the attitude loop's own oscillation behind slow motors (docs/controller.md)
        own = config.for_own_attitude_loop()
        self.outer = ThrustAttitudeController(own, dt)
        self.config = config
        self.attitude = AttitudeStage(own, dt)
        lim = config.limits
        self._dt_min, self._dt_max = lim.dt_min_s, lim.dt_max_s
        self._yaw_unwrapped = 0.0
        last = self.outer._held()
        self._last_cmd = TorqueCommand(last.thrust_n, (0.0, 0.0, 0.0), last)

    @property
    def position(self) -> PositionStage:
        return self.outer.position

    @property
    def invalid_input_events(self) -> int:
        return self.outer.invalid_input_events

    @property
    def nonfinite_output_events(self) -> int:
        return self.outer.nonfinite_output_events

    @property
    def dt_out_of_range_events(self) -> int:
        return self.outer.dt_out_of_range_events

    def reset(self, state: VehicleState) -> None:
        self.outer.reset(state)
        roll, pitch, yaw = euler_from_quat(state.q_nb)
        rates = state.angular_velocity_frd_rad_s  # φ̇ ≈ ω_x, θ̇ ≈ ω_y, ψ̇ ≈ ω_z (paper, before eq. 7)
        self._yaw_unwrapped = yaw
        for ch, angle, rate in zip((self.attitude.roll, self.attitude.pitch, self.attitude.yaw),
                                   (roll, pitch, yaw), rates):
            ch.reset(angle, rate)

    def update(self, t: float, state: VehicleState, reference: Reference, dt: float) -> TorqueCommand:
        """One six-channel step; returns thrust and torques (the last safe ones on invalid input)."""
        outer = self.outer
        if not outer.started and outer._finite_inputs(state, reference, dt):
            self.reset(state)
        sp, (roll, pitch, yaw) = outer._update(t, state, reference, dt)
        if sp.held:  # invalid input or a non-finite position-stage output (counted there)
            return self._held_cmd()
        dt_c = min(max(dt, self._dt_min), self._dt_max)
        adapt = self._dt_min <= dt <= self._dt_max and state.armed and not state.landed
        yaw_c = self._yaw_unwrapped + wrap_pi(yaw - self._yaw_unwrapped)
        self._yaw_unwrapped = yaw_c
        # The paper's assumption before eq. 7: φ̇ ≈ ω_x, θ̇ ≈ ω_y, ψ̇ ≈ ω_z. Exact Euler rates (W_η⁻¹ ω)
        # put roll/pitch activity into the yaw channel's "acceleration" (q̇ sin φ, ...), which its
        # observer then cancelled with more yaw torque than the rotors have (30 % saturation in turbulence).
        rates = state.angular_velocity_frd_rad_s
        droll, dpitch, ddroll, ddpitch = outer.attitude_reference_derivatives
        tau = self.attitude.update((roll, pitch, yaw_c), rates, (sp.roll_rad, sp.pitch_rad, sp.yaw_rad),
                                   (droll, dpitch, reference.yaw_rate_rad_s), (ddroll, ddpitch, 0.0),
                                   state.rotor_speed_sum_rad_s, dt_c, adapt)
        if not math.isfinite(tau[0] + tau[1] + tau[2]):
            outer.nonfinite_output_events += 1
            return self._held_cmd()
        cmd = TorqueCommand(sp.thrust_n, tau, sp)
        self._last_cmd = cmd
        return cmd

    def apply_actuation(self, thrust_n: float, torque_frd_n_m: Vector3, roll_rad: float, pitch_rad: float) -> None:
        """Report the thrust (N) and torques (N·m) the rotors actually produce after their limits."""
        cmd = self._last_cmd
        self.position.thrust_applied(thrust_n)
        if abs(thrust_n - cmd.thrust_n) > 1e-6 * (1.0 + cmd.thrust_n):
            pos = self.position
            pos.thrust_saturated = True
            ctilt = max(math.cos(roll_rad) * math.cos(pitch_rad), TILT_COSINE_FLOOR)
            pos.z.apply(pos.g - thrust_n * ctilt / pos.mass)
        self.attitude.apply(torque_frd_n_m)

    def _held_cmd(self) -> TorqueCommand:
        last = self._last_cmd
        return TorqueCommand(last.thrust_n, (0.0, 0.0, 0.0), self.outer._held())

    def status(self) -> ControllerStatus:
        """The status record of the last step: the position stage's, with the attitude channels added."""
        st = self.outer.status()
        att = self.attitude
        st.channels.update(roll=att.roll.status, pitch=att.pitch.status, yaw=att.yaw.status)
        return st

"""The adaptive PID law of one channel (paper eq. 8, 12; CONTROL.md §5).

.. math::

    v_γ = \\ddot γ^* − k_d(t)(\\dot γ − \\dot γ^*) − k_p(t)(γ − γ^*) − k_i(t)\\int (γ − γ^*)\\,dt − \\hat ξ_γ

``v_γ`` is the commanded second derivative of γ (m/s² or rad/s²). The feedback ``γ, γ̇`` is the
measured one by default, or the observer's ``ẑ1, ẑ2`` (``feedback = "observer"``). ``ξ̂`` comes from
the channel's :class:`~companion.control.leso.Leso`; the gains are nominal, or scheduled by
:class:`~companion.control.bsnn.GainNetworks`.

The networks schedule and learn on the error as measured, or (``bsnn.learning_filter = "loop_band"``, the
six-channel scheme's default) on the error and its rate low-passed at the channel's ``ω_c`` (first order):

.. math::

    \\dot e_f = ω_c (e − e_f), \\qquad \\dot{\\dot e}_f = ω_c (\\dot e − \\dot e_f)

(stepped exactly for an input held over the period, ``e_f ← e_f + (1 − e^{−ω_c Δt})(e − e_f)``), so what
lies above the loop's band (the oscillation a slow actuator's lag leaves, and noise) does not drive the
gains: the learning signal ``r`` raises ``k_p`` and ``k_d`` for any persistent error, an oscillation's
too, and more gain feeds an oscillation that lag causes (the unmodelled dynamics of Rohrs et al., "Robustness
of continuous-time adaptive control algorithms in the presence of unmodeled dynamics", IEEE TAC 30(9), 1985;
Ioannou and Sun, *Robust Adaptive Control*, 1996, ch. 8, on filtering the adaptation's signals).

Anti-windup: the integral is clamped to ``±integral_limit``; it does not integrate in a step whose
output saturates at the channel's ``accel_limit`` with the error pushing further into the limit
(conditional integration), nor after a step limited downstream (thrust, tilt, rotors, reported through
:meth:`AdaptivePidChannel.apply`). The integral and the adaptation both freeze when the caller's gate
is closed: disarmed, landed, or ``dt`` out of range.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

from companion.control.bsnn import GainNetworks
from companion.control.config import BsnnConfig, ChannelConfig
from companion.control.leso import Leso
from mavlink_bridge.common.frames import wrap_pi

if TYPE_CHECKING:
    from companion.control.template import Channel

__all__ = ["AdaptivePidChannel", "ChannelStatus", "STATUS_INDEX"]


class ChannelStatus(NamedTuple):
    """What one channel did in its last step (units of the channel: m or rad, per s, per s²).

    A NamedTuple; the step keeps the same fields as a plain tuple (:attr:`AdaptivePidChannel.status_row`,
    in this order, cheaper to build: a NamedTuple per step cost the six-channel update 1.8 µs), and a run's
    rows stack into one numpy array whose last axis is indexed by :data:`STATUS_INDEX`.
    """

    error: float
    error_rate: float
    integral: float
    kp: float
    kd: float
    ki: float
    position_estimate: float
    rate_estimate: float
    disturbance_estimate: float
    command: float
    saturated: bool
    adapting: bool


STATUS_INDEX = {name: i for i, name in enumerate(ChannelStatus._fields)}
"""Column of each :class:`ChannelStatus` field in a stacked array of statuses."""


class AdaptivePidChannel:
    """One disturbed double-integrator channel ``γ̈ = v + ξ`` under the adaptive PID law.

    Parameters
    ----------
    config : ChannelConfig
        Nominal gains (pole placement), observer bandwidth, limits.
    bsnn : BsnnConfig or None
        Gain networks; ``None`` keeps the nominal gains fixed (``pid``, ``ladrc``).
    use_observer : bool
        Run the LESO (needed for ``ξ̂`` or observer feedback).
    compensate : bool
        Subtract ``ξ̂`` in the law (``ladrc``, ``bsnn``).
    feedback_observer : bool
        Feed back ``ẑ1, ẑ2`` instead of the measurement.
    extension : int
        LESO extension order, 1 or 2.
    observer_output : str
        ``"velocity"`` (the LESO measures γ̇) or ``"position"`` (it measures γ); observer feedback
        needs the position form.
    dt : float
        Nominal sample period, s.
    wrap : bool
        Wrap the error to [−π, π) (the yaw channel).
    """

    __slots__ = ("cfg", "nominal", "networks", "observer", "compensate", "feedback_observer", "wrap",
                 "integral", "v_applied", "saturated", "_velocity_output", "_limit", "_ilimit", "_escale", "_omega_c",
                 "_last", "_input", "_xi_measured", "_xi_filtered", "_band_rad_s", "_e_f", "_de_f",
                 "_band_dt_s", "_band_a")

    def __init__(self, config: ChannelConfig, bsnn: BsnnConfig | None, *, use_observer: bool,
                 compensate: bool, feedback_observer: bool, extension: int, dt: float,
                 wrap: bool = False, observer_output: str = "position") -> None:
        self.cfg = config
        self.nominal = config.gains
        self.networks = GainNetworks(bsnn, self.nominal) if bsnn is not None else None
        self.observer = Leso(extension, config.omega_o_rad_s, dt, observer_output) if use_observer else None
        self._velocity_output = observer_output == "velocity"
        if feedback_observer and self._velocity_output:
            raise ValueError("observer feedback needs the position-output observer")
        self.compensate = compensate and use_observer
        self.feedback_observer = feedback_observer and use_observer
        self.wrap = wrap
        self.integral = 0.0
        self.v_applied = 0.0
        self.saturated = False
        self._limit = config.accel_limit
        self._ilimit = config.integral_limit
        self._escale = config.error_scale
        self._omega_c = config.omega_c_rad_s
        self._last: tuple[float | bool, ...] = (0.0, 0.0, 0.0, *self.nominal, 0.0, 0.0, 0.0, 0.0, False, False)
        self._input: float | None = None  # what the observer predicts with at the next step (None: v_applied)
        self._xi_measured: float | None = None
        self._xi_filtered = 0.0
        # the networks' error filter (loop_band; "auto" reaches a channel only behind a vehicle's attitude loop:
        # PaperController decides it for its own): corner ω_c, state e_f, ė_f (None: from the next error)
        band = bsnn is not None and bsnn.learning_filter == "loop_band"
        self._band_rad_s = config.omega_c_rad_s if band else 0.0
        self._e_f: float | None = None
        self._de_f = 0.0
        self._band_dt_s = -1.0  # the period the cached gain 1 − e^{−ω_c dt} is for
        self._band_a = 0.0

    def reset(self, measured: float, measured_rate: float) -> None:
        """Restart from the measurement: observer at ``(γ, γ̇, 0)``, zero integral and input."""
        if self.observer is not None:
            self.observer.reset(measured, measured_rate)
        self.integral = 0.0
        self.v_applied = 0.0
        self.saturated = False
        self._input = self._xi_measured = None
        self._xi_filtered = 0.0
        self._e_f = None

    def carry_from(self, old: Channel, disturbance_shift: float, v_applied: float) -> None:
        """Take over the flight ``old`` was flying, retuned to this channel's config (bumpless transfer).

        The estimates (γ̂, γ̂̇, ξ̂), the learnt weights and the saturation flag carry over; ξ̂ moves by
        ``disturbance_shift`` (the change of the model the caller made: a new thrust map turns part of
        what ξ̂ held into known input) and ``v_applied`` is the last input in the new model's terms. The
        integral is rescaled to keep ``k_i ∫e`` as it was under the new nominal ``k_i``; a channel without
        disturbance cancellation (``pid``) takes the shift into its integral instead, which is where it
        holds the disturbance. A channel of another form starts from ``old``'s estimates with ξ̂ = 0."""
        if not isinstance(old, AdaptivePidChannel):
            st = old.status
            self.reset(st.position_estimate, st.rate_estimate)
            return
        ki_old, ki_new = old.nominal[2], self.nominal[2]
        contribution = ki_old * old.integral + (0.0 if self.compensate else disturbance_shift)
        integral = contribution / ki_new if ki_new > 0.0 else 0.0
        lim = self._ilimit
        self.integral = lim if integral > lim else (-lim if integral < -lim else integral)
        obs = self.observer
        if obs is not None and (old.observer is None or not obs.carry_from(old.observer, disturbance_shift)):
            obs.reset(float(old._last[6]), float(old._last[7]))  # γ̂, γ̂̇ of its last step
        if self.networks is not None and old.networks is not None:
            self.networks.carry_from(old.networks)
            self._e_f, self._de_f = old._e_f, old._de_f
        self.v_applied = v_applied
        self.saturated = old.saturated
        self._xi_filtered = old._xi_filtered + disturbance_shift
        self._input = self._xi_measured = None
        self._last = old._last

    def observe(self, realised: float, xi_measured: float | None = None) -> None:
        """What the plant really did over the last period, for the next :meth:`update`'s observer.

        ``realised`` is the acceleration the measured attitude and the applied thrust produce (the
        ``attitude`` observer input): the observer predicts with it instead of the commanded ``v``, so
        the inner loop's lag stays out of ξ̂. ``xi_measured`` (the ``accelerometer`` input) is the
        measured acceleration minus ``realised``: the disturbance itself, low-passed at ω_o into ξ̂.
        """
        self._input = realised
        self._xi_measured = xi_measured

    def update(self, measured: float, measured_rate: float, ref: float, ref_rate: float,
               ref_accel: float, dt: float, adapt: bool) -> float:
        """One step of the law; returns ``v_γ`` clipped to ``±accel_limit``.

        Parameters
        ----------
        measured, measured_rate : float
            γ and γ̇ as measured (m, m/s or rad, rad/s). For yaw, γ must be continuous (unwrapped).
        ref, ref_rate, ref_accel : float
            γ*, γ̇*, γ̈*.
        dt : float
            Time since the last step, s (already clamped by the caller).
        adapt : bool
            The caller's gate: armed, in the air, dt in range. Closed, it freezes the integral and
            the gain networks.
        """
        obs = self.observer
        if obs is not None:
            u_obs = self.v_applied if self._input is None else self._input
            obs.step(measured, u_obs, dt, measured_rate)
            z = obs.z
            if self._xi_measured is not None:  # the accelerometer's disturbance, low-passed at ω_o
                a = 1.0 - math.exp(-obs.omega_o * dt)
                self._xi_filtered += a * (self._xi_measured - self._xi_filtered)
                xi_hat = self._xi_filtered
                pos_est, rate_est = measured, z[0] if self._velocity_output else z[1]
            elif self._velocity_output:
                xi_hat = z[1]
                pos_est, rate_est = measured, z[0]
            else:
                xi_hat = z[2]
                if self.feedback_observer:
                    measured, measured_rate = z[0], z[1]
                pos_est, rate_est = z[0], z[1]
            self._input = self._xi_measured = None
        else:
            xi_hat = 0.0
            pos_est, rate_est = measured, measured_rate
        e = measured - ref
        if self.wrap:
            e = wrap_pi(e)
        de = measured_rate - ref_rate
        integral_prev = self.integral
        if adapt and not self.saturated:  # frozen while landed/disarmed and after a downstream limit
            integral = integral_prev + e * dt
            lim = self._ilimit
            self.integral = lim if integral > lim else (-lim if integral < -lim else integral)
        nets = self.networks
        if nets is not None:
            sc = self._escale
            if self._band_rad_s > 0.0:  # loop_band: the networks see e and ė low-passed at ω_c
                e_f = self._e_f
                if e_f is None:
                    e_f, de_f = e, de
                else:
                    if dt != self._band_dt_s:
                        self._band_dt_s, self._band_a = dt, 1.0 - math.exp(-self._band_rad_s * dt)
                    a = self._band_a
                    step = e - e_f
                    e_f += a * (wrap_pi(step) if self.wrap else step)
                    de_f = self._de_f + a * (de - self._de_f)
                self._e_f, self._de_f = e_f, de_f
                e_l, de_l = e_f, de_f
            else:
                e_l, de_l = e, de
            sigma = e_l / sc
            sigma = 1.0 if sigma > 1.0 else (-1.0 if sigma < -1.0 else sigma)
            kp, kd, ki = nets.gains(sigma)
        else:
            kp, kd, ki = self.nominal
        v = ref_accel - kd * de - kp * e - ki * self.integral
        if self.compensate:
            v -= xi_hat
        lim = self._limit
        sat = False
        if v > lim:
            v, sat = lim, True
        elif v < -lim:
            v, sat = -lim, True
        if sat and (e > 0.0) == (v < 0.0):
            # conditional integration: the error pushes further into the limit, so undo this step's
            # integration (and its contribution, already clipped away with v)
            self.integral = integral_prev
        adapting = nets is not None and adapt and not sat and not self.saturated
        if nets is not None and adapting:
            wc = self._omega_c
            sig_de = de_l / (wc * sc)
            sig_i = wc * self.integral / sc
            r = nets.rule.signal(e_l, de_l, sc, wc)
            nets.learn(r, sigma, 1.0 if sig_de > 1.0 else (-1.0 if sig_de < -1.0 else sig_de),
                       1.0 if sig_i > 1.0 else (-1.0 if sig_i < -1.0 else sig_i), dt)
        self.saturated = sat
        self.v_applied = v
        self._last = (e, de, self.integral, kp, kd, ki, pos_est, rate_est, xi_hat, v, sat, adapting)
        return v

    @property
    def status(self) -> ChannelStatus:
        """The record of the last step."""
        return ChannelStatus._make(self._last)

    @property
    def status_row(self) -> tuple[float | bool, ...]:
        """The same record as a plain tuple, in :class:`ChannelStatus`'s field order (for per-step logs)."""
        return self._last

    def apply(self, v_applied: float) -> None:
        """Report the input actually applied after downstream limits (thrust, tilt, rotors).

        The observer predicts with it at the next step, and a difference from the commanded value
        marks the channel saturated (integral and learning frozen for the next step).
        """
        if not math.isfinite(v_applied):
            return
        if abs(v_applied - self.v_applied) > 1e-6 * (1.0 + abs(self.v_applied)):
            self.saturated = True
        self.v_applied = v_applied

"""Configuration of the control core: frozen dataclasses, validated when built.

Every field carries a unit and bounds (see :func:`mavlink_bridge.common.schema.param`). ``kind`` names a
registered :class:`~companion.control.registry.ControllerKind`: the three controllers of the comparison
(CONTROL.md §7) are *the same blocks* configured three ways (the table is in
:mod:`companion.control.registry`).

Nominal model parameters live here, apart from the vehicle's truth (which the companion never reads):
a wrong mass or inertia here is a real model error that the observer has to absorb.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from companion.control.registry import controller_kind, controller_kinds
from mavlink_bridge.common.schema import ConfigError, param

OBSERVER_INPUTS = ("auto", "commanded", "attitude", "accelerometer")
"""What the position channels' observers predict with (:mod:`companion.control.position`); ``auto`` is
``attitude`` behind a vehicle's own attitude loop (:class:`~companion.control.ThrustAttitudeController`) and
``commanded`` in the six-channel scheme, whose attitude loop is the controller's own
(:class:`~companion.control.PaperController`): the measured best of each (docs/controller.md)."""
LEARNING_FILTERS = ("auto", "loop_band", "none")
"""What error the gain networks schedule and learn on (:class:`~companion.control.channel.AdaptivePidChannel`):
``loop_band`` low-passes it at the channel's ``ω_c`` first, ``none`` takes it as measured, ``auto`` is
``loop_band`` in the six-channel scheme and ``none`` behind a vehicle's attitude loop (the measured best of
each: :meth:`ControllerConfig.resolved_learning_filter`)."""
CONTROLLER_KINDS = ("pid", "ladrc", "bsnn")
"""The three controllers of every comparison (CONTROL.md §7); :func:`controller_kinds` lists all registered."""


@dataclass(frozen=True, slots=True)
class ChannelConfig:
    """One second-order channel γ̈ = v + ξ (paper eq. 12): nominal gains, observer, limits.

    Nominal gains place the closed-loop poles of ``s³ + k_d s² + k_p s + k_i`` at
    ``(s + p)(s² + 2 ζ ω_c s + ω_c²)`` (CONTROL.md §5), with ``p = pole_ratio · ω_c``.
    """

    omega_c_rad_s: float = param(2.5, unit="rad/s", gt=0.0, max=200.0, doc="closed-loop natural frequency")
    zeta: float = param(0.8, gt=0.0, max=3.0, doc="closed-loop damping ratio")
    pole_ratio: float = param(0.5, gt=0.0, max=5.0, doc="real pole p as a multiple of omega_c")
    omega_o_rad_s: float = param(15.0, unit="rad/s", gt=0.0, max=2000.0, doc="observer bandwidth")
    error_scale: float = param(0.2, unit="m or rad", gt=0.0, doc="error that saturates the BsNN input")
    accel_limit: float = param(6.0, unit="m/s^2 or rad/s^2", gt=0.0, doc="|v| limit of the channel output")
    integral_limit: float = param(1.0, unit="m s or rad s", min=0.0, doc="|∫e dt| clamp (anti-windup)")

    @property
    def gains(self) -> tuple[float, float, float]:
        """Nominal ``(k_p, k_d, k_i)`` from the pole placement; units 1/s², 1/s, 1/s³."""
        w, z = self.omega_c_rad_s, self.zeta
        p = self.pole_ratio * w
        return w * w + 2.0 * z * w * p, 2.0 * z * w + p, p * w * w


@dataclass(frozen=True, slots=True)
class BsnnConfig:
    """B-spline networks that schedule each channel's gains on-line (CONTROL.md §6)."""

    order: int = param(3, min=2, max=4, doc="B-spline order (2 linear, 3 quadratic, 4 cubic)")
    basis_count: int = param(7, min=2, max=64, doc="number of basis functions on [-1, 1]")
    learning_rate_per_s: float = param(2.0, unit="1/s", min=0.0, max=1000.0, doc="eta")
    leakage_per_s: float = param(0.7, unit="1/s", min=0.0, max=100.0, doc="lambda, pull toward nominal")
    kp_bounds: tuple[float, float] = param((0.8, 1.25), gt=0.0, doc="k_p box, multiples of nominal")
    kd_bounds: tuple[float, float] = param((0.8, 1.25), gt=0.0, doc="k_d box, multiples of nominal")
    ki_bounds: tuple[float, float] = param((0.5, 1.25), gt=0.0, doc="k_i box, multiples of nominal")
    rule: str = param("filtered_error", choices=("filtered_error", "error_gradient"),
                      doc="learning signal: s = e + ė/ω_c (default), or the plain e-gradient (ablation)")
    projection: str = param("box", choices=("box", "none"), doc="clip weights to the gain box (none: ablation)")
    learning_filter: str = param(
        "auto", choices=LEARNING_FILTERS,
        doc="what error the networks schedule and learn on: loop_band, low-passed at the channel's omega_c; "
            "none, as measured; auto: loop_band when the controller runs its own attitude loop (six-channel)")

    def check(self) -> None:
        if self.basis_count < self.order:
            raise ConfigError("basis_count", f"must be >= order ({self.order}), got {self.basis_count}")
        for name in ("kp_bounds", "kd_bounds", "ki_bounds"):
            lo, hi = getattr(self, name)
            if not lo <= 1.0 <= hi:
                raise ConfigError(name, f"must contain 1 (the nominal gain), got [{lo}, {hi}]")


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """Nominal model of the vehicle, as the controller believes it (paper eq. 7, 11)."""

    mass_kg: float = param(0.65, unit="kg", gt=0.0, max=100.0)
    inertia_kg_m2: tuple[float, float, float] = param((7.5e-3, 7.5e-3, 1.3e-2), unit="kg m^2", gt=0.0,
                                                       doc="Jx, Jy, Jz about FRD axes")
    rotor_inertia_kg_m2: float = param(6.0e-5, unit="kg m^2", min=0.0, doc="Jr, gyroscopic term")
    gravity_m_s2: float = param(9.81, unit="m/s^2", gt=0.0)



MAX_ONE_WAY_DELAY_S = 0.5
"""The longest link delay each way a :class:`ResponseConfig` holds (s)."""
PX4_ATTITUDE_P_DEFAULT = 6.5
"""PX4's default MC_ROLL_P and MC_PITCH_P (1/s; mc_att_control_params.c, ``PARAM_DEFINE_FLOAT(MC_ROLL_P, 6.5f)``,
4.0 in some releases and forks): its attitude loop turns the angle error into a rate setpoint. Of the two,
the higher: a fold over 1/6.5 s leads less than the 1/4 s a 4.0 loop would want, never more."""


@dataclass(frozen=True, slots=True)
class ResponseConfig:
    """How the vehicle answers a setpoint, as the companion believes it (configured, or identified by
    :mod:`companion.control.identify`): first-order time constants and the link's dead times.

    Used three ways, all zero (off) by default: the ``attitude`` observer input predicts with the thrust
    delayed by the round trip and lagged by ``thrust_time_constant_s``; with ``compensate_latency`` the
    position error compares the (delayed) measurement with the reference of ``telemetry_delay_s`` ago, and
    the acceleration feed-forward leads by the attitude's dead time and the attitude reference model's lag
    (``2/ω_r``); the attitude loop's own lag is the rate feed-forward's to remove (:attr:`rate_fold_lead_s`).
    """

    attitude_time_constant_s: float = param(0.0, unit="s", min=0.0, max=2.0,
                                            doc="the vehicle's attitude loop, setpoint to attitude")
    attitude_delay_s: float = param(0.0, unit="s", min=0.0, max=1.0,
                                    doc="dead time from attitude setpoint to measured attitude (round trip "
                                        "included; 0: take the setpoint and telemetry delays)")
    thrust_time_constant_s: float = param(0.0, unit="s", min=0.0, max=1.0,
                                          doc="commanded to produced thrust (the motors)")
    setpoint_delay_s: float = param(0.0, unit="s", min=0.0, max=MAX_ONE_WAY_DELAY_S, doc="companion to autopilot")
    telemetry_delay_s: float = param(0.0, unit="s", min=0.0, max=MAX_ONE_WAY_DELAY_S, doc="autopilot to companion")
    compensate_latency: bool = param(True, doc="shift the reference by the delays and lead the feed-forward")

    @property
    def round_trip_s(self) -> float:
        return self.setpoint_delay_s + self.telemetry_delay_s

    @property
    def link_unknown(self) -> bool:
        """Whether the link's delays are left to be measured: both 0 with ``compensate_latency`` on."""
        return self.compensate_latency and self.setpoint_delay_s == 0.0 and self.telemetry_delay_s == 0.0

    def with_measured_link(self, round_trip_s: float | None) -> ResponseConfig:
        """The response to fly with once the link's round trip (s, TIMESYNC) is measured: the round trip split
        evenly both ways when this response leaves both delays at 0 (unknown) and ``compensate_latency`` is
        on, as :meth:`~companion.control.identify.Identified.response` splits it; otherwise (delays
        configured, compensation off, nothing measured, or a non-finite or negative sample) unchanged."""
        if round_trip_s is None or not math.isfinite(round_trip_s) or round_trip_s <= 0.0 or not self.link_unknown:
            return self
        half = 0.5 * min(round_trip_s, 2.0 * MAX_ONE_WAY_DELAY_S)
        return dataclasses.replace(self, setpoint_delay_s=half, telemetry_delay_s=half)

    @property
    def rate_fold_lead_s(self) -> float:
        """How far ahead (s) the attitude setpoint carries the roll and pitch rate feed-forward for an
        autopilot that drops it (:func:`~mavlink_bridge.common.frames.fold_roll_pitch_rates`): the identified
        ``attitude_time_constant_s`` (it is below the loop's 1/P on every zoo vehicle but the sluggish
        heavy_550, so the fold leads no more than a rate feed-forward would), or 1/6.5 s unknown, PX4's
        default MC_ROLL_P / MC_PITCH_P of 6.5 /s."""
        return self.attitude_time_constant_s if self.attitude_time_constant_s > 0.0 else 1.0 / PX4_ATTITUDE_P_DEFAULT


@dataclass(frozen=True, slots=True)
class LimitsConfig:
    """Output limits and the guards of CONTROL.md §3 and of the loop's dt."""

    tilt_max_deg: float = param(35.0, unit="deg", gt=0.0, max=80.0, doc="|roll|, |pitch| reference limit")
    thrust_min_n: float = param(0.5, unit="N", min=0.0)
    thrust_max_n: float = param(18.0, unit="N", gt=0.0)
    vertical_accel_margin_m_s2: float = param(2.0, unit="m/s^2", gt=0.0,
                                              doc="g - v_z is kept >= this (no inverted thrust demand)")
    dt_min_s: float = param(5e-4, max=1.0, unit="s", gt=0.0, doc="smallest accepted step")
    dt_max_s: float = param(0.1, max=1.0, unit="s", gt=0.0, doc="largest accepted step; longer steps freeze learning")
    attitude_reference_rad_s: float = param(20.0, unit="rad/s", gt=0.0, max=500.0,
                                            doc="bandwidth of the critically damped model that shapes "
                                                "roll/pitch references into angle, rate, acceleration")

    def for_vehicle_thrust(self, max_thrust_n: float) -> LimitsConfig:
        """These limits with the thrust's set from a vehicle's full thrust (N): 5 % and 95 % of it, the floor
        above idle, the ceiling leaving the attitude loop room (what every zoo vehicle flies)."""
        return dataclasses.replace(self, thrust_min_n=0.05 * max_thrust_n, thrust_max_n=0.95 * max_thrust_n)

    def check(self) -> None:
        if self.thrust_max_n <= self.thrust_min_n:
            raise ConfigError("thrust_max_n", f"must exceed thrust_min_n ({self.thrust_min_n} N)")
        if self.dt_max_s <= self.dt_min_s:
            raise ConfigError("dt_max_s", f"must exceed dt_min_s ({self.dt_min_s} s)")


def _position_xy() -> ChannelConfig:
    return ChannelConfig(2.5, 0.8, 0.5, 20.0, 0.2, 6.0, 1.0)


def _position_z() -> ChannelConfig:
    return ChannelConfig(3.0, 0.8, 0.5, 18.0, 0.2, 6.0, 1.0)


def _attitude_rp() -> ChannelConfig:
    return ChannelConfig(8.0, 0.8, 0.5, 60.0, 0.15, 120.0, 0.3)


def _attitude_yaw() -> ChannelConfig:
    return ChannelConfig(6.0, 0.9, 0.5, 30.0, 0.3, 30.0, 0.5)


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Everything the controller needs; ``kind`` picks which blocks are active (module docstring)."""

    kind: str = param("bsnn", choices=controller_kinds, doc="a registered controller kind: pid | ladrc | bsnn")
    feedback: str = param("measured", choices=("measured", "observer"),
                          doc="feed back measured γ, γ̇ (default) or the observer's ẑ1, ẑ2")
    observer_extension: int = param(1, min=1, max=2, doc="LESO extension order: 1 (ξ) or 2 (ξ, ξ̇)")
    observer_output: str = param("velocity", choices=("velocity", "position"),
                                 doc="what the LESO measures: γ̇ (less noise in ξ̂) or γ")
    observer_input: str = param("auto", choices=OBSERVER_INPUTS,
                                doc="what the position LESOs predict with: the commanded virtual control "
                                    "(the paper), the acceleration the measured attitude and applied thrust "
                                    "realise (eq. 7 forward), the accelerometer's specific force, or auto")
    model: ModelConfig = param(default_factory=ModelConfig)
    limits: LimitsConfig = param(default_factory=LimitsConfig)
    response: ResponseConfig = param(default_factory=ResponseConfig)
    position_xy: ChannelConfig = param(default_factory=_position_xy)
    position_z: ChannelConfig = param(default_factory=_position_z)
    attitude_rp: ChannelConfig = param(default_factory=_attitude_rp)
    attitude_yaw: ChannelConfig = param(default_factory=_attitude_yaw)
    bsnn: BsnnConfig = param(default_factory=BsnnConfig)

    @property
    def use_observer(self) -> bool:
        """Whether the LESO runs (the kind cancels ξ̂, or the feedback is the observer's)."""
        return controller_kind(self.kind).observer or self.feedback == "observer"

    @property
    def compensate_disturbance(self) -> bool:
        """Whether ξ̂ is subtracted from the channel law (not for ``pid``)."""
        return controller_kind(self.kind).observer

    @property
    def adaptive(self) -> bool:
        """Whether the B-spline networks schedule the gains (``bsnn``)."""
        return controller_kind(self.kind).adaptive

    @property
    def tilt_max_rad(self) -> float:
        return math.radians(self.limits.tilt_max_deg)

    def check(self) -> None:
        """Refuse a gain box with any corner whose cubic is not Hurwitz (CONTROL.md §6), and thrust limits
        that leave the vehicle's weight outside them (it could not hover: with the default 0.5 N floor and
        only the mass and ``thrust_max_n`` changed, a 30 g vehicle climbed away at the floor's 1.7 g)."""
        weight_n = self.model.mass_kg * self.model.gravity_m_s2
        if not self.limits.thrust_min_n < weight_n:
            raise ConfigError("limits.thrust_min_n", f"{self.limits.thrust_min_n:g} N is not below the vehicle's "
                              f"weight, {weight_n:.3g} N (model.mass_kg {self.model.mass_kg:g}): it could not "
                              "hover or descend; set it for this vehicle (e.g. 5 % of its thrust)")
        if not self.limits.thrust_max_n > weight_n:
            raise ConfigError("limits.thrust_max_n", f"{self.limits.thrust_max_n:g} N is not above the vehicle's "
                              f"weight, {weight_n:.3g} N (model.mass_kg {self.model.mass_kg:g}): it could not "
                              "hover")
        if self.kind not in controller_kinds():
            raise ConfigError("kind", f"must be one of {', '.join(controller_kinds())}; got {self.kind!r}")
        if not controller_kind(self.kind).observer and self.feedback == "observer":
            raise ConfigError("feedback", f"{self.kind} has no observer; use feedback = \"measured\"")
        if self.feedback == "observer" and self.observer_output != "position":
            raise ConfigError("feedback", "observer feedback needs observer_output = \"position\" "
                              "(the velocity-output observer does not estimate γ)")
        b = self.bsnn
        for name in ("position_xy", "position_z", "attitude_rp", "attitude_yaw"):
            kp, kd, ki = getattr(self, name).gains
            worst = (b.kd_bounds[0] * kd) * (b.kp_bounds[0] * kp) - b.ki_bounds[1] * ki
            if not worst > 0.0:
                raise ConfigError(
                    name, f"gain box corner k_d*k_p <= k_i (not Hurwitz): {worst:.3g}; "
                    "narrow bsnn bounds or change pole_ratio")

    def resolved_learning_filter(self, own_attitude_loop: bool) -> str:
        """``bsnn.learning_filter`` with ``auto`` decided: ``loop_band`` when the controller runs the attitude
        loop itself (the six-channel scheme), ``none`` behind a vehicle's attitude loop (docs/controller.md,
        "What the networks learn from"). Behind its own loop on 50 ms motors, the networks learning from the
        raw error raised ``k_d`` to the box's top in the attitude loop's own oscillation and held a 4 Hz
        limit cycle that ``ladrc`` damped out; behind a vehicle's loop, the filter cost them their gain
        across the zoo (``bsnn ÷ ladrc`` 0.86 → 0.96 on heavy_550's payload step)."""
        if self.bsnn.learning_filter != "auto":
            return self.bsnn.learning_filter
        return "loop_band" if own_attitude_loop else "none"

    def for_own_attitude_loop(self) -> ControllerConfig:
        """This configuration with every ``auto`` decided for a controller that runs the attitude loop itself
        (:class:`~companion.control.controller.PaperController`)."""
        return dataclasses.replace(self, observer_input=self.resolved_observer_input(True),
                                   bsnn=dataclasses.replace(self.bsnn,
                                                            learning_filter=self.resolved_learning_filter(True)))

    def resolved_observer_input(self, own_attitude_loop: bool) -> str:
        """``observer_input`` with ``auto`` decided: ``commanded`` when the controller runs the attitude
        loop itself (the six-channel scheme), ``attitude`` behind a vehicle's attitude loop."""
        if self.observer_input != "auto":
            return self.observer_input
        return "commanded" if own_attitude_loop else "attitude"

    def with_kind(self, kind: str) -> ControllerConfig:
        """The same configuration with another controller kind (same gains, same observer)."""
        if kind not in controller_kinds():
            raise ConfigError("kind", f"must be one of {', '.join(controller_kinds())}; got {kind!r}")
        feedback = self.feedback if controller_kind(kind).observer else "measured"
        cfg = dataclasses.replace(self, kind=kind, feedback=feedback)
        cfg.check()
        return cfg

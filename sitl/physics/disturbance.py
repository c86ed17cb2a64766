"""Disturbance library: what the simulated world does to the vehicle and to its sensors.

Each ``[[disturbance]]`` entry acts on one axis of the external wrench of the plant (force along
north/east/down in N, or torque about roll/pitch/yaw in N·m):

- ``constant``: ``value`` from ``t0_s`` on (``t0_s = 0``: always) — a steady wind force;
- ``step``: ``value`` from ``t0_s`` on, the case that settling time is measured on;
- ``sinusoids``: ``Σ a_k sin(2π f_k t + φ_k)`` from ``t0_s`` on (the paper-style periodic disturbance);
- ``gust``: the ``1 − cos`` discrete gust, ``value/2 · (1 − cos(2π (t − t0)/T))`` for ``t0 ≤ t ≤ t0 + T``;
- ``turbulence``: first-order Gauss–Markov noise (Dryden-like), std ``value``, correlation time
  ``tau_s``, drawn from the scenario's seeded generator.

A ``[payload]`` adds ``mass_kg`` at ``t0_s`` (inertia unchanged); a ``[motor_fault]`` makes one rotor a weak
one from ``t0_s`` (:class:`MotorFaultConfig`); ``[sensor_noise]`` adds Gaussian noise to what the
controller sees (never to the truth): white, or on position and velocity an estimator's
(:class:`SensorNoise`). All randomness comes from one ``numpy.random.Generator`` seeded by the scenario, so
runs are repeatable.

Times are the scenario's clock. A run may start it late (``sitl run --scenario-start-s``: a flight whose
mission starts later, after an identification hover, meets every event at the same instant of its mission
as a flight without the hover); before it starts the clock reads negative, and what acts from ``t0_s = 0``
(a constant or step, sinusoids, turbulence, a payload) acts then too: "always" means from the run's start,
while a later event (a step or payload at ``t0_s > 0``, any gust) waits for its time on the scenario's clock.
Sinusoids keep their phase on that clock, so they meet the mission at the same phase; turbulence runs from
the run's start (:meth:`Disturbances.__init__`'s ``t_first_s``), statistically the same but not the same
draws.

The :class:`Disturbance` contract, stated once: built from its ``[[disturbance]]`` entry and the
scenario's generator (``from_config``), it has an ``axis`` (index into :data:`AXES`), ``value(t)`` its
contribution in N or N·m at simulated time ``t`` (s; sampled at increasing times, each time once per
physics sub-step), ``step_time_s`` (when a step-like event happens, for settling time; None if
none) and ``start(t_s)`` (told once, before the first sample, the scenario time the run starts at).
``check(entry)`` refuses an entry it cannot use, naming the key. Adding a kind: one class with
``@register_disturbance("name")``; the config's ``kind`` choices, the checks and :class:`Disturbances`
find it there (the contract test in ``tests/sitl/test_disturbance_contract.py`` runs every kind).
A kind whose value depends on ``t`` alone (``time_only = True``, the default; turbulence is stateful and
says False) may also be evaluated ahead on a grid of times (``values(ts)``: by default ``value`` at each;
a kind may vectorise it), which is how the offline simulator samples it (:meth:`Disturbances.on_grid`).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Protocol, TypeVar

import numpy as np

from mavlink_bridge.common.schema import ConfigError, param

__all__ = ["DisturbanceConfig", "PayloadConfig", "SensorNoiseConfig", "Disturbances", "SensorNoise", "AXES",
           "Disturbance", "register_disturbance", "DISTURBANCE_KINDS", "disturbance_kinds"]

AXES = ("north", "east", "down", "roll", "pitch", "yaw")


class Disturbance(Protocol):
    """One disturbance on one axis (module docstring)."""

    axis: int
    step_time_s: float | None
    time_only: ClassVar[bool]

    def value(self, t: float) -> float: ...

    def values(self, ts: np.ndarray) -> np.ndarray: ...

    def start(self, t_s: float) -> None: ...


DISTURBANCE_KINDS: dict[str, type[_Kind]] = {}


def disturbance_kinds() -> tuple[str, ...]:
    """The registered ``kind`` names."""
    return tuple(DISTURBANCE_KINDS)


K = TypeVar("K", bound="type[_Kind]")


def register_disturbance(name: str) -> Callable[[K], K]:
    """Class decorator: the disturbance of ``kind = name``."""

    def register(cls: K) -> K:
        if name in DISTURBANCE_KINDS:
            raise ValueError(f"disturbance kind {name!r} is registered already")
        DISTURBANCE_KINDS[name] = cls
        return cls

    return register


@dataclass(frozen=True, slots=True)
class DisturbanceConfig:
    """One disturbance on one axis (module docstring); ``value`` in N (forces) or N·m (torques)."""

    kind: str = param(choices=disturbance_kinds)
    axis: str = param(choices=AXES)
    value: float = param(0.0, unit="N or N m", min=-1000.0, max=1000.0,
                         doc="level, step size, gust peak, or turbulence std (beyond ±1 kN: no wind does that)")
    t0_s: float = param(0.0, max=86400, unit="s", min=0.0, doc="start time")
    duration_s: float = param(1.0, max=3600, unit="s", gt=0.0, doc="gust length T")
    amplitudes: tuple[float, ...] = param((), unit="N or N m", min=-1000.0, max=1000.0, doc="sinusoid amplitudes")
    frequencies_hz: tuple[float, ...] = param((), unit="Hz", min=0.0, max=100.0)
    phases_deg: tuple[float, ...] = param((), unit="deg")
    tau_s: float = param(1.0, max=3600, unit="s", gt=0.0, doc="turbulence correlation time")

    def check(self) -> None:
        DISTURBANCE_KINDS[self.kind].check(self)


@dataclass(frozen=True, slots=True)
class PayloadConfig:
    """A payload picked up (``mass_kg > 0``) or dropped (``< 0``) at ``t0_s``."""

    mass_kg: float = param(0.0, unit="kg", min=-50.0, max=50.0)
    t0_s: float = param(0.0, unit="s", min=0.0)


@dataclass(frozen=True, slots=True)
class MotorFaultConfig:
    """One rotor that loses part of its thrust at ``t0_s`` (``t0_s = 0``: always), unknown to the autopilot.

    From then on rotor ``rotor`` (1–4, the mixer's order of paper eq. 1: 1 and 3 on the pitch axis, 2 and 4
    on the roll axis; 0: no fault) turns at ``√thrust_factor`` of the speed commanded, so its thrust and its
    reaction torque (both ∝ ω²) are ``thrust_factor`` of what the mixer asked for, and at full command it
    reaches only that fraction of its maximum thrust: a weak motor, ESC or battery lead. The autopilot's
    mixer, rate loop and saturation report do not know; its rate integrator takes up the torque the rotor
    no longer gives, and the vehicle loses ``(1 − thrust_factor)/4`` of its thrust at hover.

    ArduPilot's SITL models the same (libraries/SITL/SITL.cpp, ``SIM_ENGINE_MUL``: "Thrust from Motors in
    SIM_ENGINE_FAIL will be multiplied by this factor", range 0–1, ``SIM_ENGINE_FAIL`` the motor mask); PX4
    injects a whole motor's loss (``failure motor off -i N``, docs.px4.io "System Failure Injection", with
    ``SYS_FAILURE_EN``), which a quadrotor's attitude loop does not survive, so the partial loss is the case
    a position controller can be judged on."""

    rotor: int = param(0, min=0, max=4, doc="the weak rotor, 1-4 in the mixer's order; 0: no fault")
    thrust_factor: float = param(1.0, min=0.0, max=1.0, doc="its thrust (and reaction torque) over the commanded")
    t0_s: float = param(0.0, max=86400, unit="s", min=0.0, doc="start time")

    @property
    def active(self) -> bool:
        """Whether it changes anything at all (a rotor named and a factor below 1)."""
        return self.rotor > 0 and self.thrust_factor < 1.0


NOISE_MODELS = ("white", "estimator")


@dataclass(frozen=True, slots=True)
class SensorNoiseConfig:
    """Standard deviations of the noise on the controller's measurements, and how the position's and the
    velocity's are drawn (``model``; :class:`SensorNoise`): ``white``, independent at every measurement, or
    ``estimator``, the error of a navigation filter's output, which is slow and whose position is the
    integral of its velocity."""

    position_m: float = param(0.0, max=100, unit="m", min=0.0)
    velocity_m_s: float = param(0.0, max=100, unit="m/s", min=0.0)
    model: str = param("white", choices=NOISE_MODELS,
                       doc="position and velocity noise: white, or an estimator's (correlated, consistent)")
    attitude_rad: float = param(0.0, max=3.2, unit="rad", min=0.0)
    rate_rad_s: float = param(0.0, max=100, unit="rad/s", min=0.0)
    accel_m_s2: float = param(0.0, unit="m/s^2", min=0.0, max=50.0, doc="accelerometer white noise (std)")
    accel_bias_m_s2: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m/s^2", min=-5.0, max=5.0,
                                                        doc="accelerometer bias, FRD")

    def check(self) -> None:
        if self.model == "estimator" and (self.position_m > 0.0) != (self.velocity_m_s > 0.0):
            raise ConfigError("model", "the estimator model needs both position_m and velocity_m_s (its "
                              "correlation time is √2 position_m / velocity_m_s), or neither; got "
                              f"{self.position_m} m and {self.velocity_m_s} m/s")

    @property
    def estimator_time_constant_s(self) -> float:
        """τ of the ``estimator`` model (:class:`SensorNoise`), s: √2 σ_p / σ_v (0 without position noise)."""
        return math.sqrt(2.0) * self.position_m / self.velocity_m_s if self.velocity_m_s > 0.0 else 0.0


class _Kind:
    """Shared parts of the registered kinds: the axis, the start time, no step by default."""

    step_time_s: float | None = None
    kind: ClassVar[str] = ""
    time_only: ClassVar[bool] = True
    """``value(t)`` depends on ``t`` alone (no state, no randomness drawn as it goes)."""

    def __init__(self, entry: DisturbanceConfig, rng: np.random.Generator) -> None:
        self.axis = AXES.index(entry.axis)
        self.t0 = entry.t0_s
        self.always = entry.t0_s == 0.0  # also before the scenario's clock starts (module docstring)
        self.level = entry.value

    def on(self, t: float) -> bool:
        """Whether the disturbance acts at scenario time ``t`` (s): from ``t0_s``, or always for 0."""
        return self.always or t >= self.t0

    def start(self, t_s: float) -> None:
        """The run's first sample comes after ``t_s`` (s, scenario time; 0 unless the clock starts late)."""

    @classmethod
    def check(cls, entry: DisturbanceConfig) -> None:
        """Refuse an entry this kind cannot use (:class:`ConfigError` naming the key)."""

    def value(self, t: float) -> float:
        raise NotImplementedError

    def values(self, ts: np.ndarray) -> np.ndarray:
        """``value`` at each time of ``ts`` (s), in order: only for a ``time_only`` kind."""
        return np.fromiter((self.value(float(t)) for t in ts), dtype=float, count=len(ts))


@register_disturbance("constant")
class Constant(_Kind):
    """``value`` from ``t0_s`` on (``t0_s = 0``: always): a steady wind force."""

    def value(self, t: float) -> float:
        return self.level if self.on(t) else 0.0

    def values(self, ts: np.ndarray) -> np.ndarray:
        return np.where((ts >= self.t0) | self.always, self.level, 0.0)


@register_disturbance("step")
class Step(Constant):
    """``value`` from ``t0_s`` on: the case settling time is measured on."""

    def __init__(self, entry: DisturbanceConfig, rng: np.random.Generator) -> None:
        super().__init__(entry, rng)
        self.step_time_s = entry.t0_s


@register_disturbance("sinusoids")
class Sinusoids(_Kind):
    """``Σ a_k sin(2π f_k (t − t0) + φ_k)`` from ``t0_s`` on."""

    def __init__(self, entry: DisturbanceConfig, rng: np.random.Generator) -> None:
        super().__init__(entry, rng)
        phases = entry.phases_deg or (0.0,) * len(entry.amplitudes)
        self.terms = [(a, 2.0 * math.pi * f, math.radians(ph))
                      for a, f, ph in zip(entry.amplitudes, entry.frequencies_hz, phases)]

    @classmethod
    def check(cls, entry: DisturbanceConfig) -> None:
        if not entry.amplitudes or len(entry.amplitudes) != len(entry.frequencies_hz):
            raise ConfigError("frequencies_hz", "needs as many entries as amplitudes (and at least one)")
        if entry.phases_deg and len(entry.phases_deg) != len(entry.amplitudes):
            raise ConfigError("phases_deg", "needs as many entries as amplitudes, or none")

    def value(self, t: float) -> float:
        if not self.on(t):
            return 0.0
        tau = t - self.t0
        sin = math.sin
        return sum(a * sin(omega * tau + ph) for a, omega, ph in self.terms)

    def values(self, ts: np.ndarray) -> np.ndarray:
        tau = ts - self.t0
        out = np.zeros(len(ts))
        for a, omega, ph in self.terms:
            out += a * np.sin(omega * tau + ph)
        return np.where((ts >= self.t0) | self.always, out, 0.0)


@register_disturbance("gust")
class Gust(_Kind):
    """The ``1 − cos`` discrete gust: ``value/2 · (1 − cos(2π (t − t0)/T))`` for ``t0 ≤ t ≤ t0 + T``."""

    def __init__(self, entry: DisturbanceConfig, rng: np.random.Generator) -> None:
        super().__init__(entry, rng)
        self.duration = entry.duration_s

    def value(self, t: float) -> float:
        if not self.t0 <= t <= self.t0 + self.duration:
            return 0.0
        return 0.5 * self.level * (1.0 - math.cos(2.0 * math.pi * (t - self.t0) / self.duration))


@register_disturbance("turbulence")
class Turbulence(_Kind):
    """First-order Gauss–Markov noise: ``x_{k+1} = a x_k + σ √(1 − a²) w_k``, ``a = e^{−dt/τ}``
    (stationary std σ = ``value``, correlation time τ = ``tau_s``), advanced at every sample from the
    start of the run (:meth:`start`) so that its state at ``t0_s`` is already stationary."""

    time_only = False

    def __init__(self, entry: DisturbanceConfig, rng: np.random.Generator) -> None:
        super().__init__(entry, rng)
        self.sigma, self.tau, self.rng = entry.value, entry.tau_s, rng
        self.x = self.sigma * float(rng.standard_normal())
        self._buf = rng.standard_normal(4096)
        self._i = 0
        self._dt, self._a, self._b = -1.0, 0.0, 0.0
        self._last_t = 0.0

    @classmethod
    def check(cls, entry: DisturbanceConfig) -> None:
        if entry.value < 0.0:
            raise ConfigError("value", "turbulence std must be >= 0")

    def value(self, t: float) -> float:
        dt = t - self._last_t
        self._last_t = t
        if dt > 0.0:
            if dt != self._dt:
                self._dt = dt
                self._a = math.exp(-dt / self.tau)
                self._b = self.sigma * math.sqrt(1.0 - self._a * self._a)
            if self._i >= len(self._buf):
                self._buf = self.rng.standard_normal(4096)
                self._i = 0
            self.x = self._a * self.x + self._b * float(self._buf[self._i])
            self._i += 1
        return self.x if self.on(t) else 0.0

    def start(self, t_s: float) -> None:
        self._last_t = t_s


class Disturbances:
    """The external wrench of a scenario as a function of time (sampled in increasing time).

    Parameters
    ----------
    entries : sequence of DisturbanceConfig
    payload : PayloadConfig
    rng : numpy.random.Generator
        Seeded generator (the turbulence draws from it, in the order of the entries).
    t_first_s : float
        The scenario time the run starts at (s): 0, or minus how late the scenario's clock starts (module
        docstring).
    motor_fault : MotorFaultConfig
        A weak rotor (none by default), applied to the rotor commands (:meth:`rotor_commands`).
    """

    def __init__(self, entries: tuple[DisturbanceConfig, ...], payload: PayloadConfig,
                 rng: np.random.Generator, t_first_s: float = 0.0,
                 motor_fault: MotorFaultConfig | None = None) -> None:
        self.entries = entries
        self.payload = payload
        fault = motor_fault or MotorFaultConfig()
        self.motor_fault = fault
        self._fault = (fault.rotor - 1, math.sqrt(fault.thrust_factor), fault.t0_s) if fault.active else None
        self.parts: list[Disturbance] = [DISTURBANCE_KINDS[d.kind](d, rng) for d in entries]
        for p in self.parts:
            p.start(t_first_s)

    @property
    def step_time_s(self) -> float | None:
        """When the first step-like event (a ``step`` disturbance or a payload change) happens, if any."""
        times = [p.step_time_s for p in self.parts if p.step_time_s is not None]
        if self.payload.mass_kg != 0.0:
            times.append(self.payload.t0_s)
        if self._fault is not None:
            times.append(self.motor_fault.t0_s)
        return min(times) if times else None

    def rotor_commands(self, rotor_cmd_rad_s: tuple[float, float, float, float],
                       t: float) -> tuple[float, float, float, float]:
        """The speeds (rad/s) the rotors are driven to at ``t`` (s) for the mixer's commands: the commands
        themselves, the same tuple, but for a weak rotor from its ``t0_s`` (``√thrust_factor`` of its
        command; :class:`MotorFaultConfig`)."""
        fault = self._fault
        if fault is None or (t < fault[2] and fault[2] != 0.0):
            return rotor_cmd_rad_s
        i, k, _ = fault
        c = list(rotor_cmd_rad_s)
        c[i] *= k
        return c[0], c[1], c[2], c[3]

    def extra_mass_kg(self, t: float) -> float:
        """Payload mass on board at ``t`` (kg; from ``t0_s``, or always for 0)."""
        on = t >= self.payload.t0_s or self.payload.t0_s == 0.0
        return self.payload.mass_kg if on and self.payload.mass_kg != 0.0 else 0.0

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        """The wrench at ``t`` (s): NED force (N) and torque (N·m)."""
        w = [0.0] * 6
        for p in self.parts:
            w[p.axis] += p.value(t)
        return w[0], w[1], w[2], w[3], w[4], w[5]

    def block(self, t_s: float, n: int, dt: float) -> np.ndarray:
        """The wrenches of ``n`` sub-steps of ``dt`` s from ``t_s``, each sampled at its midpoint
        ``t_s + j dt + dt/2``: an ``(n, 6)`` array (NED force N, torque N·m)."""
        return np.array([self.sample(t_s + j * dt + 0.5 * dt) for j in range(n)])

    def masses(self, base_mass_kg: float, t_s: float, n: int, dt: float) -> list[float]:
        """The vehicle's mass (kg) at the start ``t_s + j dt`` of each of ``n`` sub-steps."""
        return [base_mass_kg + self.extra_mass_kg(t_s + j * dt) for j in range(n)]

    def on_grid(self, times: np.ndarray) -> GridDisturbances:
        """The same disturbances for a run that samples exactly ``times`` (s, increasing): the
        ``time_only`` parts are evaluated ahead, vectorised; the others (turbulence) as they go."""
        return GridDisturbances(self, times)


class GridDisturbances:
    """:class:`Disturbances` sampled on a grid known in advance (:meth:`Disturbances.on_grid`).

    ``sample(t)`` returns the precomputed row when ``t`` is the next grid time (exactly: the caller
    computes its times with the same expressions), plus the stateful parts evaluated at ``t``; any other
    ``t`` is evaluated directly. The random draws happen in the same order as with :class:`Disturbances`.
    """

    def __init__(self, dist: Disturbances, times: np.ndarray) -> None:
        self.base = dist
        self.times = times.tolist()
        table = np.zeros((len(times), 6))
        for p in dist.parts:
            if p.time_only:
                table[:, p.axis] += p.values(times)
        self._table = table
        self._live = [p for p in dist.parts if not p.time_only]
        self._i = 0

    @property
    def step_time_s(self) -> float | None:
        return self.base.step_time_s

    def rotor_commands(self, rotor_cmd_rad_s: tuple[float, float, float, float],
                       t: float) -> tuple[float, float, float, float]:
        return self.base.rotor_commands(rotor_cmd_rad_s, t)

    def masses(self, base_mass_kg: float, t_s: float, n: int, dt: float) -> list[float]:
        return self.base.masses(base_mass_kg, t_s, n, dt)

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        """The wrench at ``t`` (s): NED force (N) and torque (N·m)."""
        i = self._i
        if i < len(self.times) and self.times[i] == t:
            self._i = i + 1
            w = self._table[i].tolist()
            for p in self._live:
                w[p.axis] += p.value(t)
            return w[0], w[1], w[2], w[3], w[4], w[5]
        return self.base.sample(t)

    def block(self, t_s: float, n: int, dt: float) -> np.ndarray:
        """:meth:`Disturbances.block`: the next ``n`` rows of the table when they are these midpoints
        (the stateful parts added, in time order), else sampled one by one."""
        i, times = self._i, self.times
        if i + n > len(times) or any(times[i + j] != t_s + j * dt + 0.5 * dt for j in range(n)):
            return np.array([self.sample(t_s + j * dt + 0.5 * dt) for j in range(n)])
        self._i = i + n
        rows = self._table[i:i + n]
        if not self._live:
            return rows
        rows = rows.copy()
        for j in range(n):
            t = times[i + j]
            for p in self._live:
                rows[j, p.axis] += p.value(t)
        return rows


class SensorNoise:
    """Measurement noise on position, velocity, attitude (roll/pitch/yaw) and body rates.

    The attitude's and the rates' are white. The position's and the velocity's are white too under the
    ``white`` model; under ``estimator`` they are the error of a navigation filter's output, per NED axis
    the state of

    .. math::

        \\dot e_p = e_v - e_p / τ, \\qquad \\dot e_v = -e_v / τ + w, \\qquad E[w(t) w(s)] = q δ(t - s),

    the position error the integral of the velocity error, both pulled back at τ. That is how PX4's EKF2
    forms LOCAL_POSITION_NED: its output predictor integrates the IMU's delta velocities into the output
    velocity, and that velocity, trapezoidally, into the output position, and pulls both toward the
    filter's delayed states with time constants EKF2_TAU_VEL and EKF2_TAU_POS (0.25 s;
    src/modules/ekf2/EKF/output_predictor/output_predictor.cpp, ``calculateOutputStates`` and
    ``correctOutputStates``). Its stationary variances are ``σ_v² = q τ / 2`` and ``σ_p² = σ_v² τ² / 2``, so
    the configured σ_p and σ_v fix ``τ = √2 σ_p / σ_v`` (0.42 s for the zoo's 3 mm and 1 cm/s) and ``q``.
    It is sampled exactly between measurements, whatever their spacing (the zero-order-hold transition
    ``Φ(h) = e^{−h/τ} [[1, h], [0, 1]]`` and its process covariance), and starts from its stationary
    distribution (``σ_pv = σ_v² τ / 2``: correlation 1/√2). White velocity noise, independent of the
    position's, integrates into a random walk the real output has not: a controller that differentiates the
    velocity (an observer of it) sees its noise where a vehicle's estimator would show none
    (docs/controller.md, "The misses")."""

    def __init__(self, config: SensorNoiseConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.enabled = any((config.position_m, config.velocity_m_s, config.attitude_rad, config.rate_rad_s))
        self.estimator = config.model == "estimator" and config.velocity_m_s > 0.0
        white_pv = 0.0 if self.estimator else 1.0
        self._scale = np.repeat([config.position_m * white_pv, config.velocity_m_s * white_pv, config.attitude_rad,
                                 config.rate_rad_s], 3)
        self._buf = np.zeros((0, 12))
        self._i = 0
        self._t: float | None = None
        self._tau_s = config.estimator_time_constant_s
        self._q = 2.0 * config.velocity_m_s ** 2 / self._tau_s if self.estimator else 0.0  # (m/s)²/s, σ_v² = q τ/2
        self._e = np.zeros((3, 2))  # the estimator model's (e_p m, e_v m/s) per NED axis
        if self.estimator:  # the stationary distribution: σ_p, σ_v, correlation 1/√2 (σ_pv = σ_v² τ / 2)
            z = rng.standard_normal((3, 2))
            self._e[:, 1] = config.velocity_m_s * z[:, 1]
            self._e[:, 0] = config.position_m * (math.sqrt(0.5) * z[:, 1] + math.sqrt(0.5) * z[:, 0])

    def draw(self, t_s: float = 0.0) -> tuple[float, ...]:
        """12 noise values at time ``t_s`` (s; non-decreasing, used by the ``estimator`` model alone):
        position (m), velocity (m/s), roll/pitch/yaw (rad), FRD rates (rad/s)."""
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal((1024, 12)) * self._scale
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        if not self.estimator:
            return tuple(row.tolist())
        if self._t is not None and t_s > self._t:
            self._propagate(t_s - self._t)
        self._t = t_s if self._t is None else max(self._t, t_s)
        e = self._e
        return (float(e[0, 0]), float(e[1, 0]), float(e[2, 0]), float(e[0, 1]), float(e[1, 1]), float(e[2, 1]),
                *row[6:].tolist())

    def _propagate(self, h: float) -> None:
        """The estimator model's state ``h`` s on (class docstring), exactly: ``e ← Φ(h) e + n`` with ``n``
        of covariance ``Q_d(h) = q ∫₀ʰ e^{−2s/τ} [[s², s], [s, 1]] ds`` (its Cholesky factor)."""
        tau, q = self._tau_s, self._q
        a = 2.0 / tau
        ex = math.exp(-a * h)
        i0 = (1.0 - ex) / a
        i1 = (1.0 - ex * (1.0 + a * h)) / a ** 2
        i2 = (2.0 - ex * (a * a * h * h + 2.0 * a * h + 2.0)) / a ** 3
        qpp, qpv, qvv = q * i2, q * i1, q * i0
        l11 = math.sqrt(max(qpp, 0.0))
        l21 = qpv / l11 if l11 > 0.0 else 0.0
        l22 = math.sqrt(max(qvv - l21 * l21, 0.0))
        decay = math.exp(-h / tau)
        z = self.rng.standard_normal((3, 2))
        e = self._e
        ep = decay * (e[:, 0] + h * e[:, 1]) + l11 * z[:, 0]
        ev = decay * e[:, 1] + l21 * z[:, 0] + l22 * z[:, 1]
        e[:, 0], e[:, 1] = ep, ev

    def accelerometer(self, specific_force_frd: tuple[float, float, float]) -> tuple[float, float, float]:
        """What the accelerometer reads (FRD, m/s²): the specific force plus the configured bias and
        white noise (drawn only when its std is not zero, so other runs keep their random sequences)."""
        c = self.config
        fx, fy, fz = (f + b for f, b in zip(specific_force_frd, c.accel_bias_m_s2))
        if c.accel_m_s2 > 0.0:
            n = self.rng.standard_normal(3) * c.accel_m_s2
            fx, fy, fz = fx + float(n[0]), fy + float(n[1]), fz + float(n[2])
        return fx, fy, fz

"""Disturbance library: what the simulated world does to the vehicle and to its sensors.

Each ``[[disturbance]]`` entry acts on one axis of the external wrench of the plant (force along
north/east/down in N, or torque about roll/pitch/yaw in N·m):

- ``constant``: ``value`` from ``t0_s`` on (``t0_s = 0``: always) — a steady wind force;
- ``step``: ``value`` from ``t0_s`` on, the case that settling time is measured on;
- ``sinusoids``: ``Σ a_k sin(2π f_k t + φ_k)`` from ``t0_s`` on (the paper-style periodic disturbance);
- ``gust``: the ``1 − cos`` discrete gust, ``value/2 · (1 − cos(2π (t − t0)/T))`` for ``t0 ≤ t ≤ t0 + T``;
- ``turbulence``: first-order Gauss–Markov noise (Dryden-like), std ``value``, correlation time
  ``tau_s``, drawn from the scenario's seeded generator.

A ``[payload]`` adds ``mass_kg`` at ``t0_s`` (inertia unchanged); ``[sensor_noise]`` adds white
Gaussian noise to what the controller sees (never to the truth). All randomness comes from one
``numpy.random.Generator`` seeded by the scenario, so runs are repeatable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavlink_bridge.common.schema import ConfigError, param

__all__ = ["DisturbanceConfig", "PayloadConfig", "SensorNoiseConfig", "Disturbances", "SensorNoise", "AXES"]

AXES = ("north", "east", "down", "roll", "pitch", "yaw")
KINDS = ("constant", "step", "sinusoids", "gust", "turbulence")


@dataclass(frozen=True, slots=True)
class DisturbanceConfig:
    """One disturbance on one axis (module docstring); ``value`` in N (forces) or N·m (torques)."""

    kind: str = param(choices=KINDS)
    axis: str = param(choices=AXES)
    value: float = param(0.0, unit="N or N m", doc="level, step size, gust peak, or turbulence std")
    t0_s: float = param(0.0, unit="s", min=0.0, doc="start time")
    duration_s: float = param(1.0, unit="s", gt=0.0, doc="gust length T")
    amplitudes: tuple[float, ...] = param((), unit="N or N m", doc="sinusoid amplitudes")
    frequencies_hz: tuple[float, ...] = param((), unit="Hz", min=0.0, max=100.0)
    phases_deg: tuple[float, ...] = param((), unit="deg")
    tau_s: float = param(1.0, unit="s", gt=0.0, doc="turbulence correlation time")

    def check(self) -> None:
        if self.kind == "sinusoids":
            if not self.amplitudes or len(self.amplitudes) != len(self.frequencies_hz):
                raise ConfigError("frequencies_hz", "needs as many entries as amplitudes (and at least one)")
            if self.phases_deg and len(self.phases_deg) != len(self.amplitudes):
                raise ConfigError("phases_deg", "needs as many entries as amplitudes, or none")
        if self.kind == "turbulence" and self.value < 0.0:
            raise ConfigError("value", "turbulence std must be >= 0")


@dataclass(frozen=True, slots=True)
class PayloadConfig:
    """A payload picked up (``mass_kg > 0``) or dropped (``< 0``) at ``t0_s``."""

    mass_kg: float = param(0.0, unit="kg", min=-50.0, max=50.0)
    t0_s: float = param(0.0, unit="s", min=0.0)


@dataclass(frozen=True, slots=True)
class SensorNoiseConfig:
    """Standard deviations of white noise on the controller's measurements."""

    position_m: float = param(0.0, unit="m", min=0.0)
    velocity_m_s: float = param(0.0, unit="m/s", min=0.0)
    attitude_rad: float = param(0.0, unit="rad", min=0.0)
    rate_rad_s: float = param(0.0, unit="rad/s", min=0.0)


class _Turbulence:
    """``x_{k+1} = a x_k + σ √(1 − a²) w_k``, ``a = e^{−dt/τ}``: stationary std σ, correlation time τ."""

    __slots__ = ("sigma", "tau", "x", "rng", "_buf", "_i", "_dt", "_a", "_b")

    def __init__(self, sigma: float, tau: float, rng: np.random.Generator) -> None:
        self.sigma, self.tau, self.rng = sigma, tau, rng
        self.x = sigma * float(rng.standard_normal())
        self._buf = rng.standard_normal(4096)
        self._i = 0
        self._dt, self._a, self._b = -1.0, 0.0, 0.0

    def advance(self, dt: float) -> float:
        if dt != self._dt:
            self._dt = dt
            self._a = math.exp(-dt / self.tau)
            self._b = self.sigma * math.sqrt(1.0 - self._a * self._a)
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal(4096)
            self._i = 0
        self.x = self._a * self.x + self._b * float(self._buf[self._i])
        self._i += 1
        return self.x


class Disturbances:
    """The external wrench of a scenario as a function of time (sampled in increasing time).

    Parameters
    ----------
    entries : sequence of DisturbanceConfig
    payload : PayloadConfig
    rng : numpy.random.Generator
        Seeded generator for the turbulence.
    """

    def __init__(self, entries: tuple[DisturbanceConfig, ...], payload: PayloadConfig,
                 rng: np.random.Generator) -> None:
        self.entries = entries
        self.payload = payload
        # flattened for the per-physics-step evaluation: (axis, value, t0), (axis, a, 2πf, phase, t0), ...
        self._levels: list[tuple[int, float, float]] = []
        self._sines: list[tuple[int, float, float, float, float]] = []
        self._gusts: list[tuple[int, float, float, float]] = []
        self._turb: list[tuple[int, _Turbulence, float]] = []
        for d in entries:
            axis = AXES.index(d.axis)
            if d.kind == "turbulence":
                self._turb.append((axis, _Turbulence(d.value, d.tau_s, rng), d.t0_s))
            elif d.kind in ("constant", "step"):
                self._levels.append((axis, d.value, d.t0_s))
            elif d.kind == "sinusoids":
                phases = d.phases_deg or (0.0,) * len(d.amplitudes)
                for a, f, ph in zip(d.amplitudes, d.frequencies_hz, phases):
                    self._sines.append((axis, a, 2.0 * math.pi * f, math.radians(ph), d.t0_s))
            else:
                self._gusts.append((axis, d.value, d.t0_s, d.duration_s))
        self._last_t = 0.0

    @property
    def step_time_s(self) -> float | None:
        """When the first step-like event (a ``step`` disturbance or a payload change) happens, if any."""
        times = [d.t0_s for d in self.entries if d.kind == "step"]
        if self.payload.mass_kg != 0.0:
            times.append(self.payload.t0_s)
        return min(times) if times else None

    def extra_mass_kg(self, t: float) -> float:
        """Payload mass on board at ``t`` (kg)."""
        return self.payload.mass_kg if t >= self.payload.t0_s and self.payload.mass_kg != 0.0 else 0.0

    def sample(self, t: float) -> tuple[float, float, float, float, float, float]:
        """The wrench at ``t`` (s): NED force (N) and torque (N·m). Advances the turbulence to ``t``."""
        w = [0.0] * 6
        for axis, value, t0 in self._levels:
            if t >= t0:
                w[axis] += value
        sin = math.sin
        for axis, a, omega, ph, t0 in self._sines:
            if t >= t0:
                w[axis] += a * sin(omega * (t - t0) + ph)
        for axis, value, t0, dur in self._gusts:
            if t0 <= t <= t0 + dur:
                w[axis] += 0.5 * value * (1.0 - math.cos(2.0 * math.pi * (t - t0) / dur))
        if self._turb:
            dt = t - self._last_t
            for axis, turb, t0 in self._turb:
                x = turb.advance(dt) if dt > 0.0 else turb.x
                if t >= t0:
                    w[axis] += x
        self._last_t = t
        return w[0], w[1], w[2], w[3], w[4], w[5]


class SensorNoise:
    """White measurement noise on position, velocity, attitude (roll/pitch/yaw) and body rates."""

    def __init__(self, config: SensorNoiseConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.enabled = any((config.position_m, config.velocity_m_s, config.attitude_rad, config.rate_rad_s))
        self._scale = np.repeat([config.position_m, config.velocity_m_s, config.attitude_rad,
                                 config.rate_rad_s], 3)
        self._buf = np.zeros((0, 12))
        self._i = 0

    def draw(self) -> tuple[float, ...]:
        """12 noise values: position (m), velocity (m/s), roll/pitch/yaw (rad), FRD rates (rad/s)."""
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal((1024, 12)) * self._scale
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return tuple(row.tolist())

"""Scenario files: what the world does (disturbances, payload, a weak motor, sensor noise), how long, how fast.

A scenario TOML's ``[reference]`` table belongs to the companion (its trajectory); the SITL ignores it
and the companion's simulator validates it. Everything else is validated here.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from mavlink_bridge.common.configfile import read_table
from mavlink_bridge.common.schema import ConfigError, build, param
from sitl.physics.disturbance import DisturbanceConfig, MotorFaultConfig, PayloadConfig, SensorNoiseConfig

__all__ = ["ScenarioConfig", "load_scenario", "COMPANION_TABLES"]

COMPANION_TABLES = ("reference",)
FORCE_AXES = ("north", "east", "down")


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """A simulated flight condition (module docstring)."""

    name: str = param("scenario")
    description: str = param("")
    duration_s: float = param(30.0, unit="s", gt=0.0, max=3600.0)
    seed: int = param(1, min=0)
    controller_rate_hz: float = param(250.0, unit="Hz", min=10.0, max=2000.0)
    disturbance: tuple[DisturbanceConfig, ...] = param(())
    payload: PayloadConfig = param(default_factory=PayloadConfig)
    motor_fault: MotorFaultConfig = param(default_factory=MotorFaultConfig)
    sensor_noise: SensorNoiseConfig = param(default_factory=SensorNoiseConfig)
    weight_relative: bool = param(False, doc="force disturbances (value, amplitudes on north, east, down) are "
                                  "in units of the vehicle's weight m g, and the payload in units of its mass: "
                                  "one scenario file for vehicles of any size (torques stay in N m)")

    def for_vehicle(self, mass_kg: float, gravity_m_s2: float) -> ScenarioConfig:
        """This scenario in absolute units for a vehicle of ``mass_kg`` (itself unless ``weight_relative``)."""
        if not self.weight_relative:
            return self
        w = mass_kg * gravity_m_s2

        def force(d: DisturbanceConfig) -> DisturbanceConfig:
            if d.axis not in FORCE_AXES:
                return d
            return dataclasses.replace(d, value=d.value * w, amplitudes=tuple(a * w for a in d.amplitudes))

        return dataclasses.replace(self, weight_relative=False, disturbance=tuple(force(d) for d in self.disturbance),
                                   payload=dataclasses.replace(self.payload, mass_kg=self.payload.mass_kg * mass_kg))


def load_scenario(path: str | Path) -> tuple[ScenarioConfig, dict]:
    """Load a scenario; returns it and the companion's tables (``reference``) unvalidated."""
    table = read_table(path)
    companion = {k: table.pop(k) for k in COMPANION_TABLES if k in table}
    try:
        return build(ScenarioConfig, table), companion
    except ConfigError as exc:
        raise exc.within(file=str(path)) from None

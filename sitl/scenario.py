"""Scenario files: what the world does (disturbances, payload, sensor noise), how long, how fast.

A scenario TOML's ``[reference]`` table belongs to the companion (its trajectory); the SITL ignores it
and the companion's simulator validates it. Everything else is validated here.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mavlink_bridge.common.configfile import read_table
from mavlink_bridge.common.schema import ConfigError, build, param
from sitl.physics.disturbance import DisturbanceConfig, PayloadConfig, SensorNoiseConfig

__all__ = ["ScenarioConfig", "load_scenario", "COMPANION_TABLES"]

COMPANION_TABLES = ("reference",)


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
    sensor_noise: SensorNoiseConfig = param(default_factory=SensorNoiseConfig)


def load_scenario(path: str | Path) -> tuple[ScenarioConfig, dict]:
    """Load a scenario; returns it and the companion's tables (``reference``) unvalidated."""
    table = read_table(path)
    companion = {k: table.pop(k) for k in COMPANION_TABLES if k in table}
    try:
        return build(ScenarioConfig, table), companion
    except ConfigError as exc:
        raise exc.within(file=str(path)) from None

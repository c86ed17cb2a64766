"""The companion's configuration file: ``[controller]`` (see :mod:`companion.control.config`).

Only this module (and :mod:`mavlink_bridge.configfile`) reads config files in the companion.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mavlink_bridge.configfile import load, read_table
from mavlink_bridge.schema import ConfigError, build, param
from sitl.scenario import ScenarioConfig, load_scenario
from sitl.vehicle import VehicleConfig

from .control.config import ControllerConfig
from .trajectory import TrajectoryConfig

__all__ = ["CompanionConfig", "load_companion", "load_vehicle", "load_scenario_with_reference", "CONFIG_DIR"]

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
"""The repository's ``configs/`` folder (for defaults when run from a checkout)."""


@dataclass(frozen=True, slots=True)
class CompanionConfig:
    """The whole companion config file."""

    controller: ControllerConfig = param(default_factory=ControllerConfig)


def load_companion(path: str | Path | None) -> CompanionConfig:
    """Load a companion config; ``None`` gives the built-in defaults (validated the same way)."""
    if path is None:
        return build(CompanionConfig, {})
    return load(CompanionConfig, path)


def load_vehicle(path: str | Path | None) -> VehicleConfig:
    """Load a vehicle truth file for the simulator (the SITL side); ``None`` gives the defaults."""
    if path is None:
        return build(VehicleConfig, {})
    return load(VehicleConfig, path)


def load_scenario_with_reference(path: str | Path) -> tuple[ScenarioConfig, TrajectoryConfig]:
    """A scenario and its ``[reference]`` trajectory (validated here: it is the companion's table)."""
    scenario, tables = load_scenario(path)
    try:
        reference = build(TrajectoryConfig, tables.get("reference", {}), prefix="reference")
    except ConfigError as exc:
        raise exc.within(file=str(path)) from None
    return scenario, reference


def read_raw(path: str | Path) -> dict:
    """The parsed TOML table of ``path`` (for tools that inspect a file)."""
    return read_table(path)

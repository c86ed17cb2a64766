"""Config loaders of the offline side: the vehicle's truth and the scenarios (they come from ``sitl``).

Only :mod:`companion.offline` may import ``sitl``; the flight path (:mod:`companion.config`) never reads
a vehicle's truth file.
"""
from __future__ import annotations

from pathlib import Path

from companion.guidance.trajectory import TrajectoryConfig
from mavlink_bridge.common.configfile import load
from mavlink_bridge.common.schema import ConfigError, build
from sitl.physics.airframe import VehicleConfig
from sitl.scenario import ScenarioConfig, load_scenario

__all__ = ["load_vehicle", "load_scenario_with_reference"]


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

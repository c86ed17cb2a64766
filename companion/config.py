"""The companion's configuration file: ``[controller]`` (see :mod:`companion.control.config`).

Only this module (and :mod:`mavlink_bridge.configfile`) reads config files in the companion.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mavlink_bridge.configfile import load
from mavlink_bridge.schema import ConfigError, build, param
from mavlink_bridge.telemetry import ZenohConfig
from sitl.scenario import ScenarioConfig, load_scenario
from sitl.vehicle import VehicleConfig

from .control.config import ControllerConfig
from .mission import GeofenceConfig, MissionConfig
from .offboard import OffboardConfig
from .trajectory import TrajectoryConfig

__all__ = ["CompanionConfig", "ThrustMapConfig", "LinkConfig", "load_mission", "load_companion", "load_vehicle", "load_scenario_with_reference", "CONFIG_DIR"]

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
"""The repository's ``configs/`` folder (for defaults when run from a checkout)."""


@dataclass(frozen=True, slots=True)
class ThrustMapConfig:
    """How the companion turns collective thrust (N) into MAVLink's normalised thrust — its own belief,
    never the vehicle's truth (a wrong value is a disturbance for the observer)."""

    kind: str = param("linear", choices=("linear", "hover"),
                      doc="linear: u / max_thrust_n (PX4); hover: hover_throttle · u / (m g) (ArduPilot)")
    max_thrust_n: float = param(20.0, unit="N", gt=0.0)
    hover_throttle: float = param(0.325, gt=0.0, lt=1.0)

    def normalise(self, thrust_n: float, mass_kg: float, gravity_m_s2: float) -> float:
        x = thrust_n / self.max_thrust_n if self.kind == "linear" else \
            self.hover_throttle * thrust_n / (mass_kg * gravity_m_s2)
        return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """The MAVLink side of the companion."""

    connection: str = param("udpin:127.0.0.1:14540", doc="where a PX4-style SITL sends offboard traffic")
    system_id: int = param(1, min=1, max=255)
    component_id: int = param(191, min=1, max=255, doc="MAV_COMP_ID_ONBOARD_COMPUTER")
    profile: str = param("auto", choices=("auto", "px4", "ardupilot"), doc="auto: from HEARTBEAT.autopilot")
    loop_rate_hz: float = param(100.0, unit="Hz", min=50.0, max=250.0)
    command_timeout_s: float = param(0.5, unit="s", gt=0.0)
    command_retries: int = param(3, min=0, max=20)
    lockstep: bool = param(False, doc="drive the loop by telemetry arrival (a lockstep SITL)")


@dataclass(frozen=True, slots=True)
class CompanionConfig:
    """The whole companion config file."""

    controller: ControllerConfig = param(default_factory=ControllerConfig)
    thrust_map: ThrustMapConfig = param(default_factory=ThrustMapConfig)
    link: LinkConfig = param(default_factory=LinkConfig)
    offboard: OffboardConfig = param(default_factory=OffboardConfig)
    geofence: GeofenceConfig = param(default_factory=GeofenceConfig)
    zenoh: ZenohConfig = param(default_factory=lambda: ZenohConfig(enabled=False))


def load_mission(path: str | Path) -> MissionConfig:
    """Load a mission TOML."""
    return load(MissionConfig, path)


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

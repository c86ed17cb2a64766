"""The companion's configuration file: ``[controller]`` (see :mod:`companion.control.config`), ``[thrust_map]``,
``[link]``, ``[offboard]``, ``[geofence]``, ``[touchdown]``, ``[limit_cycle]``, ``[zenoh]``; and its mission files.

A companion file is an overlay on the bundled ``companion/default.toml``: it lists only what differs. The
same defaults fly the zoo's vehicles (``configs/zoo/``) with only the mass and the thrust map changed, but
for the slowest (heavy_550), which needs ``fly --identify`` (on the defaults its position loop limit-cycles
until ``[limit_cycle]`` falls back to the cautious bandwidths). This module imports nothing of ``sitl``:
the flight path never reads a vehicle's truth (:mod:`companion.offline.configs` does, for the simulator).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from companion.control.config import ControllerConfig
from companion.flight.offboard import OffboardConfig
from companion.flight.safety import LimitCycleConfig, TouchdownConfig
from companion.guidance.mission import GeofenceConfig, MissionConfig
from mavlink_bridge.common.configfile import builtin_config, load
from mavlink_bridge.common.schema import param
from mavlink_bridge.telemetry.publisher import ZenohConfig

__all__ = ["CompanionConfig", "ThrustMapConfig", "LinkConfig", "load_mission", "load_companion", "DEFAULT_CONFIG"]

DEFAULT_CONFIG = "companion/default.toml"
"""The bundled base of every companion config, and the config of ``sim``, ``fly`` and ``demo``."""


@dataclass(frozen=True, slots=True)
class ThrustMapConfig:
    """How the companion turns collective thrust (N) into MAVLink's normalised thrust — its own belief,
    never the vehicle's truth (a wrong value is a disturbance for the observer)."""

    kind: str = param("linear", choices=("linear", "hover"),
                      doc="linear: u / max_thrust_n (PX4); hover: hover_throttle · u / (m g) (ArduPilot)")
    max_thrust_n: float = param(20.0, max=10000, unit="N", gt=0.0)
    hover_throttle: float = param(0.325, gt=0.0, lt=1.0)

    def full_scale_n(self, mass_kg: float, gravity_m_s2: float) -> float:
        """The thrust (N) this map takes a normalised thrust of 1 for (``normalise`` is linear up to it)."""
        return self.max_thrust_n if self.kind == "linear" else mass_kg * gravity_m_s2 / self.hover_throttle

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
    command_timeout_s: float = param(0.5, max=10, unit="s", gt=0.0)
    command_retries: int = param(3, min=0, max=20)
    lockstep: bool = param(False, doc="drive the loop by telemetry arrival (a lockstep SITL)")
    signing_key_file: str = param("", doc="MAVLink 2 signing: a file with the 32-byte key (64 hex digits); "
                                  "empty: unsigned")
    signing_state_file: str = param("", doc="where the signing timestamps persist across runs (default: "
                                    "the key file's path + .timestamps.json)")


@dataclass(frozen=True, slots=True)
class CompanionConfig:
    """The whole companion config file."""

    controller: ControllerConfig = param(default_factory=ControllerConfig)
    thrust_map: ThrustMapConfig = param(default_factory=ThrustMapConfig)
    link: LinkConfig = param(default_factory=LinkConfig)
    offboard: OffboardConfig = param(default_factory=OffboardConfig)
    geofence: GeofenceConfig = param(default_factory=GeofenceConfig)
    touchdown: TouchdownConfig = param(default_factory=TouchdownConfig)
    limit_cycle: LimitCycleConfig = param(default_factory=LimitCycleConfig)
    zenoh: ZenohConfig = param(default_factory=lambda: ZenohConfig(enabled=False))


def load_mission(path: str | Path) -> MissionConfig:
    """Load a mission TOML."""
    return load(MissionConfig, path)


def load_companion(path: str | Path | None) -> CompanionConfig:
    """Load a companion config as an overlay on the bundled ``default.toml``; ``None`` gives that default."""
    base = builtin_config(DEFAULT_CONFIG)
    return load(CompanionConfig, base if path is None else path, base=base)

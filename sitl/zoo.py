"""The vehicle zoo: whole vehicles (airframe truth, autopilot tuning, link delays) to fly the controller
against, from a 30 g micro to a 2.8 kg 550-class, with attitude loops from stiff to sluggish.

A zoo file (``configs/zoo/<name>.toml``) has ``name``, ``description``, ``sources`` (where each value
comes from, or how it is derived) and three tables: ``[vehicle]`` (:class:`~sitl.physics.airframe.VehicleConfig`),
``[autopilot]`` (:class:`~sitl.autopilot.modes.AutopilotConfig`) and ``[transport]``
(:class:`~sitl.simulation.TransportConfig`). ``sitl run --zoo NAME`` flies one over MAVLink and
``companion sim --zoo NAME`` flies the companion's thrust-attitude controller behind it offline.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mavlink_bridge.common.configfile import builtin_config_dir, load
from mavlink_bridge.common.schema import ConfigError, param
from sitl.autopilot.modes import AutopilotConfig
from sitl.physics.airframe import VehicleConfig
from sitl.simulation import TransportConfig

__all__ = ["ZooVehicle", "load_zoo", "zoo_names", "zoo_path"]


@dataclass(frozen=True, slots=True)
class ZooVehicle:
    """One vehicle of the zoo (module docstring)."""

    name: str = param("vehicle")
    description: str = param("")
    sources: tuple[str, ...] = param((), doc="where each value comes from, or how it is derived")
    vehicle: VehicleConfig = param(default_factory=VehicleConfig)
    autopilot: AutopilotConfig = param(default_factory=AutopilotConfig)
    transport: TransportConfig = param(default_factory=TransportConfig)

    def check(self) -> None:
        if self.autopilot.rate_p[0] * self.vehicle.motor_time_constant_s > 1.0:
            raise ConfigError("autopilot.rate_p", f"roll rate gain {self.autopilot.rate_p[0]} /s is beyond the "
                              f"{self.vehicle.motor_time_constant_s * 1000:.0f} ms motors (rate_p · τ_motor must be "
                              "<= 1): that autopilot would oscillate on its own")

    @property
    def attitude_time_constant_s(self) -> float:
        """The attitude loop's nominal time constant, 1 / attitude_p (roll), s."""
        return 1.0 / self.autopilot.attitude_p[0]


def zoo_names() -> tuple[str, ...]:
    """The bundled zoo vehicles."""
    return tuple(sorted(p.stem for p in (builtin_config_dir() / "zoo").glob("*.toml")))


def zoo_path(name_or_path: str) -> Path:
    """A bundled zoo vehicle by name, or a zoo file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    bundled = builtin_config_dir() / "zoo" / f"{name_or_path}.toml"
    if not bundled.is_file():
        raise ConfigError("--zoo", f"no zoo vehicle {name_or_path!r}; bundled: {', '.join(zoo_names())}")
    return bundled


def load_zoo(name_or_path: str) -> ZooVehicle:
    """Load a zoo vehicle (a bundled name or a file); errors name the file, the key and the reason."""
    return load(ZooVehicle, zoo_path(name_or_path))

"""The paper's adaptive neural controller as a pure library (numpy/scipy and the standard library).

B-spline networks compute each channel's PID gains on-line; a linear extended state observer
estimates and cancels the lumped disturbance (Yañez-Badillo, Tapia-Olvera, Beltran-Carbajal,
"Adaptive Neural Motion Control of a Quadrotor UAV", Vehicles 2020, 2, 468–490; CONTROL.md fills
what the stored text leaves out). The only non-numpy import is the pure frame math of
:mod:`mavlink_bridge.common.frames` and the schema of :mod:`mavlink_bridge.common.schema` (both stdlib only).

Frames: NED world, FRD body, Hamilton scalar-first quaternions ``q_nb`` (body → NED).
"""
import dataclasses

from companion.control.config import (
    CONTROLLER_KINDS,
    BsnnConfig,
    ChannelConfig,
    ControllerConfig,
    LimitsConfig,
    ModelConfig,
    ResponseConfig,
)
from companion.control.controller import (
    ControllerStatus,
    PaperController,
    Reference,
    ThrustAttitudeController,
    ThrustAttitudeSetpoint,
    TorqueCommand,
    VehicleState,
    hover_reference,
)

__all__ = ["ResponseConfig", "BsnnConfig", "ChannelConfig", "ControllerConfig", "LimitsConfig", "ModelConfig",
           "CONTROLLER_KINDS", "ControllerStatus", "PaperController", "Reference",
           "ThrustAttitudeController", "ThrustAttitudeSetpoint", "TorqueCommand", "VehicleState",
           "hover_reference", "controller_for_mass"]


def controller_for_mass(mass_kg: float, kind: str = "bsnn", dt: float = 0.01,
                        max_thrust_n: float | None = None) -> ThrustAttitudeController:
    """A thrust-and-attitude controller from the defaults with only the vehicle mass (kg) changed, and with
    ``max_thrust_n`` (N, the vehicle's full thrust) the thrust limits too: 5 % and 95 % of it, as the zoo
    flies (:meth:`LimitsConfig.for_vehicle_thrust`). Without it the defaults' 0.5–18 N stay, and a mass
    whose weight is outside them is refused (:meth:`ControllerConfig.check`)."""
    cfg = ControllerConfig(kind=kind)
    limits = cfg.limits if max_thrust_n is None else cfg.limits.for_vehicle_thrust(max_thrust_n)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, mass_kg=mass_kg), limits=limits)
    return ThrustAttitudeController(cfg, dt)

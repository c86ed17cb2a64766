"""The vehicle's truth: physical parameters of the simulated quadrotor (read by the SITL only).

The companion never reads this file; its own nominal model lives in its controller config, so a
difference between the two is a real model error, as in flight.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mavlink_bridge.common.schema import ConfigError, param

__all__ = ["VehicleConfig"]


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """A plus-frame quadrotor (paper eq. 1) and how it is simulated.

    Rotor layout in FRD (what makes eq. 1 hold with thrust along −z): rotor 1 aft (x = −l),
    2 left (y = −l), 3 front (x = +l), 4 right (y = +l); rotors 1 and 3 spin counter-clockwise seen
    from above, 2 and 4 clockwise.
    """

    name: str = param("vehicle")
    model: str = param("rigid_body", choices=("paper", "rigid_body"),
                       doc="paper: eq. 7 in Euler angles; rigid_body: eqs. 3-4 with a quaternion")
    mass_kg: float = param(0.65, unit="kg", gt=0.0, max=100.0)
    inertia_kg_m2: tuple[float, float, float] = param((7.5e-3, 7.5e-3, 1.3e-2), unit="kg m^2", gt=0.0)
    rotor_inertia_kg_m2: float = param(6.0e-5, unit="kg m^2", min=0.0)
    arm_length_m: float = param(0.23, unit="m", gt=0.0, max=5.0)
    thrust_coefficient_n_s2: float = param(3.13e-5, unit="N s^2/rad^2", gt=0.0, doc="F = k_f ω²")
    drag_coefficient_n_m_s2: float = param(7.5e-7, unit="N m s^2/rad^2", gt=0.0, doc="τ_M = k_m ω²")
    rotor_speed_min_rad_s: float = param(30.0, unit="rad/s", min=0.0)
    rotor_speed_max_rad_s: float = param(400.0, unit="rad/s", gt=0.0)
    motor_time_constant_s: float = param(0.03, unit="s", gt=0.0, max=1.0, doc="first-order rotor lag")
    gravity_m_s2: float = param(9.81, unit="m/s^2", gt=0.0)
    physics_rate_hz: float = param(1000.0, unit="Hz", min=200.0, max=20000.0, doc="fixed RK4 step rate")
    linear_drag_n_s_m: float = param(0.0, unit="N s/m", min=0.0, doc="isotropic translational drag")
    quadratic_drag_n_s2_m2: float = param(0.0, unit="N s^2/m^2", min=0.0, max=10.0,
                                          doc="body drag ½ ρ C_d A: F = −k |v| v (NED)")
    rotor_drag_1_s: float = param(0.0, unit="1/s", min=0.0, max=5.0,
                                  doc="rotor (blade-flapping) drag: body-x/y acceleration −k (u / m g) v_body")

    def check(self) -> None:
        if self.rotor_speed_max_rad_s <= self.rotor_speed_min_rad_s:
            raise ConfigError("rotor_speed_max_rad_s", "must exceed rotor_speed_min_rad_s")
        if self.max_thrust_n <= self.mass_kg * self.gravity_m_s2 * 1.2:
            raise ConfigError("rotor_speed_max_rad_s",
                              f"thrust-to-weight {self.thrust_to_weight:.2f} (maximum thrust {self.max_thrust_n:.2f} N"
                              f" for {self.mass_kg} kg) is below 1.2: the vehicle could not climb or manoeuvre")

    @property
    def thrust_to_weight(self) -> float:
        """Maximum collective thrust over weight."""
        return self.max_thrust_n / (self.mass_kg * self.gravity_m_s2)

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust at full rotor speed, N."""
        return 4.0 * self.thrust_coefficient_n_s2 * self.rotor_speed_max_rad_s ** 2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed that holds the vehicle's weight, rad/s."""
        return math.sqrt(self.mass_kg * self.gravity_m_s2 / (4.0 * self.thrust_coefficient_n_s2))

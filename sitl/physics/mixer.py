"""Plus-frame rotor mixer (paper eq. 1) with honest saturation.

Forward map, with ``F_i = k_f ω_i²`` and ``κ = k_m / k_f``:

.. math::

    u = F_1 + F_2 + F_3 + F_4, \\quad τ_φ = (F_2 − F_4) l, \\quad τ_θ = (F_3 − F_1) l,
    \\quad τ_ψ = κ (F_1 − F_2 + F_3 − F_4)

Its inverse gives the rotor forces for a demanded ``(u, τ)``. When a force leaves
``[k_f ω_min², k_f ω_max²]`` the mixer first gives up yaw torque (scaled down as far as needed), then
clips the forces; it reports that it saturated and what wrench the clipped rotors actually produce
(never a negative thrust, never a silent clip).
"""
from __future__ import annotations

import math
from typing import NamedTuple

from sitl.physics.airframe import VehicleConfig

__all__ = ["Mixer", "MixerOutput"]


class MixerOutput(NamedTuple):
    """Rotor speed commands (rad/s) and the wrench they produce: thrust (N), FRD torques (N·m)."""

    rotor_speed_rad_s: tuple[float, float, float, float]
    thrust_n: float
    torque_frd_n_m: tuple[float, float, float]
    saturated: bool


class Mixer:
    """Eq. 1 and its inverse for one vehicle (module docstring)."""

    __slots__ = ("l", "kappa", "kf", "f_min", "f_max")

    def __init__(self, vehicle: VehicleConfig) -> None:
        self.l = vehicle.arm_length_m
        self.kf = vehicle.thrust_coefficient_n_s2
        self.kappa = vehicle.drag_coefficient_n_m_s2 / vehicle.thrust_coefficient_n_s2
        self.f_min = self.kf * vehicle.rotor_speed_min_rad_s ** 2
        self.f_max = self.kf * vehicle.rotor_speed_max_rad_s ** 2

    def wrench(self, forces_n: tuple[float, float, float, float]) -> tuple[float, tuple[float, float, float]]:
        """Forward map: rotor forces (N) → thrust (N) and FRD torques (N·m)."""
        f1, f2, f3, f4 = forces_n
        return f1 + f2 + f3 + f4, ((f2 - f4) * self.l, (f3 - f1) * self.l, self.kappa * (f1 - f2 + f3 - f4))

    def full_torques_n_m(self) -> tuple[float, float, float]:
        """Each axis's torque (N·m, FRD) with its rotors from their least to their greatest force, the others
        held (eq. 1): roll and pitch ``l (F_max − F_min)``, yaw ``2 κ (F_max − F_min)``. What PX4 calls a
        normalised torque of 1 on that axis."""
        span = self.f_max - self.f_min
        return self.l * span, self.l * span, 2.0 * self.kappa * span

    def _forces(self, u: float, b: float, c: float, d: float) -> tuple[float, float, float, float]:
        s13, s24 = 0.5 * (u + d), 0.5 * (u - d)
        return 0.5 * (s13 - c), 0.5 * (s24 + b), 0.5 * (s13 + c), 0.5 * (s24 - b)

    def mix(self, thrust_n: float, torque_frd_n_m: tuple[float, float, float]) -> MixerOutput:
        """Inverse map with saturation: demanded thrust (N) and torques (N·m) → rotor speeds (rad/s)."""
        lo, hi = self.f_min, self.f_max
        b, c = torque_frd_n_m[0] / self.l, torque_frd_n_m[1] / self.l
        d = torque_frd_n_m[2] / self.kappa
        f = self._forces(thrust_n, b, c, d)
        saturated = False
        if min(f) < lo or max(f) > hi:
            saturated = True
            f0 = self._forces(thrust_n, b, c, 0.0)
            if min(f0) >= lo and max(f0) <= hi:
                # largest yaw fraction α ∈ [0, 1] that keeps every force in range (F_i is linear in α)
                alpha = 1.0
                for fi, f0i in zip(f, f0):
                    delta = fi - f0i
                    if delta > 0.0 and fi > hi:
                        alpha = min(alpha, (hi - f0i) / delta)
                    elif delta < 0.0 and fi < lo:
                        alpha = min(alpha, (lo - f0i) / delta)
                f = self._forces(thrust_n, b, c, alpha * d)
            else:
                f = f0
            f = tuple(lo if x < lo else (hi if x > hi else x) for x in f)  # type: ignore[assignment]
        kf = self.kf
        speeds = tuple(math.sqrt(x / kf) for x in f)
        u, tau = self.wrench(f)
        return MixerOutput(speeds, u, tau, saturated)  # type: ignore[arg-type]

"""Attitude stage: φ, θ, ψ channels → body torques with model compensation (paper eq. 11).

.. math::

    τ_φ = J_x v_φ − (J_y − J_z) \\dot θ \\dot ψ + J_r \\dot θ Ω

    τ_θ = J_y v_θ − (J_z − J_x) \\dot φ \\dot ψ − J_r \\dot φ Ω

    τ_ψ = J_z v_ψ − (J_x − J_y) \\dot φ \\dot θ

The stored text of eq. 7 prints ``(J_x − J_z)`` in the θ row while eq. 11 compensates
``(J_z − J_x)``; Euler's rigid-body equations give ``(J_z − J_x)``, used here and in the plant.
``Ω = ω_1 − ω_2 + ω_3 − ω_4`` (rad/s) is the signed rotor-speed sum of the gyroscopic term: 0 when
the rotor speeds are not known (it is 0 at hover anyway). The angle rates are the measured FRD body
rates, as the paper assumes before eq. 7 (``φ̇ ≈ ω_x, θ̇ ≈ ω_y, ψ̇ ≈ ω_z``); the exact map ``W_η⁻¹``
(eq. 5–6) was tried and put roll/pitch activity into the yaw channel's disturbance.
"""
from __future__ import annotations

from companion.control.config import ControllerConfig
from companion.control.position import make_channel

__all__ = ["AttitudeStage"]


class AttitudeStage:
    """The roll, pitch and yaw channels and the torque law of eq. 11 (module docstring)."""

    __slots__ = ("roll", "pitch", "yaw", "jx", "jy", "jz", "jr", "_comp")

    def __init__(self, config: ControllerConfig, dt: float) -> None:
        self.roll = make_channel(config, "attitude_rp", dt)
        self.pitch = make_channel(config, "attitude_rp", dt)
        self.yaw = make_channel(config, "attitude_yaw", dt, wrap=True)
        self.jx, self.jy, self.jz = config.model.inertia_kg_m2
        self.jr = config.model.rotor_inertia_kg_m2
        self._comp = (0.0, 0.0, 0.0)

    def update(self, euler: tuple[float, float, float], euler_rates: tuple[float, float, float],
               ref: tuple[float, float, float], ref_rates: tuple[float, float, float],
               ref_accels: tuple[float, float, float], rotor_speed_sum_rad_s: float, dt: float,
               adapt: bool) -> tuple[float, float, float]:
        """One step; returns FRD torques ``(τ_φ, τ_θ, τ_ψ)`` in N·m.

        ``euler`` = measured (φ, θ, ψ) in rad with ψ continuous (unwrapped); ``euler_rates`` their
        rates (rad/s); ``ref``, ``ref_rates``, ``ref_accels`` the references and their derivatives.
        """
        droll, dpitch, dyaw = euler_rates
        v_r = self.roll.update(euler[0], droll, ref[0], ref_rates[0], ref_accels[0], dt, adapt)
        v_p = self.pitch.update(euler[1], dpitch, ref[1], ref_rates[1], ref_accels[1], dt, adapt)
        v_y = self.yaw.update(euler[2], dyaw, ref[2], ref_rates[2], ref_accels[2], dt, adapt)
        jx, jy, jz, jr = self.jx, self.jy, self.jz, self.jr
        om = rotor_speed_sum_rad_s
        c_r = -(jy - jz) * dpitch * dyaw + jr * dpitch * om
        c_p = -(jz - jx) * droll * dyaw - jr * droll * om
        c_y = -(jx - jy) * droll * dpitch
        self._comp = (c_r, c_p, c_y)
        return jx * v_r + c_r, jy * v_p + c_p, jz * v_y + c_y

    def apply(self, torque_applied_frd_n_m: tuple[float, float, float]) -> None:
        """Report the torques the mixer could actually produce (after rotor limits)."""
        c_r, c_p, c_y = self._comp
        t_r, t_p, t_y = torque_applied_frd_n_m
        self.roll.apply((t_r - c_r) / self.jx)
        self.pitch.apply((t_p - c_p) / self.jy)
        self.yaw.apply((t_y - c_y) / self.jz)

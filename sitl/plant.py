"""The quadrotor plant: the paper's eq. 7 model or the full rigid body (eqs. 3–4), RK4 on plain floats.

``paper`` (eq. 7, with z down; CONTROL.md §1–2), state ``[n, e, d, v_n, v_e, v_d, φ, θ, ψ, φ̇, θ̇, ψ̇]``:

.. math::

    a_f = −\\tfrac{u}{m}\\sin θ, \\quad a_r = \\tfrac{u}{m}\\cos θ \\sin φ, \\quad
    \\ddot d = g − \\tfrac{u}{m}\\cos θ \\cos φ + d_d/m

    J_x \\ddot φ = (J_y − J_z)\\dot θ \\dot ψ − J_r Ω \\dot θ + τ_φ + d_φ, \\;
    J_y \\ddot θ = (J_z − J_x)\\dot φ \\dot ψ + J_r Ω \\dot φ + τ_θ + d_θ, \\;
    J_z \\ddot ψ = (J_x − J_y)\\dot φ \\dot θ + τ_ψ + d_ψ

where the heading-frame accelerations ``(a_f, a_r)`` of eq. 7's x, y rows (stated at ψ = 0) are
rotated by ψ into north/east (exactly eq. 7 at ψ = 0). The θ row uses ``(J_z − J_x)``: the stored text
of eq. 7 prints ``(J_x − J_z)``, but Euler's equations (and the paper's own eq. 11) give ``(J_z − J_x)``.

``rigid_body`` (eqs. 3–4), state ``[n, e, d, v_n, v_e, v_d, q_w, q_x, q_y, q_z, p, q, r]``:

.. math::

    m \\dot v = −u R(q) e_3 + m g e_3 + d_F, \\quad \\dot q = \\tfrac12 q ⊗ (0, ω), \\quad
    J \\dot ω = −ω × J ω − J_r Ω\\,(ω × e_3) + τ + d_τ

Rotors: first-order lag ``τ_m ω̇_i = ω_{cmd,i} − ω_i`` solved exactly over each step; forces use the
step-averaged speed (zero-order hold over one physics step, 1 ms by default). Disturbances are held
over a step too. A ground plane at ``d = 0`` stops the vehicle (the SITL lands on it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mavlink_bridge.frames import euler_from_quat, euler_rates_to_body_rates, quat_from_euler

from .vehicle import VehicleConfig

__all__ = ["Plant", "PlantState", "Wrench"]

Wrench = tuple[float, float, float, float, float, float]
"""External disturbance: NED force (N) and torque (N·m; body FRD for rigid_body, Euler rows for paper)."""
NO_WRENCH: Wrench = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class PlantState:
    """A snapshot of the true state (frames NED/FRD, SI units)."""

    t_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    acceleration_ned_m_s2: tuple[float, float, float]
    q_nb: tuple[float, float, float, float]
    euler_rad: tuple[float, float, float]
    angular_velocity_frd_rad_s: tuple[float, float, float]
    rotor_speed_rad_s: tuple[float, float, float, float]
    thrust_n: float
    torque_frd_n_m: tuple[float, float, float]
    on_ground: bool


class Plant:
    """The simulated quadrotor (module docstring). Pure: state in, :meth:`step` advances it.

    Parameters
    ----------
    vehicle : VehicleConfig
        The truth: mass, inertia, rotor constants, model kind.
    position_ned_m, yaw_rad : initial pose (level, at rest).
    rotor_speed_rad_s : float or None
        Initial rotor speed; ``None`` starts at the hover speed.
    ground : bool
        Whether a ground plane at ``d = 0`` exists.
    """

    def __init__(self, vehicle: VehicleConfig, position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, rotor_speed_rad_s: float | None = None, ground: bool = True) -> None:
        self.vehicle = vehicle
        self.paper = vehicle.model == "paper"
        self.mass_kg = vehicle.mass_kg
        self.ground = ground
        self.jx, self.jy, self.jz = vehicle.inertia_kg_m2
        self.jr = vehicle.rotor_inertia_kg_m2
        self.kf = vehicle.thrust_coefficient_n_s2
        self.km = vehicle.drag_coefficient_n_m_s2
        self.l = vehicle.arm_length_m
        self.g = vehicle.gravity_m_s2
        self.tau_m = vehicle.motor_time_constant_s
        self.drag = vehicle.linear_drag_n_s_m
        self.w_min, self.w_max = vehicle.rotor_speed_min_rad_s, vehicle.rotor_speed_max_rad_s
        n, e, d = position_ned_m
        if self.paper:
            self.x = [n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rad, 0.0, 0.0, 0.0]
        else:
            qw, qx, qy, qz = quat_from_euler(0.0, 0.0, yaw_rad)
            self.x = [n, e, d, 0.0, 0.0, 0.0, qw, qx, qy, qz, 0.0, 0.0, 0.0]
        w0 = vehicle.hover_rotor_speed_rad_s if rotor_speed_rad_s is None else rotor_speed_rad_s
        self.rotors = [w0] * 4
        self.t = 0.0
        self.thrust_n = 0.0
        self.torque = (0.0, 0.0, 0.0)
        self.accel = (0.0, 0.0, 0.0)
        self.disturbance: Wrench = NO_WRENCH
        self.on_ground = ground and d >= 0.0
        self._decay_dt = -1.0
        self._decay = 0.0
        self._avg = 0.0

    # -- dynamics --------------------------------------------------------------------------------

    def _deriv_paper(self, s: list[float], u: float, tp: float, tq: float, tr: float, om: float,
                     dist: Wrench) -> list[float]:
        """Eq. 7 (z down, heading-rotated), module docstring."""
        m = self.mass_kg
        phi, th, psi, dphi, dth, dpsi = s[6], s[7], s[8], s[9], s[10], s[11]
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(th), math.cos(th)
        spsi, cpsi = math.sin(psi), math.cos(psi)
        um = u / m
        a_f = -um * sth
        a_r = um * cth * sphi
        k = self.drag / m
        jx, jy, jz, jr = self.jx, self.jy, self.jz, self.jr
        return [s[3], s[4], s[5],
                cpsi * a_f - spsi * a_r + dist[0] / m - k * s[3],
                spsi * a_f + cpsi * a_r + dist[1] / m - k * s[4],
                self.g - um * cth * cphi + dist[2] / m - k * s[5],
                dphi, dth, dpsi,
                ((jy - jz) * dth * dpsi - jr * om * dth + tp + dist[3]) / jx,
                ((jz - jx) * dphi * dpsi + jr * om * dphi + tq + dist[4]) / jy,
                ((jx - jy) * dphi * dth + tr + dist[5]) / jz]

    def _deriv_rigid(self, s: list[float], u: float, tp: float, tq: float, tr: float, om: float,
                     dist: Wrench) -> list[float]:
        """Eqs. 3–4 with a unit quaternion, module docstring."""
        m = self.mass_kg
        qw, qx, qy, qz, p, q, r = s[6], s[7], s[8], s[9], s[10], s[11], s[12]
        um = u / m
        k = self.drag / m
        bx = 2.0 * (qx * qz + qw * qy)  # body z axis in NED, third column of R(q)
        by = 2.0 * (qy * qz - qw * qx)
        bz = 1.0 - 2.0 * (qx * qx + qy * qy)
        jx, jy, jz, jr = self.jx, self.jy, self.jz, self.jr
        return [s[3], s[4], s[5],
                -um * bx + dist[0] / m - k * s[3],
                -um * by + dist[1] / m - k * s[4],
                -um * bz + self.g + dist[2] / m - k * s[5],
                -0.5 * (qx * p + qy * q + qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r),
                0.5 * (qw * r + qx * q - qy * p),
                ((jy - jz) * q * r - jr * om * q + tp + dist[3]) / jx,
                ((jz - jx) * p * r + jr * om * p + tq + dist[4]) / jy,
                ((jx - jy) * p * q + tr + dist[5]) / jz]

    def step(self, dt: float, rotor_cmd_rad_s: tuple[float, float, float, float],
             disturbance: Wrench = NO_WRENCH) -> None:
        """Advance ``dt`` seconds under rotor speed commands (rad/s, clipped to the rotor limits)."""
        if dt != self._decay_dt:
            self._decay_dt = dt
            self._decay = math.exp(-dt / self.tau_m)
            self._avg = self.tau_m / dt * (1.0 - self._decay)  # mean of the decaying part over the step
        f, avg = self._decay, self._avg
        w_lo, w_hi = self.w_min, self.w_max
        rot = self.rotors
        wa = [0.0, 0.0, 0.0, 0.0]
        for i in range(4):
            c = rotor_cmd_rad_s[i]
            c = w_lo if not c > w_lo else (w_hi if c > w_hi else c)  # NaN → idle
            w0 = rot[i]
            wa[i] = c + (w0 - c) * avg
            rot[i] = c + (w0 - c) * f
        kf = self.kf
        f1, f2, f3, f4 = kf * wa[0] * wa[0], kf * wa[1] * wa[1], kf * wa[2] * wa[2], kf * wa[3] * wa[3]
        u = f1 + f2 + f3 + f4
        l, kappa = self.l, self.km / kf
        tp, tq, tr = (f2 - f4) * l, (f3 - f1) * l, kappa * (f1 - f2 + f3 - f4)
        om = wa[0] - wa[1] + wa[2] - wa[3]
        self.thrust_n, self.torque, self.disturbance = u, (tp, tq, tr), disturbance
        deriv = self._deriv_paper if self.paper else self._deriv_rigid
        x = self.x
        h2 = 0.5 * dt
        k1 = deriv(x, u, tp, tq, tr, om, disturbance)
        k2 = deriv([a + h2 * b for a, b in zip(x, k1)], u, tp, tq, tr, om, disturbance)
        k3 = deriv([a + h2 * b for a, b in zip(x, k2)], u, tp, tq, tr, om, disturbance)
        k4 = deriv([a + dt * b for a, b in zip(x, k3)], u, tp, tq, tr, om, disturbance)
        h6 = dt / 6.0
        x = [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
        self.accel = (k1[3], k1[4], k1[5])
        if not self.paper:
            qn = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
            x[6] /= qn
            x[7] /= qn
            x[8] /= qn
            x[9] /= qn
        self.x = x
        self.t += dt
        if self.ground:
            self._ground_contact()

    def _ground_contact(self) -> None:
        """Stop at the ground plane ``d = 0``: rest level, at zero velocity, until thrust lifts it."""
        x = self.x
        if x[2] < 0.0:  # above the ground (a lifting vehicle leaves d = 0 within the step)
            self.on_ground = False
            return
        x[2] = 0.0
        x[3] = x[4] = x[5] = 0.0
        if self.paper:
            x[6] = x[7] = x[9] = x[10] = x[11] = 0.0
        else:
            _, _, yaw = euler_from_quat((x[6], x[7], x[8], x[9]))
            x[6], x[7], x[8], x[9] = quat_from_euler(0.0, 0.0, yaw)
            x[10] = x[11] = x[12] = 0.0
        self.accel = (0.0, 0.0, 0.0)
        self.on_ground = True

    # -- read-out --------------------------------------------------------------------------------

    def attitude(self) -> tuple[tuple[float, float, float, float], tuple[float, float, float],
                                tuple[float, float, float]]:
        """``(q_nb, (φ, θ, ψ) rad, FRD body rates rad/s)`` of the current state."""
        x = self.x
        if self.paper:
            euler = (x[6], x[7], x[8])
            q = quat_from_euler(*euler)
            rates = euler_rates_to_body_rates(x[6], x[7], x[9], x[10], x[11])
        else:
            q = (x[6], x[7], x[8], x[9])
            euler = euler_from_quat(q)
            rates = (x[10], x[11], x[12])
        return q, euler, rates

    def state(self) -> PlantState:
        """A frozen snapshot of the current true state."""
        x = self.x
        q, euler, rates = self.attitude()
        return PlantState(self.t, (x[0], x[1], x[2]), (x[3], x[4], x[5]), self.accel, q, euler, rates,
                          tuple(self.rotors), self.thrust_n, self.torque, self.on_ground)  # type: ignore[arg-type]

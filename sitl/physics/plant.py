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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mavlink_bridge.common.frames import euler_from_quat, euler_rates_to_body_rates, quat_from_euler
from sitl.physics.airframe import VehicleConfig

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
        self.quadratic_drag = vehicle.quadratic_drag_n_s2_m2  # applied by sitl.physics.stepping
        self.rotor_drag = vehicle.rotor_drag_1_s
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
        self.contacts = 0
        self.last_contact: tuple[float, float] | None = None  # (t s, downward speed m/s) of the latest touchdown
        self._decay_dt = -1.0
        self._decay = 0.0
        self._avg = 0.0

    # -- dynamics --------------------------------------------------------------------------------

    def _deriv_paper(self, s: Sequence[float], u: float, tp: float, tq: float, tr: float, om: float,
                     dist: Wrench) -> tuple[float, ...]:
        """Eq. 7 (z down, heading-rotated), module docstring."""
        m = self.mass_kg
        _, _, _, vn, ve, vd, phi, th, psi, dphi, dth, dpsi = s
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(th), math.cos(th)
        spsi, cpsi = math.sin(psi), math.cos(psi)
        um = u / m
        a_f = -um * sth
        a_r = um * cth * sphi
        k = self.drag / m
        jx, jy, jz, jr = self.jx, self.jy, self.jz, self.jr
        return (vn, ve, vd,
                cpsi * a_f - spsi * a_r + dist[0] / m - k * vn,
                spsi * a_f + cpsi * a_r + dist[1] / m - k * ve,
                self.g - um * cth * cphi + dist[2] / m - k * vd,
                dphi, dth, dpsi,
                ((jy - jz) * dth * dpsi - jr * om * dth + tp + dist[3]) / jx,
                ((jz - jx) * dphi * dpsi + jr * om * dphi + tq + dist[4]) / jy,
                ((jx - jy) * dphi * dth + tr + dist[5]) / jz)

    def _deriv_rigid(self, s: Sequence[float], u: float, tp: float, tq: float, tr: float, om: float,
                     dist: Wrench) -> tuple[float, ...]:
        """Eqs. 3–4 with a unit quaternion, module docstring."""
        m = self.mass_kg
        _, _, _, vn, ve, vd, qw, qx, qy, qz, p, q, r = s
        um = u / m
        k = self.drag / m
        jx, jy, jz, jr = self.jx, self.jy, self.jz, self.jr
        return (vn, ve, vd,
                -um * 2.0 * (qx * qz + qw * qy) + dist[0] / m - k * vn,  # −(u/m) × body z axis in NED
                -um * 2.0 * (qy * qz - qw * qx) + dist[1] / m - k * ve,
                -um * (1.0 - 2.0 * (qx * qx + qy * qy)) + self.g + dist[2] / m - k * vd,
                -0.5 * (qx * p + qy * q + qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r),
                0.5 * (qw * r + qx * q - qy * p),
                ((jy - jz) * q * r - jr * om * q + tp + dist[3]) / jx,
                ((jz - jx) * p * r + jr * om * p + tq + dist[4]) / jy,
                ((jx - jy) * p * q + tr + dist[5]) / jz)

    def _rk4_rigid(self, x: list[float], u: float, tp: float, tq: float, tr: float, om: float,
                   dist: Wrench, dt: float) -> list[float]:
        """RK4 of eqs. 3–4 written out on scalars (the default model's hot path; same math as
        :meth:`_deriv_rigid`, which the tests hold it to). Positions feed no derivative, so they are
        integrated from the four stage velocities."""
        m = self.mass_kg
        um = u / m
        kd = self.drag / m
        g = self.g
        fx, fy, fz = dist[0] / m, dist[1] / m, g + dist[2] / m
        jx, jy, jz, jr = self.jx, self.jy, self.jz, self.jr
        cx, cy, cz = (jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz
        gx, gy = jr * om / jx, jr * om / jy
        ax, ay, az = (tp + dist[3]) / jx, (tq + dist[4]) / jy, (tr + dist[5]) / jz
        h2, h6 = 0.5 * dt, dt / 6.0
        _, _, _, vn, ve, vd, qw, qx, qy, qz, p, q, r = x
        # DELIBERATE REPETITION: the four RK4 stages are the same derivative written out four times on
        # scalars (no function call, no tuple per stage: 12 -> 6.4 µs a step); tests/sitl/test_plant.py
        # checks it against _rk4 on _deriv_rigid, the one-loop form of the same math.
        # stage 1
        an1 = -um * 2.0 * (qx * qz + qw * qy) + fx - kd * vn
        ae1 = -um * 2.0 * (qy * qz - qw * qx) + fy - kd * ve
        ad1 = -um * (1.0 - 2.0 * (qx * qx + qy * qy)) + fz - kd * vd
        dw1 = -0.5 * (qx * p + qy * q + qz * r)
        dx1 = 0.5 * (qw * p + qy * r - qz * q)
        dy1 = 0.5 * (qw * q + qz * p - qx * r)
        dz1 = 0.5 * (qw * r + qx * q - qy * p)
        dp1 = cx * q * r - gx * q + ax
        dq1 = cy * p * r + gy * p + ay
        dr1 = cz * p * q + az
        # stage 2
        vn2, ve2, vd2 = vn + h2 * an1, ve + h2 * ae1, vd + h2 * ad1
        w2, x2, y2, z2 = qw + h2 * dw1, qx + h2 * dx1, qy + h2 * dy1, qz + h2 * dz1
        p2, q2, r2 = p + h2 * dp1, q + h2 * dq1, r + h2 * dr1
        an2 = -um * 2.0 * (x2 * z2 + w2 * y2) + fx - kd * vn2
        ae2 = -um * 2.0 * (y2 * z2 - w2 * x2) + fy - kd * ve2
        ad2 = -um * (1.0 - 2.0 * (x2 * x2 + y2 * y2)) + fz - kd * vd2
        dw2 = -0.5 * (x2 * p2 + y2 * q2 + z2 * r2)
        dx2 = 0.5 * (w2 * p2 + y2 * r2 - z2 * q2)
        dy2 = 0.5 * (w2 * q2 + z2 * p2 - x2 * r2)
        dz2 = 0.5 * (w2 * r2 + x2 * q2 - y2 * p2)
        dp2 = cx * q2 * r2 - gx * q2 + ax
        dq2 = cy * p2 * r2 + gy * p2 + ay
        dr2 = cz * p2 * q2 + az
        # stage 3
        vn3, ve3, vd3 = vn + h2 * an2, ve + h2 * ae2, vd + h2 * ad2
        w3, x3, y3, z3 = qw + h2 * dw2, qx + h2 * dx2, qy + h2 * dy2, qz + h2 * dz2
        p3, q3, r3 = p + h2 * dp2, q + h2 * dq2, r + h2 * dr2
        an3 = -um * 2.0 * (x3 * z3 + w3 * y3) + fx - kd * vn3
        ae3 = -um * 2.0 * (y3 * z3 - w3 * x3) + fy - kd * ve3
        ad3 = -um * (1.0 - 2.0 * (x3 * x3 + y3 * y3)) + fz - kd * vd3
        dw3 = -0.5 * (x3 * p3 + y3 * q3 + z3 * r3)
        dx3 = 0.5 * (w3 * p3 + y3 * r3 - z3 * q3)
        dy3 = 0.5 * (w3 * q3 + z3 * p3 - x3 * r3)
        dz3 = 0.5 * (w3 * r3 + x3 * q3 - y3 * p3)
        dp3 = cx * q3 * r3 - gx * q3 + ax
        dq3 = cy * p3 * r3 + gy * p3 + ay
        dr3 = cz * p3 * q3 + az
        # stage 4
        vn4, ve4, vd4 = vn + dt * an3, ve + dt * ae3, vd + dt * ad3
        w4, x4, y4, z4 = qw + dt * dw3, qx + dt * dx3, qy + dt * dy3, qz + dt * dz3
        p4, q4, r4 = p + dt * dp3, q + dt * dq3, r + dt * dr3
        an4 = -um * 2.0 * (x4 * z4 + w4 * y4) + fx - kd * vn4
        ae4 = -um * 2.0 * (y4 * z4 - w4 * x4) + fy - kd * ve4
        ad4 = -um * (1.0 - 2.0 * (x4 * x4 + y4 * y4)) + fz - kd * vd4
        dw4 = -0.5 * (x4 * p4 + y4 * q4 + z4 * r4)
        dx4 = 0.5 * (w4 * p4 + y4 * r4 - z4 * q4)
        dy4 = 0.5 * (w4 * q4 + z4 * p4 - x4 * r4)
        dz4 = 0.5 * (w4 * r4 + x4 * q4 - y4 * p4)
        dp4 = cx * q4 * r4 - gx * q4 + ax
        dq4 = cy * p4 * r4 + gy * p4 + ay
        dr4 = cz * p4 * q4 + az
        self.accel = (an1, ae1, ad1)
        return [x[0] + h6 * (vn + 2.0 * (vn2 + vn3) + vn4),
                x[1] + h6 * (ve + 2.0 * (ve2 + ve3) + ve4),
                x[2] + h6 * (vd + 2.0 * (vd2 + vd3) + vd4),
                vn + h6 * (an1 + 2.0 * (an2 + an3) + an4),
                ve + h6 * (ae1 + 2.0 * (ae2 + ae3) + ae4),
                vd + h6 * (ad1 + 2.0 * (ad2 + ad3) + ad4),
                qw + h6 * (dw1 + 2.0 * (dw2 + dw3) + dw4),
                qx + h6 * (dx1 + 2.0 * (dx2 + dx3) + dx4),
                qy + h6 * (dy1 + 2.0 * (dy2 + dy3) + dy4),
                qz + h6 * (dz1 + 2.0 * (dz2 + dz3) + dz4),
                p + h6 * (dp1 + 2.0 * (dp2 + dp3) + dp4),
                q + h6 * (dq1 + 2.0 * (dq2 + dq3) + dq4),
                r + h6 * (dr1 + 2.0 * (dr2 + dr3) + dr4)]

    @staticmethod
    def _rk4(x: list[float], k1: tuple[float, ...], deriv: Callable[..., tuple[float, ...]], args: tuple[Any, ...],
             dt: float) -> list[float]:
        """Classic RK4 from ``x`` with first slope ``k1`` (stage sums written out: no per-stage zip)."""
        h2 = 0.5 * dt
        k2 = deriv(tuple([a + h2 * b for a, b in zip(x, k1)]), *args)
        k3 = deriv(tuple([a + h2 * b for a, b in zip(x, k2)]), *args)
        k4 = deriv(tuple([a + dt * b for a, b in zip(x, k3)]), *args)
        h6 = dt / 6.0
        return [a + h6 * (b + c + c + d + d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]

    def step(self, dt: float, rotor_cmd_rad_s: tuple[float, float, float, float],
             disturbance: Wrench = NO_WRENCH) -> None:
        """Advance ``dt`` seconds under rotor speed commands (rad/s, clipped to the rotor limits; a
        command of exactly 0 stops that motor, as when disarmed)."""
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
            if c != 0.0:  # exactly 0 stops the motor (disarmed); anything else is clipped, NaN → idle
                c = w_lo if not c > w_lo else (w_hi if c > w_hi else c)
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
        if self.paper:
            args = (u, tp, tq, tr, om, disturbance)
            k1 = self._deriv_paper(self.x, *args)
            x = self._rk4(self.x, k1, self._deriv_paper, args, dt)
            self.accel = (k1[3], k1[4], k1[5])
        else:
            x = self._rk4_rigid(self.x, u, tp, tq, tr, om, disturbance, dt)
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
        """Stop at the ground plane ``d = 0``: rest level, at zero velocity, until thrust lifts it. A
        touchdown (airborne, then d ≥ 0) is counted with its downward speed just before the stop."""
        x = self.x
        if x[2] < 0.0:  # above the ground (a lifting vehicle leaves d = 0 within the step)
            self.on_ground = False
            return
        if not self.on_ground:
            self.contacts += 1
            self.last_contact = (self.t, x[5])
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

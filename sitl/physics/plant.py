"""The quadrotor plant: the paper's eq. 7 model or the full rigid body (eqs. 3–4), classic RK4.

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
step-averaged speed (zero-order hold over one physics step, 1 ms by default). Disturbances, and the
vehicle's quadratic body drag and rotor drag (:meth:`Plant.aero_drag`, at the step's start), are held
over a step too. A ground plane at ``d = 0`` stops the vehicle (the SITL lands on it).

The rigid body, every flight's model by default, steps in compiled code (:mod:`sitl.physics.kernel`,
several sub-steps per call); the paper's model, and the rigid body's reference, on Python floats.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavlink_bridge.common.frames import euler_from_quat, euler_rates_to_body_rates, quat_from_euler
from sitl.physics.airframe import VehicleConfig
from sitl.physics.kernel import OUT, WORK_SIZE, advance_rigid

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
    compiled : bool
        Step the rigid body with the compiled kernel (default); ``False`` runs the same math on Python
        floats (the reference the kernel is tested against). The paper's model always runs on floats.
    """

    def __init__(self, vehicle: VehicleConfig, position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0, rotor_speed_rad_s: float | None = None, ground: bool = True,
                 compiled: bool = True) -> None:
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
        self.quadratic_drag = vehicle.quadratic_drag_n_s2_m2  # with rotor drag, in aero_drag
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
        self.compiled = compiled and not self.paper
        # the kernel's buffers and parameters (sitl.physics.kernel.PARAMS order)
        self._params = np.array([self.kf, self.km / self.kf, self.l, self.tau_m, self.w_min, self.w_max,
                                 self.jx, self.jy, self.jz, self.jr, self.drag, self.g, self.quadratic_drag,
                                 self.rotor_drag, 1.0 if ground else 0.0])
        self._xa, self._ra, self._ca, self._out = np.empty(13), np.empty(4), np.empty(4), np.empty(len(OUT))
        self._work = np.empty(WORK_SIZE)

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
        """Eqs. 3–4 with a unit quaternion, module docstring (grouped as the compiled kernel groups them,
        so that the two agree to the last bit)."""
        m = self.mass_kg
        _, _, _, vn, ve, vd, qw, qx, qy, qz, p, q, r = s
        um = u / m
        kd = self.drag / m
        fx, fy, fz = dist[0] / m, dist[1] / m, self.g + dist[2] / m
        jx, jy, jz, jr = self.jx, self.jy, self.jz, self.jr
        return (vn, ve, vd,
                -um * 2.0 * (qx * qz + qw * qy) + fx - kd * vn,  # −(u/m) × body z axis in NED
                -um * 2.0 * (qy * qz - qw * qx) + fy - kd * ve,
                -um * (1.0 - 2.0 * (qx * qx + qy * qy)) + fz - kd * vd,
                -0.5 * (qx * p + qy * q + qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r),
                0.5 * (qw * r + qx * q - qy * p),
                (jy - jz) / jx * q * r - jr * om / jx * q + (tp + dist[3]) / jx,
                (jz - jx) / jy * p * r + jr * om / jy * p + (tq + dist[4]) / jy,
                (jx - jy) / jz * p * q + (tr + dist[5]) / jz)

    @staticmethod
    def _rk4(x: list[float], k1: tuple[float, ...], deriv: Callable[..., tuple[float, ...]], args: tuple[Any, ...],
             dt: float) -> list[float]:
        """Classic RK4 from ``x`` with first slope ``k1`` (stage sums written out: no per-stage zip)."""
        h2 = 0.5 * dt
        k2 = deriv(tuple([a + h2 * b for a, b in zip(x, k1)]), *args)
        k3 = deriv(tuple([a + h2 * b for a, b in zip(x, k2)]), *args)
        k4 = deriv(tuple([a + dt * b for a, b in zip(x, k3)]), *args)
        h6 = dt / 6.0
        return [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]

    def step(self, dt: float, rotor_cmd_rad_s: tuple[float, float, float, float],
             disturbance: Wrench = NO_WRENCH) -> None:
        """Advance ``dt`` seconds under rotor speed commands (rad/s, clipped to the rotor limits; a
        command of exactly 0 stops that motor, as when disarmed) and the external ``disturbance``
        (the vehicle's own drag is added to it)."""
        self.advance(dt, rotor_cmd_rad_s, (self.mass_kg,), (disturbance,))

    def advance(self, dt: float, rotor_cmd_rad_s: Sequence[float], masses_kg: Sequence[float],
                wrenches: Sequence[Wrench] | np.ndarray) -> Wrench:
        """``len(masses_kg)`` sub-steps of ``dt`` s with the rotor commands held: sub-step ``j`` flies
        with mass ``masses_kg[j]`` (kg) under the external wrench ``wrenches[j]`` (NED force N, torque
        N·m), to which the vehicle's drag is added. Returns the applied wrench (drag included), averaged.

        The rigid body runs compiled (:func:`sitl.physics.kernel.advance_rigid`); the paper's model, and
        the rigid body with ``compiled=False``, run :meth:`_advance_python`, the same math on floats.
        """
        if len(masses_kg) != len(wrenches) or not len(masses_kg) or len(rotor_cmd_rad_s) != 4:
            # the kernel reads what it is given without bounds checks: the shapes are checked here
            raise ValueError(f"{len(masses_kg)} masses, {len(wrenches)} wrenches and {len(rotor_cmd_rad_s)} "
                             "rotor commands: one mass and one wrench per sub-step (at least one), four rotors")
        if not self.compiled:
            return self._advance_python(dt, rotor_cmd_rad_s, masses_kg, wrenches)
        w = np.ascontiguousarray(wrenches, dtype=float)
        if w.shape != (len(masses_kg), 6):
            raise ValueError(f"wrenches of shape {w.shape}: one row of six (NED force, torque) per sub-step")
        xa, ra, ca, out = self._xa, self._ra, self._ca, self._out
        xa[:] = self.x
        ra[:] = self.rotors
        ca[:] = rotor_cmd_rad_s
        advance_rigid(xa, ra, ca, w, np.array(masses_kg, dtype=float), self._params, dt, self.t, self.thrust_n,
                      self.on_ground, out, self._work)
        self.x = xa.tolist()
        self.rotors = ra.tolist()
        (m0, m1, m2, m3, m4, m5, l0, l1, l2, l3, l4, l5, an, ae, ad, u, tx, ty, tz,
         on_ground, contacts, contact_t, contact_v, t) = out.tolist()
        self.mass_kg = masses_kg[-1]
        self.thrust_n, self.torque, self.accel = u, (tx, ty, tz), (an, ae, ad)
        self.disturbance = (l0, l1, l2, l3, l4, l5)
        self.on_ground = on_ground > 0.5
        if contacts > 0.0:
            self.contacts += int(contacts)
            self.last_contact = (contact_t, contact_v)
        self.t = t
        return m0, m1, m2, m3, m4, m5

    def _advance_python(self, dt: float, rotor_cmd_rad_s: Sequence[float], masses_kg: Sequence[float],
                        wrenches: Sequence[Wrench] | np.ndarray) -> Wrench:
        """:meth:`advance` on Python floats (the paper's model; the compiled kernel's reference)."""
        if isinstance(wrenches, np.ndarray):
            wrenches = [(a, b, c, d, e, f) for a, b, c, d, e, f in wrenches.tolist()]
        w0 = w1 = w2 = w3 = w4 = w5 = 0.0
        drag = self.quadratic_drag > 0.0 or self.rotor_drag > 0.0
        for m, w in zip(masses_kg, wrenches):
            self.mass_kg = m
            if drag:
                d = self.aero_drag()
                w = (w[0] + d[0], w[1] + d[1], w[2] + d[2], w[3], w[4], w[5])
            self._step_python(dt, rotor_cmd_rad_s, w)
            w0 += w[0]; w1 += w[1]; w2 += w[2]; w3 += w[3]; w4 += w[4]; w5 += w[5]  # noqa: E702
        k = 1.0 / len(masses_kg)
        return w0 * k, w1 * k, w2 * k, w3 * k, w4 * k, w5 * k

    def aero_drag(self) -> tuple[float, float, float]:
        """Quadratic body drag and rotor drag (NED force, N) at the current state, held over one sub-step.

        Body drag ``F = −k_q |v| v``; rotor drag (blade flapping and induced drag, Kai, Hamel and Samson
        2017; RotorPy's ``rotor_drag``) opposes the body-horizontal velocity in proportion to the thrust
        (of the step before): ``F_b,xy = −k_r m (u / m g) v_b,xy``. (Linear drag is in the equations.)
        """
        vn, ve, vd = self.x[3], self.x[4], self.x[5]
        k = self.quadratic_drag * math.sqrt(vn * vn + ve * ve + vd * vd)
        fn, fe, fd = -k * vn, -k * ve, -k * vd
        if self.rotor_drag > 0.0:
            q, _, _ = self.attitude()
            w, x, y, z = q
            # body velocity = Rᵀ v; rotor drag on its x, y components; back to NED with R
            r00, r01 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z)
            r10, r11 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z)
            r20, r21 = 2 * (x * z - w * y), 2 * (y * z + w * x)
            bx = r00 * vn + r10 * ve + r20 * vd
            by = r01 * vn + r11 * ve + r21 * vd
            c = -self.rotor_drag * self.thrust_n / self.g  # m (u / m g) k_r, with the sign
            fn += c * (r00 * bx + r01 * by)
            fe += c * (r10 * bx + r11 * by)
            fd += c * (r20 * bx + r21 * by)
        return fn, fe, fd

    def _step_python(self, dt: float, rotor_cmd_rad_s: Sequence[float], disturbance: Wrench) -> None:
        """One sub-step on Python floats: rotors, RK4 of the model, the ground (module docstring)."""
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
        args = (u, tp, tq, tr, om, disturbance)
        deriv = self._deriv_paper if self.paper else self._deriv_rigid
        k1 = deriv(self.x, *args)
        x = self._rk4(self.x, k1, deriv, args, dt)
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

"""The rigid-body plant's hot path, compiled: rotors, aerodynamic drag, RK4 of eqs. 3–4 and the ground
plane, for ``n`` physics sub-steps in one call (Numba, ``nopython``; compiled once and cached on disk).

One sub-step of ``dt`` s with the rotor speed commands held (the same math as :meth:`Plant.step`
and :func:`sitl.physics.stepping.aero_drag`, which stay as the readable reference and which
``tests/sitl/test_kernel.py`` holds this to, bit for bit):

1. rotors, first-order lag solved exactly: ``ω ← c + (ω − c) e^{−dt/τ_m}``, forces from the step's mean
   speed ``ω̄ = c + (ω − c) τ_m/dt (1 − e^{−dt/τ_m})`` (a command of exactly 0 stops the motor; any
   other is clipped to the rotor limits, NaN to idle);
2. thrust ``u = k_f Σ ω̄_i²``, torques of the plus frame (eq. 1), gyroscopic ``Ω = ω̄₁ − ω̄₂ + ω̄₃ − ω̄₄``;
3. drag at the step's start: body drag ``−k_q |v| v`` and rotor drag ``−k_r (u_prev / g) R P_xy Rᵀ v``
   (``u_prev`` the thrust of the step before, as the reference does);
4. classic RK4 of ``m v̇ = −u R(q) e₃ + m g e₃ − k_l v + d_F``, ``q̇ = ½ q ⊗ (0, ω)``,
   ``J ω̇ = −ω × J ω − J_r Ω (ω × e₃) + τ + d_τ``, then the quaternion renormalised;
5. the ground plane ``d = 0``: at or below it the vehicle rests level at its yaw, at zero velocity
   (a touchdown from the air is counted with its downward speed).

Why compiled: the plant runs at 1 kHz under every flight, and the written-out RK4 on Python floats
(4.1 µs a sub-step, 8 µs with the rest of a step) was a third of an offline run.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["PARAMS", "OUT", "WORK_SIZE", "advance_rigid"]

WORK_SIZE = 4 + 4 + 13 + 4 * 13
"""Length of :func:`advance_rigid`'s scratch: clipped commands, mean rotor speeds, an RK4 stage, four slopes."""

PARAMS = ("kf", "kappa", "arm_m", "tau_m_s", "w_min", "w_max", "jx", "jy", "jz", "jr", "linear_drag",
          "g", "quadratic_drag", "rotor_drag", "ground")
"""Order of the parameter vector ``p`` (SI units; ``ground`` 1.0 or 0.0)."""

OUT = ("w_mean0", "w_mean1", "w_mean2", "w_mean3", "w_mean4", "w_mean5",
       "w_last0", "w_last1", "w_last2", "w_last3", "w_last4", "w_last5",
       "accel_n", "accel_e", "accel_d", "thrust_n", "tau_x", "tau_y", "tau_z",
       "on_ground", "contacts", "contact_t", "contact_speed", "t")
"""Order of the result vector of :func:`advance_rigid`."""


# The signature is given, so the kernel compiles (or loads from its cache) when this module is imported,
# before a SITL opens its link: a lazy first-call compile stalled the first flight step by a second.
@njit("void(f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], f8, f8, f8, b1, f8[::1], f8[::1])",
      cache=True)
def advance_rigid(x: np.ndarray, rotors: np.ndarray, cmd: np.ndarray, wrench: np.ndarray, mass: np.ndarray,
                  p: np.ndarray, dt: float, t: float, thrust_prev: float, on_ground: bool,
                  out: np.ndarray, work: np.ndarray) -> None:  # pragma: no cover - compiled; its Python twin is tested
    """Advance ``len(mass)`` sub-steps of ``dt`` s (module docstring); ``x`` (13) and ``rotors`` (4)
    in place.

    ``cmd`` rotor speed commands (rad/s, held), ``wrench`` the external wrench per sub-step (n × 6: NED
    force N, FRD torque N·m, before drag), ``mass`` kg per sub-step, ``p`` the parameters in
    :data:`PARAMS` order, ``t`` the time at the start (s), ``thrust_prev`` the thrust of the step
    before (N). Writes :data:`OUT` into ``out``; ``work`` (:data:`WORK_SIZE`) is its scratch, so that a
    call allocates nothing.
    """
    kf, kappa, arm, tau_m = p[0], p[1], p[2], p[3]
    w_lo, w_hi = p[4], p[5]
    jx, jy, jz, jr = p[6], p[7], p[8], p[9]
    lin, g, kq, kr, ground = p[10], p[11], p[12], p[13], p[14] > 0.5
    decay = math.exp(-dt / tau_m)
    avg = tau_m / dt * (1.0 - decay)
    c, wa, s = work[0:4], work[4:8], work[8:21]
    k = work[21:73].reshape((4, 13))
    for i in range(4):
        ci = cmd[i]
        if ci != 0.0:
            ci = w_lo if not ci > w_lo else (w_hi if ci > w_hi else ci)
        c[i] = ci
    cx, cy, cz = (jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz
    h2, h6 = 0.5 * dt, dt / 6.0
    for i in range(12):
        out[i] = 0.0
    out[12] = out[13] = out[14] = 0.0
    contacts = 0.0
    n_sub = mass.shape[0]
    u = thrust_prev
    tp = tq = tr = 0.0
    for j in range(n_sub):
        m = mass[j]
        # drag at the step's start, with the thrust of the step before
        vn, ve, vd = x[3], x[4], x[5]
        kv = kq * math.sqrt(vn * vn + ve * ve + vd * vd)
        dfn, dfe, dfd = -kv * vn, -kv * ve, -kv * vd
        if kr > 0.0:
            qw, qx, qy, qz = x[6], x[7], x[8], x[9]
            r00, r01 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz)
            r10, r11 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz)
            r20, r21 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx)
            bx = r00 * vn + r10 * ve + r20 * vd
            by = r01 * vn + r11 * ve + r21 * vd
            cr = -kr * u / g
            dfn += cr * (r00 * bx + r01 * by)
            dfe += cr * (r10 * bx + r11 * by)
            dfd += cr * (r20 * bx + r21 * by)
        if kq > 0.0 or kr > 0.0:
            d0, d1, d2 = wrench[j, 0] + dfn, wrench[j, 1] + dfe, wrench[j, 2] + dfd
        else:
            d0, d1, d2 = wrench[j, 0], wrench[j, 1], wrench[j, 2]
        d3, d4, d5 = wrench[j, 3], wrench[j, 4], wrench[j, 5]
        # rotors: exact first-order response, forces from the step's mean speed
        for i in range(4):
            w0 = rotors[i]
            wa[i] = c[i] + (w0 - c[i]) * avg
            rotors[i] = c[i] + (w0 - c[i]) * decay
        f1, f2, f3, f4 = kf * wa[0] * wa[0], kf * wa[1] * wa[1], kf * wa[2] * wa[2], kf * wa[3] * wa[3]
        u = f1 + f2 + f3 + f4
        tp, tq, tr = (f2 - f4) * arm, (f3 - f1) * arm, kappa * (f1 - f2 + f3 - f4)
        om = wa[0] - wa[1] + wa[2] - wa[3]
        # RK4 of eqs. 3-4
        um, kd = u / m, lin / m
        fx, fy, fz = d0 / m, d1 / m, g + d2 / m
        gx, gy = jr * om / jx, jr * om / jy
        ax, ay, az = (tp + d3) / jx, (tq + d4) / jy, (tr + d5) / jz
        for i in range(13):
            s[i] = x[i]
        for st in range(4):
            if st > 0:
                h = dt if st == 3 else h2
                for i in range(3, 13):
                    s[i] = x[i] + h * k[st - 1, i]
            svn, sve, svd = s[3], s[4], s[5]
            sw, sx, sy, sz, sp, sq, sr = s[6], s[7], s[8], s[9], s[10], s[11], s[12]
            kk = k[st]
            kk[0], kk[1], kk[2] = svn, sve, svd
            kk[3] = -um * 2.0 * (sx * sz + sw * sy) + fx - kd * svn
            kk[4] = -um * 2.0 * (sy * sz - sw * sx) + fy - kd * sve
            kk[5] = -um * (1.0 - 2.0 * (sx * sx + sy * sy)) + fz - kd * svd
            kk[6] = -0.5 * (sx * sp + sy * sq + sz * sr)
            kk[7] = 0.5 * (sw * sp + sy * sr - sz * sq)
            kk[8] = 0.5 * (sw * sq + sz * sp - sx * sr)
            kk[9] = 0.5 * (sw * sr + sx * sq - sy * sp)
            kk[10] = cx * sq * sr - gx * sq + ax
            kk[11] = cy * sp * sr + gy * sp + ay
            kk[12] = cz * sp * sq + az
        accel_n, accel_e, accel_d = k[0, 3], k[0, 4], k[0, 5]
        for i in range(13):
            x[i] = x[i] + h6 * (k[0, i] + 2.0 * (k[1, i] + k[2, i]) + k[3, i])
        qn = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        for i in range(6, 10):
            x[i] /= qn
        t += dt
        if ground:
            if x[2] < 0.0:
                on_ground = False
            else:
                if not on_ground:
                    contacts += 1.0
                    out[21], out[22] = t, x[5]
                qw, qx, qy, qz = x[6], x[7], x[8], x[9]
                n2 = qw * qw + qx * qx + qy * qy + qz * qz
                half = 0.5 * math.atan2(2.0 * (qw * qz + qx * qy), n2 - 2.0 * (qy * qy + qz * qz))
                x[2] = x[3] = x[4] = x[5] = 0.0
                x[6], x[7], x[8], x[9] = math.cos(half), 0.0, 0.0, math.sin(half)
                x[10] = x[11] = x[12] = 0.0
                accel_n = accel_e = accel_d = 0.0
                on_ground = True
        out[0] += d0
        out[1] += d1
        out[2] += d2
        out[3] += d3
        out[4] += d4
        out[5] += d5
        out[6], out[7], out[8], out[9], out[10], out[11] = d0, d1, d2, d3, d4, d5
        out[12], out[13], out[14] = accel_n, accel_e, accel_d
    inv = 1.0 / n_sub
    for i in range(6):
        out[i] *= inv
    out[15], out[16], out[17], out[18] = u, tp, tq, tr
    out[19] = 1.0 if on_ground else 0.0
    out[20] = contacts
    out[23] = t

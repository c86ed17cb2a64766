"""The one stepping loop of the simulated world, shared by the offline simulator and the SITL vehicle.

Between two controller (or autopilot) steps the rotor commands are held and the plant advances
``n_sub`` fixed RK4 sub-steps of ``dt_p`` (its physics rate): at each, the payload of the scenario
sets the mass, and the disturbance wrench is sampled at the sub-step's midpoint (the RK4 stage the
wrench is held over). What the controllers see is the truth plus the scenario's sensor noise, one draw
per measured instant (:func:`measure`).
"""
from __future__ import annotations

import math

from mavlink_bridge.common.frames import Quaternion, Vector3, euler_from_quat, quat_from_euler
from sitl.physics.disturbance import Disturbances, GridDisturbances, SensorNoise
from sitl.physics.plant import Plant

__all__ = ["advance_plant", "aero_drag", "measure", "Wrench"]

Wrench = tuple[float, float, float, float, float, float]


def advance_plant(plant: Plant, rotor_cmd_rad_s: tuple[float, float, float, float],
                  dist: Disturbances | GridDisturbances,
                  t_s: float, n_sub: int, dt_p: float, base_mass_kg: float) -> Wrench:
    """Advance ``plant`` from ``t_s`` by ``n_sub`` sub-steps of ``dt_p`` s with the rotor commands held.

    Returns the external wrench applied, averaged over the sub-steps: NED force (N), FRD torque (N·m).
    """
    w0 = w1 = w2 = w3 = w4 = w5 = 0.0
    drag = plant.quadratic_drag > 0.0 or plant.rotor_drag > 0.0
    for j in range(n_sub):
        tp = t_s + j * dt_p
        plant.mass_kg = base_mass_kg + dist.extra_mass_kg(tp)
        w = dist.sample(tp + 0.5 * dt_p)
        if drag:
            d = aero_drag(plant)
            w = (w[0] + d[0], w[1] + d[1], w[2] + d[2], w[3], w[4], w[5])
        plant.step(dt_p, rotor_cmd_rad_s, w)
        w0 += w[0]; w1 += w[1]; w2 += w[2]; w3 += w[3]; w4 += w[4]; w5 += w[5]  # noqa: E702
    k = 1.0 / n_sub
    return w0 * k, w1 * k, w2 * k, w3 * k, w4 * k, w5 * k


def aero_drag(plant: Plant) -> Vector3:
    """Quadratic body drag and rotor drag (NED force, N) at the plant's state, held over one sub-step.

    Body drag ``F = −k_q |v| v``; rotor drag (blade flapping and induced drag, Kai, Hamel and Samson
    2017; RotorPy's ``rotor_drag``) opposes the body-horizontal velocity in proportion to the thrust:
    ``F_b,xy = −k_r m (u / m g) v_b,xy``. (Linear drag is in the plant's own equations.)
    """
    vn, ve, vd = plant.x[3], plant.x[4], plant.x[5]
    k = plant.quadratic_drag * math.sqrt(vn * vn + ve * ve + vd * vd)
    fn, fe, fd = -k * vn, -k * ve, -k * vd
    if plant.rotor_drag > 0.0:
        q, _, _ = plant.attitude()
        w, x, y, z = q
        # body velocity = Rᵀ v; rotor drag on its x, y components; back to NED with R
        r00, r01 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z)
        r10, r11 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z)
        r20, r21 = 2 * (x * z - w * y), 2 * (y * z + w * x)
        bx = r00 * vn + r10 * ve + r20 * vd
        by = r01 * vn + r11 * ve + r21 * vd
        c = -plant.rotor_drag * plant.thrust_n / plant.g  # m (u / m g) k_r, with the sign
        fn += c * (r00 * bx + r01 * by)
        fe += c * (r10 * bx + r11 * by)
        fd += c * (r20 * bx + r21 * by)
    return fn, fe, fd


def measure(noise: SensorNoise, position_ned_m: Vector3, velocity_ned_m_s: Vector3, q_nb: Quaternion,
            rates_frd_rad_s: Vector3) -> tuple[Vector3, Vector3, Quaternion, Vector3]:
    """What the sensors report: the truth plus one draw of white noise (position m, velocity m/s, roll,
    pitch and yaw rad, FRD rates rad/s); the truth itself when the scenario has no noise."""
    if not noise.enabled:
        return position_ned_m, velocity_ned_m_s, q_nb, rates_frd_rad_s
    n = noise.draw()
    p, v, w = position_ned_m, velocity_ned_m_s, rates_frd_rad_s
    r, pi, y = euler_from_quat(q_nb)
    return ((p[0] + n[0], p[1] + n[1], p[2] + n[2]), (v[0] + n[3], v[1] + n[4], v[2] + n[5]),
            quat_from_euler(r + n[6], pi + n[7], y + n[8]), (w[0] + n[9], w[1] + n[10], w[2] + n[11]))

"""The one stepping loop of the simulated world, shared by the offline simulator and the SITL vehicle.

Between two controller (or autopilot) steps the rotor commands are held and the plant advances
``n_sub`` fixed RK4 sub-steps of ``dt_p`` (its physics rate): at each, the payload of the scenario
sets the mass, and the disturbance wrench is sampled at the sub-step's midpoint (the RK4 stage the
wrench is held over); the plant adds its own drag. A weak rotor of the scenario turns slower than
commanded from the first step that starts at or after its time. What the controllers see is the truth
plus the scenario's sensor noise, one draw per measured instant (:func:`measure`).
"""
from __future__ import annotations

from mavlink_bridge.common.frames import Quaternion, Vector3, euler_from_quat, quat_from_euler
from sitl.physics.disturbance import Disturbances, GridDisturbances, SensorNoise
from sitl.physics.plant import Plant

__all__ = ["advance_plant", "measure", "Wrench"]

Wrench = tuple[float, float, float, float, float, float]


def advance_plant(plant: Plant, rotor_cmd_rad_s: tuple[float, float, float, float],
                  dist: Disturbances | GridDisturbances,
                  t_s: float, n_sub: int, dt_p: float, base_mass_kg: float) -> Wrench:
    """Advance ``plant`` from ``t_s`` by ``n_sub`` sub-steps of ``dt_p`` s with the rotor commands held.

    Returns the external wrench applied (the vehicle's drag included), averaged over the sub-steps:
    NED force (N), FRD torque (N·m). The rotors are driven to ``dist.rotor_commands`` of the commands (a
    weak rotor's fault), the mixer's own commands when there is none.
    """
    return plant.advance(dt_p, dist.rotor_commands(rotor_cmd_rad_s, t_s),
                         dist.masses(base_mass_kg, t_s, n_sub, dt_p), dist.block(t_s, n_sub, dt_p))


def measure(noise: SensorNoise, position_ned_m: Vector3, velocity_ned_m_s: Vector3, q_nb: Quaternion,
            rates_frd_rad_s: Vector3, t_s: float = 0.0) -> tuple[Vector3, Vector3, Quaternion, Vector3]:
    """What the sensors report at time ``t_s`` (s): the truth plus one draw of the noise (position m,
    velocity m/s, roll, pitch and yaw rad, FRD rates rad/s; :class:`~sitl.physics.disturbance.SensorNoise`,
    whose ``estimator`` model needs the time); the truth itself when the scenario has no noise."""
    if not noise.enabled:
        return position_ned_m, velocity_ned_m_s, q_nb, rates_frd_rad_s
    n = noise.draw(t_s)
    p, v, w = position_ned_m, velocity_ned_m_s, rates_frd_rad_s
    r, pi, y = euler_from_quat(q_nb)
    return ((p[0] + n[0], p[1] + n[1], p[2] + n[2]), (v[0] + n[3], v[1] + n[4], v[2] + n[5]),
            quat_from_euler(r + n[6], pi + n[7], y + n[8]), (w[0] + n[9], w[1] + n[10], w[2] + n[11]))

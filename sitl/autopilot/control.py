"""The SITL autopilot's own controllers, PX4-style and pure (the mode logic is :mod:`sitl.autopilot.modes`).

Attitude (Brescianini et al. 2013 as in PX4's AttitudeControl): attitude-error quaternion → body-rate
setpoint (P, ``attitude_p``) → rate PI → angular acceleration × J → FRD torques (N·m). HOLD, TAKEOFF and
LAND use a position P → velocity PI → NED acceleration → tilt and normalised thrust cascade (PX4's
PositionControl in miniature).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mavlink_bridge.common.frames import (
    TILT_COSINE_FLOOR,
    Quaternion,
    Vector3,
    euler_from_quat,
    quat_conjugate,
    quat_from_euler,
    quat_multiply,
)
from sitl.physics.airframe import VehicleConfig
from sitl.physics.mixer import Mixer

if TYPE_CHECKING:
    from sitl.autopilot.modes import AutopilotConfig

__all__ = ["Estimate", "InnerLoops", "rate_integral_bounds", "RATE_INTEGRATOR_LIMIT"]

RATE_INTEGRATOR_LIMIT: dict[str, tuple[float, float, float]] = {
    # PX4: MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM, 0.3 each (src/modules/mc_rate_control/
    # mc_rate_control_params.yaml), the bound of the I term's output in its normalised torque
    # (src/lib/rate_control/rate_control.cpp, RateControl::updateIntegral)
    "px4": (0.3, 0.3, 0.3),
    # ArduCopter: ATC_RAT_RLL_IMAX, ATC_RAT_PIT_IMAX, ATC_RAT_YAW_IMAX, 0.5 each (AC_ATC_MULTI_RATE_RP_IMAX and
    # AC_ATC_MULTI_RATE_YAW_IMAX in libraries/AC_AttitudeControl/AC_AttitudeControl_Multi.h), the bound of
    # AC_PID's integrator in the rate controller's output, the motors' normalised roll, pitch and yaw (±1)
    "ardupilot": (0.5, 0.5, 0.5),
}
"""Each personality's rate-integrator limit, a share of each axis's full torque (roll, pitch, yaw), when
:attr:`~sitl.autopilot.modes.AutopilotConfig.rate_integrator_limit` leaves it unset."""


VEL_INT_ACCEL_LIMIT_G = 0.5
"""The velocity integrators' share of the commanded acceleration is kept within ±0.5 g."""


@dataclass(frozen=True, slots=True)
class Estimate:
    """What the autopilot knows of the vehicle: NED position (m), velocity (m/s), ``q_nb``, FRD rates (rad/s)."""

    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    q_nb: tuple[float, float, float, float]
    rates_frd_rad_s: tuple[float, float, float]



def rate_integral_bounds(vehicle: VehicleConfig, config: AutopilotConfig) -> Vector3:
    """The bound (rad) of each axis's integrated rate error, so that the integrator's torque
    ``J rate_i ∫e`` stays within ``rate_integrator_limit`` of the axis's full torque
    (:meth:`~sitl.physics.mixer.Mixer.full_torques_n_m`); unset, the personality's
    (:data:`RATE_INTEGRATOR_LIMIT`: PX4 0.3, ArduCopter 0.5).

    PX4's rate controller (src/lib/rate_control/rate_control.cpp, ``RateControl::updateIntegral``) integrates
    its I term's output and constrains it to ``±_lim_int``, MC_RR_INT_LIM / MC_PR_INT_LIM / MC_YR_INT_LIM of its
    normalised torque (0.3 by default; mc_rate_control_params.yaml: "Can be set to increase the amount of
    integrator available to counteract disturbances"). The SITL held ∫e itself within ±0.5 rad before, whatever
    the gain: on heavy_550 (rate I 4 /s²) that let the integrator give 2 rad/s² of pitch, an eighth of what
    PX4's 0.3 allows, and a rotor that lost 20 % of its thrust left it hovering 13° off its setpoint. Every
    zoo vehicle's bound is wider than 0.5 rad (racer_250's yaw 0.61 rad the narrowest), so a flight that never
    met the old bound flies as before, bit for bit. An axis with no I gain gets no bound (nothing integrates)."""
    full = Mixer(vehicle).full_torques_n_m()
    limit = config.rate_integrator_limit or RATE_INTEGRATOR_LIMIT[config.personality]
    out = []
    for i in range(3):
        gain = vehicle.inertia_kg_m2[i] * config.rate_i[i]
        out.append(limit[i] * full[i] / gain if gain > 0.0 else math.inf)
    return out[0], out[1], out[2]


class InnerLoops:
    """Velocity and attitude loops with their integrators (module docstring).

    Parameters
    ----------
    vehicle : VehicleConfig
        The vehicle's truth (mass, inertia, thrust limit: the autopilot is tuned for its vehicle).
    config : AutopilotConfig
        Gains and limits (``attitude_p``, ``rate_p``, ``rate_i``, ``velocity_p``, ...).
    """

    def __init__(self, vehicle: VehicleConfig, config: AutopilotConfig) -> None:
        self.vehicle = vehicle
        self.config = config
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]
        self._rate_int_bound = rate_integral_bounds(vehicle, config)
        self.rate_setpoint_frd_rad_s: Vector3 = (0.0, 0.0, 0.0)  # the rate loop's last setpoint, FRD, rad/s

    def reset(self) -> None:
        """Zero the integrators (at arming)."""
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]

    def reset_velocity(self, thrust_n: float, tilt_cos: float = 1.0) -> None:
        """The velocity loop takes over from OFFBOARD, whose attitude setpoints never ran it: a bumpless
        start from the thrust last applied (``thrust_n``, N, at a tilt of cosine ``tilt_cos``), which the
        vertical integrator takes as its hover-thrust estimate (PX4's position controller starts from its
        hover-thrust estimate the same way); the horizontal integrators start from zero. What they
        integrated long before (take-off) does not come back."""
        c, veh = self.config, self.vehicle
        self._vel_int = [0.0, 0.0, 0.0]
        if c.velocity_z_i > 0.0 and thrust_n > 0.0:
            g = veh.gravity_m_s2
            # thrust = m (g − velocity_z_i · int_z) / tilt  ⇒  int_z for the thrust it had
            lim = VEL_INT_ACCEL_LIMIT_G * g / c.velocity_z_i
            iz = (g - thrust_n * tilt_cos / veh.mass_kg) / c.velocity_z_i
            self._vel_int[2] = min(max(iz, -lim), lim)

    def position(self, target: tuple[float, float, float], est: Estimate) -> tuple[float, float, float]:
        """Position P → NED velocity setpoint (m/s), limited to ``speed_max_m_s``."""
        kp, vmax = self.config.position_p, self.config.speed_max_m_s
        v = [kp * (t - p) for t, p in zip(target, est.position_ned_m)]
        n = math.sqrt(sum(x * x for x in v))
        if n > vmax:
            v = [x * vmax / n for x in v]
        return v[0], v[1], v[2]

    def velocity(self, vel_sp: tuple[float, float, float], est: Estimate, dt: float, vertical_only: bool = False,
                 q_sp: Quaternion = (1.0, 0.0, 0.0, 0.0), yaw: float = 0.0) -> tuple[Quaternion, float]:
        """Velocity PI → NED acceleration → (attitude, normalised thrust), PX4 PositionControl style."""
        c, veh = self.config, self.vehicle
        acc = [0.0, 0.0, 0.0]
        for i in range(3):
            err = vel_sp[i] - est.velocity_ned_m_s[i]
            kp, ki = (c.velocity_z_p, c.velocity_z_i) if i == 2 else (c.velocity_p, c.velocity_i)
            # the integral's share of the acceleration within ±0.5 g: enough for a wind of half the weight or
            # a payload of half the mass (a clamp in m/s·s would cap it at velocity_i·2 m/s², a light wind)
            lim = VEL_INT_ACCEL_LIMIT_G * veh.gravity_m_s2 / ki if ki > 0.0 else 0.0
            self._vel_int[i] = min(max(self._vel_int[i] + err * dt, -lim), lim)
            acc[i] = kp * err + ki * self._vel_int[i]
        g = veh.gravity_m_s2
        if vertical_only:
            roll, pitch, _ = euler_from_quat(q_sp)
            tilt = max(math.cos(roll) * math.cos(pitch), TILT_COSINE_FLOOR)
            thrust_n = veh.mass_kg * (g - acc[2]) / tilt
            return q_sp, min(max(thrust_n / veh.max_thrust_n, 0.0), 1.0)
        # thrust vector (NED, N) = m (a − g e3); attitude points body −z along it
        f = (veh.mass_kg * acc[0], veh.mass_kg * acc[1], veh.mass_kg * (acc[2] - g))
        fz = min(f[2], -0.1 * veh.mass_kg * g)
        tmax = math.tan(math.radians(c.tilt_max_deg))
        fh = math.hypot(f[0], f[1])
        scale = min(1.0, tmax * -fz / fh) if fh > 1e-9 else 1.0
        fx, fy = f[0] * scale, f[1] * scale
        cy, sy = math.cos(yaw), math.sin(yaw)
        ff, fr = cy * fx + sy * fy, -sy * fx + cy * fy  # heading frame
        # body −z in NED is (−cos φ sin θ, sin φ, −cos φ cos θ): forward force needs θ < 0
        pitch = math.atan2(-ff, -fz)
        roll = math.atan2(fr, math.hypot(ff, fz))
        thrust_n = math.sqrt(fx * fx + fy * fy + fz * fz)
        return quat_from_euler(roll, pitch, yaw), min(max(thrust_n / veh.max_thrust_n, 0.0), 1.0)

    def attitude(self, est: Estimate, q_sp: Quaternion | None, rates_ff: Vector3, dt: float,
                 landed: bool) -> Vector3:
        """Attitude-error quaternion → rate setpoint → rate PI → torques (N·m). ``q_sp`` None: a rates-only
        setpoint, ``rates_ff`` (FRD, rad/s) is the rate setpoint itself (within ``rate_max_rad_s``)."""
        c, veh = self.config, self.vehicle
        qe = (1.0, 0.0, 0.0, 0.0) if q_sp is None else quat_multiply(quat_conjugate(est.q_nb), q_sp)  # body → setpoint
        sgn = 1.0 if qe[0] >= 0.0 else -1.0
        torques = []
        rate_sps = []
        for i in range(3):
            rate_sp = 2.0 * sgn * qe[i + 1] * c.attitude_p[i] + rates_ff[i]
            lim = c.rate_max_rad_s[i]
            rate_sp = min(max(rate_sp, -lim), lim)
            rate_sps.append(rate_sp)
            err = rate_sp - est.rates_frd_rad_s[i]
            if not landed:  # no integration on the ground
                b = self._rate_int_bound[i]
                self._rate_int[i] = min(max(self._rate_int[i] + err * dt, -b), b)
            acc = c.rate_p[i] * err + c.rate_i[i] * self._rate_int[i]
            torques.append(veh.inertia_kg_m2[i] * acc)
        self.rate_setpoint_frd_rad_s = (rate_sps[0], rate_sps[1], rate_sps[2])
        return torques[0], torques[1], torques[2]

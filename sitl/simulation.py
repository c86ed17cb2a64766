"""The simulated vehicle: plant + mixer + disturbances + autopilot, advanced in simulated time. Pure.

``advance(dt)`` runs the autopilot at ``autopilot_rate_hz`` and the plant at the vehicle's physics
rate (RK4). What the vehicle *reports* (its telemetry) is the truth plus the scenario's sensor noise;
the autopilot itself flies on the truth (a well-converged estimator). The applied disturbance is
kept for the ground-truth record.
"""
from __future__ import annotations

import numpy as np

from sitl.autopilot.control import Estimate
from sitl.autopilot.modes import Autopilot, AutopilotConfig
from sitl.physics.airframe import VehicleConfig
from sitl.physics.disturbance import Disturbances, SensorNoise
from sitl.physics.mixer import Mixer, MixerOutput
from sitl.physics.plant import Plant
from sitl.physics.stepping import advance_plant, measure
from sitl.scenario import ScenarioConfig

__all__ = ["SimulatedVehicle"]


class SimulatedVehicle:
    """Everything of the SITL vehicle except its I/O.

    Parameters
    ----------
    vehicle, autopilot, scenario : the three configs.
    autopilot_rate_hz : float
        Rate of the autopilot's controllers (PX4's rate loop runs at 400 Hz and faster); 500 Hz makes
        its 2 ms step divide both 100 Hz and 250 Hz lockstep periods.
    position_ned_m : initial position on the ground (``d = 0``) or in the air.
    """

    def __init__(
        self,
        vehicle: VehicleConfig,
        autopilot: AutopilotConfig,
        scenario: ScenarioConfig,
        autopilot_rate_hz: float = 500.0,
        position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.vehicle = vehicle
        self.scenario = scenario
        rng = np.random.default_rng(scenario.seed)
        self.disturbances = Disturbances(scenario.disturbance, scenario.payload, rng)
        self.noise = SensorNoise(scenario.sensor_noise, rng)
        airborne = position_ned_m[2] < 0.0
        self.plant = Plant(vehicle, position_ned_m, rotor_speed_rad_s=None if airborne else 0.0, ground=True)
        self.mixer = Mixer(vehicle)
        self.autopilot = Autopilot(vehicle, autopilot)
        self.t = 0.0
        self._n_sub = max(1, int(round(vehicle.physics_rate_hz / autopilot_rate_hz)))
        self._dt_ap = 1.0 / autopilot_rate_hz
        self._dt_p = self._dt_ap / self._n_sub
        self._m0 = vehicle.mass_kg
        self.mix_out = MixerOutput((0.0,) * 4, 0.0, (0.0, 0.0, 0.0), False)
        self.saturated_steps = 0
        self.steps = 0
        self._pending = 0.0
        self.wrench = (0.0,) * 6  # the external wrench of the last autopilot period (mean), N and N m

    def estimate(self) -> Estimate:
        p = self.plant
        q, _, rates = p.attitude()
        x = p.x
        return Estimate((x[0], x[1], x[2]), (x[3], x[4], x[5]), q, rates)

    def advance(self, dt: float) -> None:
        """Advance simulated time by ``dt`` s (in whole autopilot periods; a remainder carries over)."""
        self._pending += dt
        ap, plant, dist = self.autopilot, self.plant, self.disturbances
        while self._pending >= self._dt_ap - 1e-12:
            self._pending -= self._dt_ap
            est = self.estimate()
            thrust, torque = ap.step(self.t, self._dt_ap, est)
            if ap.armed:
                out = self.mixer.mix(thrust, torque)
                cmd = out.rotor_speed_rad_s
            else:
                out, cmd = MixerOutput((0.0,) * 4, 0.0, (0.0, 0.0, 0.0), False), (0.0, 0.0, 0.0, 0.0)
            self.mix_out = out
            self.steps += 1
            self.saturated_steps += out.saturated
            self.wrench = advance_plant(plant, cmd, dist, self.t, self._n_sub, self._dt_p, self._m0)
            self.t += self._dt_ap

    def measured(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                tuple[float, float, float, float], tuple[float, float, float]]:
        """What the telemetry reports: position, velocity, ``q_nb``, FRD rates, with sensor noise."""
        est = self.estimate()
        return measure(self.noise, est.position_ned_m, est.velocity_ned_m_s, est.q_nb, est.rates_frd_rad_s)

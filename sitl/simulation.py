"""The simulated vehicle: plant + mixer + disturbances + autopilot, advanced in simulated time. Pure.

``advance(dt)`` runs the autopilot at ``autopilot_rate_hz`` and the plant at the vehicle's physics
rate (RK4). What the vehicle *reports* (its telemetry) is the truth plus the scenario's sensor noise;
the autopilot itself flies on the truth (a well-converged estimator). The applied disturbance is
kept for the ground-truth record.

The link's transport delay (DESIGN.md's link-latency disturbance) is modelled here, so that the SITL
and the offline split simulator share it: a setpoint given to :meth:`SimulatedVehicle.submit_setpoint`
reaches the autopilot ``setpoint_delay_s`` later, and :meth:`SimulatedVehicle.measured` reports the
state of ``telemetry_delay_s`` ago.
"""
from __future__ import annotations

import math
from array import array
from collections import deque
from dataclasses import dataclass

import numpy as np

from mavlink_bridge.common.frames import Quaternion, Vector3, quat_conjugate, quat_rotate, tilt_rad
from mavlink_bridge.common.schema import param
from sitl.autopilot.control import Estimate
from sitl.autopilot.modes import Autopilot, AutopilotConfig, setpoint_is_well_formed
from sitl.physics.airframe import VehicleConfig
from sitl.physics.disturbance import Disturbances, SensorNoise
from sitl.physics.mixer import Mixer, MixerOutput
from sitl.physics.plant import Plant
from sitl.physics.stepping import advance_plant, measure
from sitl.scenario import ScenarioConfig

__all__ = ["FlightTruth", "SimulatedVehicle", "TransportConfig"]


@dataclass(frozen=True, slots=True)
class TransportConfig:
    """Transport delay between the companion and the autopilot, each way (s)."""

    setpoint_delay_s: float = param(0.0, unit="s", min=0.0, max=0.5, doc="companion → autopilot")
    telemetry_delay_s: float = param(0.0, unit="s", min=0.0, max=0.5, doc="autopilot → companion")

    @property
    def round_trip_s(self) -> float:
        """Both ways, s: what a TIMESYNC exchange over this link takes (the shell answers after both)."""
        return self.setpoint_delay_s + self.telemetry_delay_s


MAX_TOUCHDOWNS_KEPT = 64
MIN_AIRBORNE_S = 0.1
MIN_TOUCHDOWN_SPEED_M_S = 0.05


class FlightTruth:
    """What really happened to the vehicle, from the simulator's state (never from its telemetry): the
    verdict a test or a campaign judges a flight by, whatever the companion reports.

    Updated once per autopilot period: the largest horizontal distance from the start (m) and altitude above
    the ground (m, up), the largest tilt (rad, :func:`~mavlink_bridge.common.frames.tilt_rad`), every touchdown
    (an airborne plant reaching the ground, ``d ≥ 0``) with its downward speed (m/s), leaving out ground
    chatter (back within ``MIN_AIRBORNE_S`` of lifting off, slower than ``MIN_TOUCHDOWN_SPEED_M_S``), and
    the time airborne. With ``trajectory``, also the true position at every period
    (:meth:`trajectory_arrays`; 32 bytes a period, 58 MB an hour at 500 Hz), to score a flight on the
    truth rather than on its noisy telemetry.
    """

    def __init__(self, start_ned_m: tuple[float, float, float], trajectory: bool = False) -> None:
        self.start_ned_m = start_ned_m
        self._trajectory: array[float] | None = array("d") if trajectory else None  # t s, then N, E, D m
        self.max_distance_m = 0.0
        self.max_altitude_m = max(0.0, -start_ned_m[2])
        self.max_tilt_rad = 0.0
        self.touchdowns: list[tuple[float, float]] = []  # (t s, speed m/s down), the first MAX_TOUCHDOWNS_KEPT
        self.touchdown_count = 0
        self.max_touchdown_speed_m_s = 0.0
        self.airborne_s = 0.0
        self._contacts_seen = 0
        self._lift_t = -math.inf
        self._on_ground_before = start_ned_m[2] >= 0.0
        self._x: list[float] = [*start_ned_m, 0.0, 0.0, 0.0]

    def update(self, plant: Plant, dt_s: float, t_s: float) -> None:
        """One autopilot period: the plant's state at the simulator's time ``t_s`` (s)."""
        x = self._x = plant.x
        if self._trajectory is not None:
            self._trajectory.extend((t_s, x[0], x[1], x[2]))
        n0, e0, _ = self.start_ned_m
        dn, de = x[0] - n0, x[1] - e0
        dist = math.sqrt(dn * dn + de * de)
        if dist > self.max_distance_m:
            self.max_distance_m = dist
        if -x[2] > self.max_altitude_m:
            self.max_altitude_m = -x[2]
        if not plant.on_ground:
            self.airborne_s += dt_s
            if self._on_ground_before:
                self._lift_t = plant.t - dt_s
        self._on_ground_before = plant.on_ground
        if plant.paper:  # Euler angles in the state
            c = math.cos(x[6]) * math.cos(x[7])
            tilt = math.acos(1.0 if c > 1.0 else (-1.0 if c < -1.0 else c))
        else:
            tilt = tilt_rad((x[6], x[7], x[8], x[9]))
        if tilt > self.max_tilt_rad:
            self.max_tilt_rad = tilt
        if plant.contacts != self._contacts_seen and plant.last_contact is not None:
            self._contacts_seen = plant.contacts
            t, speed = plant.last_contact
            if t - self._lift_t < MIN_AIRBORNE_S and speed < MIN_TOUCHDOWN_SPEED_M_S:
                return  # ground chatter at lift-off or after a landing, not a flight that ended
            self.touchdown_count += 1
            if len(self.touchdowns) < MAX_TOUCHDOWNS_KEPT:
                self.touchdowns.append((t, speed))
            self.max_touchdown_speed_m_s = max(self.max_touchdown_speed_m_s, speed)

    def trajectory_arrays(self) -> dict[str, np.ndarray]:
        """The recorded trajectory: ``t_s`` (n,) the simulator's time, s (``time_boot_ms`` / 1000 of the
        telemetry sent at it); ``position_ned_m`` (n, 3) the true position, NED, m. Empty without
        ``trajectory``."""
        rows = np.frombuffer(self._trajectory, dtype=float).reshape(-1, 4) if self._trajectory else \
            np.zeros((0, 4))
        return {"t_s": rows[:, 0].copy(), "position_ned_m": rows[:, 1:].copy()}

    def summary(self, armed: bool, mode: str, on_ground: bool, t_s: float) -> dict:
        """A JSON-ready record; ``armed``, ``mode`` and ``on_ground`` are the vehicle's at the end."""
        x = self._x
        return {"t_s": t_s, "final_position_ned_m": list(x[:3]), "final_velocity_ned_m_s": list(x[3:6]),
                "max_distance_m": self.max_distance_m, "max_altitude_m": self.max_altitude_m,
                "max_tilt_deg": math.degrees(self.max_tilt_rad), "airborne_s": self.airborne_s,
                "touchdown_count": self.touchdown_count, "max_touchdown_speed_m_s": self.max_touchdown_speed_m_s,
                "touchdowns": [{"t_s": t, "speed_m_s": v} for t, v in self.touchdowns],
                "armed": armed, "mode": mode, "on_ground": on_ground}


class SimulatedVehicle:
    """Everything of the SITL vehicle except its I/O.

    Parameters
    ----------
    vehicle, autopilot, scenario : the three configs.
    autopilot_rate_hz : float
        Rate of the autopilot's controllers (PX4's rate loop runs at 400 Hz and faster); 500 Hz makes
        its 2 ms step divide both 100 Hz and 250 Hz lockstep periods.
    position_ned_m : initial position on the ground (``d = 0``) or in the air.
    transport : TransportConfig or None
        Delays of setpoints and telemetry (none by default).
    scenario_start_s : float
        How long into the run (s) the scenario's clock starts: its disturbances are sampled at
        ``t - scenario_start_s`` (:mod:`sitl.physics.disturbance`: what acts from ``t0_s = 0`` acts from the
        run's start, later events wait for their time on that clock). 0: the run's own clock.
    record_trajectory : bool
        Keep the true position of every period in :attr:`truth` (:meth:`FlightTruth.trajectory_arrays`).
    """

    def __init__(
        self,
        vehicle: VehicleConfig,
        autopilot: AutopilotConfig,
        scenario: ScenarioConfig,
        autopilot_rate_hz: float = 500.0,
        position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        transport: TransportConfig | None = None,
        scenario_start_s: float = 0.0,
        record_trajectory: bool = False,
    ) -> None:
        self.vehicle = vehicle
        scenario = scenario.for_vehicle(vehicle.mass_kg, vehicle.gravity_m_s2)
        self.scenario = scenario
        rng = np.random.default_rng(scenario.seed)
        if not 0.0 <= scenario_start_s <= 3600.0:
            raise ValueError(f"scenario_start_s must be within [0, 3600] s, got {scenario_start_s}")
        self.scenario_start_s = scenario_start_s
        self.disturbances = Disturbances(scenario.disturbance, scenario.payload, rng, t_first_s=-scenario_start_s,
                                         motor_fault=scenario.motor_fault)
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
        self.flying_steps = 0  # autopilot periods armed and off the ground ...
        self.flying_saturated_steps = 0  # ... and those of them with a rotor clipped
        self.transport = transport or TransportConfig()
        self._setpoints: deque[tuple[float, Quaternion, float, Vector3, int]] = deque()
        n_hist = int(self.transport.telemetry_delay_s * autopilot_rate_hz) + 2
        self._history: deque[tuple[float, Estimate, Vector3]] = deque(maxlen=n_hist)
        self._pending = 0.0
        self.wrench = (0.0,) * 6  # the external wrench of the last autopilot period (mean), N and N m
        self.truth = FlightTruth(position_ned_m, trajectory=record_trajectory)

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
            sps = self._setpoints
            while sps and sps[0][0] <= self.t + 1e-9:  # delayed setpoints that have arrived
                t_arrive, q, thrust, rates, mask = sps.popleft()
                ap.on_setpoint(t_arrive, q, thrust, rates, mask)
            est = self.estimate()
            if self.transport.telemetry_delay_s > 0.0:
                self._history.append((self.t, est, self.specific_force_now()))
            thrust, torque = ap.step(self.t, self._dt_ap, est)
            if ap.armed:
                out = self.mixer.mix(thrust, torque)
                cmd = out.rotor_speed_rad_s
            else:
                out, cmd = MixerOutput((0.0,) * 4, 0.0, (0.0, 0.0, 0.0), False), (0.0, 0.0, 0.0, 0.0)
            self.mix_out = out
            if ap.armed and not plant.on_ground:  # flying: on the ground the idle rotors sit at their floor
                self.flying_steps += 1
                self.flying_saturated_steps += out.saturated
            self.wrench = advance_plant(plant, cmd, dist, self.t - self.scenario_start_s, self._n_sub, self._dt_p,
                                        self._m0)
            self.t += self._dt_ap
            self.truth.update(plant, self._dt_ap, self.t)

    def truth_summary(self) -> dict:
        """:meth:`FlightTruth.summary` at the current state, with ``rotor_saturation_fraction``: the share of the
        autopilot periods flown armed and off the ground in which the mixer clipped a rotor (0 before any; the
        offline simulator's metric of the same name, over the whole flight rather than the mission alone; on
        the ground an armed vehicle's idle rotors sit at their floor, which the mixer reports as clipped).
        Only the vehicle knows it: a companion over MAVLink sees no rotor."""
        ap = self.autopilot
        summary = self.truth.summary(ap.armed, ap.mode.value, self.plant.on_ground, self.t)
        n = self.flying_steps
        summary["rotor_saturation_fraction"] = self.flying_saturated_steps / n if n else 0.0
        return summary

    def submit_setpoint(self, now: float, q_nb: Quaternion, thrust: float, rates_frd_rad_s: Vector3,
                        type_mask: int) -> bool:
        """A SET_ATTITUDE_TARGET arriving from the link at ``now``; the autopilot sees it
        ``setpoint_delay_s`` later. False when it was refused as malformed
        (:func:`~sitl.autopilot.modes.setpoint_is_well_formed`)."""
        delay = self.transport.setpoint_delay_s
        if delay <= 0.0:
            return self.autopilot.on_setpoint(now, q_nb, thrust, rates_frd_rad_s, type_mask)
        if not setpoint_is_well_formed(q_nb, thrust, rates_frd_rad_s, type_mask):
            return False
        self._setpoints.append((now + delay, q_nb, thrust, rates_frd_rad_s, type_mask))
        return True

    def specific_force_now(self) -> Vector3:
        """What an ideal accelerometer reads now: ``Rᵀ (a − g e₃)`` in FRD, m/s² (``(0, 0, −g)`` at hover)."""
        p = self.plant
        q, _, _ = p.attitude()
        a = p.accel
        g = self.vehicle.gravity_m_s2
        return quat_rotate(quat_conjugate(q), (a[0], a[1], a[2] - g))

    def _delayed(self) -> tuple[Estimate, Vector3]:
        if self.transport.telemetry_delay_s <= 0.0 or not self._history:
            return self.estimate(), self.specific_force_now()
        cutoff = self.t - self.transport.telemetry_delay_s + 1e-9
        best = self._history[0]
        for entry in self._history:
            if entry[0] <= cutoff:
                best = entry
        return best[1], best[2]

    def measured(self) -> tuple[Vector3, Vector3, Quaternion, Vector3]:
        """What the telemetry reports: position, velocity, ``q_nb``, FRD rates, with sensor noise, as
        they were ``telemetry_delay_s`` ago."""
        est, _ = self._delayed()
        return measure(self.noise, est.position_ned_m, est.velocity_ned_m_s, est.q_nb, est.rates_frd_rad_s, self.t)

    def measured_specific_force(self) -> Vector3:
        """The accelerometer (FRD, m/s²), as it read ``telemetry_delay_s`` ago (noise-free)."""
        return self._delayed()[1]

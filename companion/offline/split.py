"""Offline split simulator: the companion's thrust-attitude controller behind a vehicle's own autopilot.

What a companion flies over MAVLink, without the sockets: each control period the controller reads the
vehicle's (delayed, noisy) telemetry, computes thrust (N) and the attitude setpoint, the companion's
thrust map turns the thrust into MAVLink's normalised value, and the setpoint goes to the
:class:`~sitl.simulation.SimulatedVehicle` (its own attitude and rate loops, motors, the plant of eq. 7
or the rigid body, the scenario's disturbances, the zoo vehicle's transport delays). Pure: time is
simulated, randomness comes from the scenario's seed, and the same seed gives the same run.

The log is a :class:`~mavlink_bridge.common.records.FlightLog` over the x, y, z channels; beside ξ̂ it
holds the external force per unit mass that the scenario applied (``xi_external``) and the lumped
disturbance the observer should see with the ``attitude`` input (``xi_lumped``: the measured acceleration
minus the one the measured attitude and commanded thrust realise), so the observer can be judged.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import cast

import numpy as np

from companion.config import CompanionConfig
from companion.control import ThrustAttitudeController, VehicleState
from companion.control.channel import STATUS_INDEX
from companion.control.identify import Excitation, Identified
from companion.flight.identification import (
    IdentificationRun,
    fly_identification_hover,
    limit_cycle_fallback,
    tuned,
)
from companion.flight.profiles import profile_for
from companion.flight.safety import LimitCycleDetector
from companion.guidance.trajectory import Trajectory, TrajectoryConfig
from companion.offline.metrics import compute_metrics
from companion.offline.sim import SimResult
from mavlink_bridge.common.frames import euler_from_quat, quat_from_euler
from mavlink_bridge.common.records import FlightLog
from mavlink_bridge.mavlink.modes import CopterMode, MavCmd, Px4Main
from sitl.autopilot.modes import Autopilot
from sitl.scenario import ScenarioConfig
from sitl.simulation import SimulatedVehicle
from sitl.zoo import ZooVehicle, load_zoo

# load_zoo: the CLI's door to the zoo (only companion.offline imports sitl)
__all__ = ["simulate_split", "companion_for", "identify_vehicle", "tuned", "load_zoo"]

FORCE_ARM = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: arm in the air (the run starts airborne)


def _offboard_in_the_air(ap: Autopilot, q_nb: tuple[float, float, float, float], hover: float) -> None:
    """Arm and take the offboard mode in the air, as if the vehicle's own loop had held it there: its last
    attitude setpoint ``q_nb`` at the hover thrust ``hover`` (normalised), which PX4 flies in OFFBOARD until a
    setpoint comes and ArduCopter's GUIDED_NOGPS takes its heading from, after a setpoint stream (PX4's
    offboard signal). Raises RuntimeError when the autopilot did not take it."""
    for k in range(3):
        ap.on_setpoint(-0.02 + 0.01 * k, q_nb, hover, (0.0, 0.0, 0.0), 7)
    ap.command(0.0, MavCmd.COMPONENT_ARM_DISARM, (1.0, FORCE_ARM))
    ap.attitude_target = (q_nb, hover)
    if ap.px4:
        ap.command(0.0, MavCmd.DO_SET_MODE, (1.0, float(Px4Main.OFFBOARD)))
    else:
        ap.set_param("GUID_OPTIONS", 8.0)
        ap.command(0.0, MavCmd.DO_SET_MODE, (1.0, float(CopterMode.GUIDED_NOGPS)))
    if not ap.armed or ap.mode.value != "OFFBOARD":
        raise RuntimeError(f"the simulated autopilot did not take offboard control ({ap.mode.value})")


def companion_for(zoo: ZooVehicle, base: CompanionConfig) -> CompanionConfig:
    """``base`` with only the mass and the thrust map and limits changed to the zoo vehicle's spec (what
    a user knows of a vehicle: its weight and its maximum thrust). Everything else stays default."""
    v = zoo.vehicle
    ctl = base.controller
    t_max = v.max_thrust_n
    model = dataclasses.replace(ctl.model, mass_kg=v.mass_kg)
    limits = ctl.limits.for_vehicle_thrust(t_max)
    return dataclasses.replace(base, controller=dataclasses.replace(ctl, model=model, limits=limits),
                               thrust_map=dataclasses.replace(base.thrust_map, kind="linear", max_thrust_n=t_max))


def simulate_split(zoo: ZooVehicle, companion: CompanionConfig, scenario: ScenarioConfig,
                   trajectory: TrajectoryConfig, *, duration_s: float | None = None,
                   control_rate_hz: float = 100.0, progress: Callable[[float], None] | None = None) -> SimResult:
    """Fly ``trajectory`` with ``companion``'s controller behind ``zoo``'s autopilot under ``scenario``.

    ``progress`` (optional) is called with the completed fraction in [0, 1] about a hundred times.

    The vehicle starts hovering at the trajectory's start, armed in OFFBOARD (PX4 personality) or
    GUIDED_NOGPS with GUID_OPTIONS bit 3 (ArduCopter). A response that leaves the link's delays unknown takes
    the zoo link's round trip, split evenly, as ``companion fly`` takes the one TIMESYNC measures before
    take-off (``ResponseConfig.with_measured_link``). Returns the log and the metrics.
    """
    wall0 = time.perf_counter()
    dt = 1.0 / control_rate_hz
    duration = scenario.duration_s if duration_s is None else duration_s
    n = int(round(duration * control_rate_hz))
    traj = Trajectory(trajectory)
    ref0 = traj.sample(0.0)
    # the run starts in the air, its motors already turning: ArduCopter's arming delay and spool-up (which hold
    # a vehicle armed on the ground at idle) would drop it 2 m first
    autopilot = (zoo.autopilot if zoo.autopilot.personality == "px4"
                 else dataclasses.replace(zoo.autopilot, arming_delay_s=0.0, spool_time_s=0.0))
    sim = SimulatedVehicle(zoo.vehicle, autopilot, scenario, position_ned_m=ref0.position_ned_m,
                           transport=zoo.transport)
    ap = sim.autopilot
    ctl_cfg = companion.controller
    m_nom, g = ctl_cfg.model.mass_kg, ctl_cfg.model.gravity_m_s2
    hover = companion.thrust_map.normalise(m_nom * g, m_nom, g)
    _offboard_in_the_air(ap, quat_from_euler(0.0, 0.0, ref0.yaw_rad), hover)
    ctl_cfg = dataclasses.replace(ctl_cfg, response=ctl_cfg.response.with_measured_link(zoo.transport.round_trip_s))
    ctl = ThrustAttitudeController(ctl_cfg, dt)
    fold_lead = ctl_cfg.response.rate_fold_lead_s
    guard = LimitCycleDetector(companion.limit_cycle, ctl_cfg.tilt_max_rad)
    limit_cycles: list[float] = []  # s, each trip of the guard
    limit_cycle_axis: str | None = None  # what swung at the first
    fell_back_at: int | None = None  # the step from which the cautious controller flies
    profile = profile_for(autopilot.personality)  # what the flight loop's profile sends (PX4 drops the rates)
    chans = (ctl.position.x, ctl.position.y, ctl.position.z)
    nominal = np.asarray([ch.nominal for ch in chans])
    need_accel = ctl_cfg.observer_input == "accelerometer"
    m_true = zoo.vehicle.mass_kg
    tick = max(1, n // 100)
    cols: dict[str, list[object]] = {k: [] for k in (
        "t_s", "position_ned_m", "velocity_ned_m_s", "reference_ned_m", "euler_rad", "reference_euler_rad",
        "thrust_n", "thrust_cmd_n", "thrust_normalized", "mixer_saturated", "status", "xi_external",
        "accel_true", "realised")}
    for k in range(n):
        t = k * dt
        pos, vel, q, rates = sim.measured()
        force = sim.noise.accelerometer(sim.measured_specific_force()) if need_accel else None  # as the SITL reads it
        state = VehicleState(pos, vel, q, rates, True, False, specific_force_frd_m_s2=force)
        ref = traj.sample(t)
        sp = ctl.update(t, state, ref, dt)
        roll_rad, pitch_rad, _ = euler_from_quat(q)  # measured, Z-Y-X
        if guard.update(t, sp.roll_rad, sp.pitch_rad, roll_rad, pitch_rad, ctl.position.vertical_demand):
            guard.reset(count_measured=False)  # as the flight loop: cautious, once
            fallback = limit_cycle_fallback(dataclasses.replace(companion, controller=ctl_cfg),
                                            zoo.transport.round_trip_s,
                                            guard.axis == "vertical") if not limit_cycles else None
            limit_cycles.append(t)
            limit_cycle_axis = limit_cycle_axis or guard.axis
            if fallback is not None:
                ctl_cfg = fallback.controller
                slower = ThrustAttitudeController(ctl_cfg, dt)
                slower.carry_from(ctl, 1.0)  # the same thrust map
                ctl, fold_lead = slower, ctl_cfg.response.rate_fold_lead_s
                chans = (ctl.position.x, ctl.position.y, ctl.position.z)
                fell_back_at = k
        thrust_norm = companion.thrust_map.normalise(sp.thrust_n, m_nom, g)
        q_sp = profile.attitude_to_send(sp.q_nb, sp.body_rate_ff_frd_rad_s, fold_lead)
        sim.submit_setpoint(sim.t, q_sp, thrust_norm, sp.body_rate_ff_frd_rad_s, 0)
        true_q, _, _ = sim.plant.attitude()
        x = sim.plant.x
        cols["t_s"].append(t)
        cols["position_ned_m"].append((x[0], x[1], x[2]))
        cols["velocity_ned_m_s"].append((x[3], x[4], x[5]))
        cols["reference_ned_m"].append(ref.position_ned_m)
        cols["euler_rad"].append(euler_from_quat(true_q))
        cols["reference_euler_rad"].append((sp.roll_rad, sp.pitch_rad, ref.yaw_rad))
        cols["thrust_cmd_n"].append(sp.thrust_n)
        cols["thrust_normalized"].append(thrust_norm)
        cols["status"].append([ch.status_row for ch in chans])
        cols["realised"].append(ctl.position.realised_acceleration(true_q, sim.plant.thrust_n))
        sim.advance(dt)
        w = sim.wrench
        cols["xi_external"].append((w[0] / m_true, w[1] / m_true, w[2] / m_true))
        cols["accel_true"].append(sim.plant.accel)
        cols["thrust_n"].append(sim.plant.thrust_n)
        cols["mixer_saturated"].append(sim.mix_out.saturated)
        if progress is not None and k % tick == 0:
            progress(k / n)
    if progress is not None:
        progress(1.0)
    status = np.asarray(cols.pop("status"), dtype=float)
    realised = np.asarray(cols.pop("realised"))
    accel = np.asarray(cols.pop("accel_true"))
    log = cast(FlightLog, {k: np.asarray(v, dtype=bool if k == "mixer_saturated" else float)
                           for k, v in cols.items()})
    log["xi_hat"] = status[:, :, STATUS_INDEX["disturbance_estimate"]]
    gains = [STATUS_INDEX["kp"], STATUS_INDEX["kd"], STATUS_INDEX["ki"]]
    log["gains_rel"] = status[:, :, gains] / nominal[None, :, :]
    if fell_back_at is not None:  # relative to the nominal gains each controller flew
        after = np.asarray([ch.nominal for ch in chans])
        log["gains_rel"][fell_back_at:] = status[fell_back_at:, :, gains] / after[None, :, :]
    log["xi_lumped"] = accel - realised  # what the plant did beyond what attitude and thrust explain
    wall = time.perf_counter() - wall0
    metrics = compute_metrics(log, t_step=sim.disturbances.step_time_s)
    tilt = np.degrees(np.arccos(np.clip(np.cos(log["euler_rad"][:, 0]) * np.cos(log["euler_rad"][:, 1]), -1, 1)))
    metrics.update({"controller": ctl_cfg.kind, "duration_s": duration, "controller_rate_hz": control_rate_hz,
                    "physics_rate_hz": zoo.vehicle.physics_rate_hz, "plant_model": zoo.vehicle.model,
                    "nan_events": ctl.invalid_input_events + ctl.nonfinite_output_events,
                    "dt_out_of_range_events": ctl.dt_out_of_range_events, "wall_time_s": wall,
                    "sim_speed_x": duration / wall if wall > 0 else None})
    metrics.update({"limit_cycle_s": limit_cycles[0] if limit_cycles else None,
                    "limit_cycle_fallback": fell_back_at is not None,
                    "limit_cycles": len(limit_cycles), "limit_cycle_axis": limit_cycle_axis})
    metrics.update({"vehicle": zoo.name, "observer_input": ctl_cfg.observer_input,
                    "tilt_max_deg": float(tilt.max()), "tilt_p99_deg": float(np.percentile(tilt, 99))})
    return SimResult(log, metrics)


def identify_vehicle(zoo: ZooVehicle, companion: CompanionConfig, excitation: Excitation | None = None,
                     control_rate_hz: float = 100.0) -> Identified:
    """The identification hover ``companion identify --connect`` flies (:func:`fly_identification_hover`),
    flown against the zoo vehicle in calm air without a link. The link's round trip is the zoo vehicle's
    transport delays, both ways (s): what TIMESYNC reads behind the SITL (its shell,
    :class:`sitl.shell.MavlinkShell`, answers after both), so offline and over MAVLink split the fit's lag
    the same way (:meth:`~companion.control.identify.Identified.response`)."""
    altitude_m = 2.0
    run_s = IdentificationRun.standalone(excitation or Excitation()).segment_s
    sim = SimulatedVehicle(zoo.vehicle, zoo.autopilot, ScenarioConfig(duration_s=run_s),
                           position_ned_m=(0.0, 0.0, -altitude_m), transport=zoo.transport)
    ap = sim.autopilot
    m_nom, g = companion.controller.model.mass_kg, companion.controller.model.gravity_m_s2
    hover = companion.thrust_map.normalise(m_nom * g, m_nom, g)
    _offboard_in_the_air(ap, (1.0, 0.0, 0.0, 0.0), hover)

    def send(q_nb: tuple[float, float, float, float], thrust_normalized: float) -> None:
        sim.submit_setpoint(sim.t, q_nb, thrust_normalized, (0.0, 0.0, 0.0), 7)

    return fly_identification_hover(companion, sim.measured, send, sim.advance, excitation, control_rate_hz,
                                    altitude_m, link_round_trip_s=zoo.transport.round_trip_s)

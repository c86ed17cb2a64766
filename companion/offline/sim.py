"""Offline closed-loop simulator: the paper's full six-channel scheme against the bundled plant.

No sockets, no clocks: ``simulate`` is a pure function of its configs (time is simulated, randomness
comes from the scenario's seed). Per control period ``dt_c = 1/controller_rate_hz``:

1. measure the true state (plus the scenario's sensor noise) → :class:`VehicleState`;
2. :class:`~companion.control.PaperController` → thrust and torques (eqs. 8–12);
3. the plus-frame mixer (eq. 1) → rotor speed commands, saturating honestly; what the rotors can
   really produce is reported back to the controller;
4. ``physics_rate/controller_rate`` RK4 steps of the plant (eq. 7 or eqs. 3–4) under the
   scenario's disturbances.

The simulator knows what the controller cannot, and logs it for evaluation: the applied external
wrench and the *lumped* disturbance of each channel, ``ξ_γ = γ̈_true − v_γ`` (mean over the control
period; for the attitude channels γ̇ is the body rate, as the controller assumes), which is what the
LESO is meant to estimate (it includes mass and inertia errors, payload,
attitude lag, and the external wrench).
"""
from __future__ import annotations

import gc
import operator
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from itertools import chain
from typing import cast

import numpy as np

from companion.control import ControllerConfig, PaperController, VehicleState
from companion.control.channel import STATUS_INDEX
from companion.guidance.trajectory import Trajectory, TrajectoryConfig
from companion.offline.metrics import compute_metrics
from mavlink_bridge.common.records import FlightLog, Metrics
from sitl.physics.airframe import VehicleConfig
from sitl.physics.disturbance import Disturbances, SensorNoise
from sitl.physics.mixer import Mixer
from sitl.physics.plant import Plant
from sitl.physics.stepping import advance_plant, measure
from sitl.scenario import ScenarioConfig

__all__ = ["SimResult", "simulate", "compute_metrics"]


_STATUS_FIELDS = operator.itemgetter(STATUS_INDEX["disturbance_estimate"], STATUS_INDEX["kp"], STATUS_INDEX["kd"],
                                     STATUS_INDEX["ki"])
_SCALAR_COLUMNS = ("t_s", "thrust_n", "thrust_cmd_n", "mixer_saturated", "mass_kg")


def _columns(names: tuple[str, ...], records: list[tuple], n: int) -> tuple[FlightLog, np.ndarray, np.ndarray]:
    """The per-step records as log columns (n rows each), the channels' ``(ξ̂, k_p, k_d, k_i)`` as an
    ``(n, 6, 4)`` array, and the plant's mass (kg, n). Each column is read straight out of the records
    (``np.fromiter`` over a flat chain, half the cost of ``np.asarray`` on nested tuples)."""
    columns = dict(zip(names, zip(*records))) if records else {k: () for k in names}
    status_rows = chain.from_iterable(columns.pop("channel_status"))  # six ChannelStatus rows a step
    status = np.fromiter(chain.from_iterable(map(_STATUS_FIELDS, status_rows)), float, 24 * n).reshape(n, 6, 4)
    log: dict[str, np.ndarray] = {}
    for k, v in columns.items():
        dtype = bool if k == "mixer_saturated" else float
        if k in _SCALAR_COLUMNS:
            log[k] = np.fromiter(v, dtype, n)
        else:
            width = len(v[0]) if n else 1
            log[k] = np.fromiter(chain.from_iterable(v), dtype, width * n).reshape(n, width)
    mass = log.pop("mass_kg")
    return cast(FlightLog, log), status, mass


@contextmanager
def _cycle_collector_paused() -> Iterator[None]:
    """Pause Python's cycle collector over the loop: the loop makes no reference cycles (tuples of floats,
    freed by reference counting), and the collector kept scanning the growing log (2–10 % of a run)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


@dataclass
class SimResult:
    """Logs (arrays over control steps, SI units, NED/FRD) and the metrics of one run."""

    log: FlightLog
    metrics: Metrics = field(default_factory=lambda: Metrics())


def simulate(vehicle: VehicleConfig, controller: ControllerConfig, scenario: ScenarioConfig,
             trajectory: TrajectoryConfig, *, duration_s: float | None = None,
             progress: Callable[[float], None] | None = None) -> SimResult:
    """Fly ``trajectory`` with ``controller`` on ``vehicle`` under ``scenario``; returns logs and metrics.

    ``progress`` (optional) is called with the completed fraction in [0, 1] about a hundred times.
    """
    wall0 = time.perf_counter()
    scenario = scenario.for_vehicle(vehicle.mass_kg, vehicle.gravity_m_s2)
    rate_c = scenario.controller_rate_hz
    rate_p = vehicle.physics_rate_hz
    n_sub = max(1, int(round(rate_p / rate_c)))
    dt_c = 1.0 / rate_c
    dt_p = dt_c / n_sub
    duration = scenario.duration_s if duration_s is None else duration_s
    n = int(round(duration * rate_c))

    rng = np.random.default_rng(scenario.seed)
    # the wrench's time-only parts ahead, on the sub-steps' midpoints (advance_plant's own expressions)
    dist = Disturbances(scenario.disturbance, scenario.payload, rng, motor_fault=scenario.motor_fault).on_grid(np.array(
        [(k * dt_c + j * dt_p) + 0.5 * dt_p for k in range(n) for j in range(n_sub)]))
    noise = SensorNoise(scenario.sensor_noise, rng)
    traj = Trajectory(trajectory)
    ref0 = traj.sample(0.0)
    plant = Plant(vehicle, ref0.position_ned_m, ref0.yaw_rad, ground=True)
    mixer = Mixer(vehicle)
    ctl = PaperController(controller, dt_c)
    m0 = vehicle.mass_kg
    jx, jy, jz = vehicle.inertia_kg_m2

    # one record per step (references to the tuples the parts return: no copies, one append); the
    # columns are built with numpy after the loop
    names = ("t_s", "position_ned_m", "velocity_ned_m_s", "euler_rad", "rates_frd_rad_s", "reference_ned_m",
             "reference_euler_rad", "thrust_n", "thrust_cmd_n", "torque_frd_n_m", "rotor_speed_cmd_rad_s",
             "mixer_saturated", "wrench_applied", "mass_kg", "channel_status", "v_applied")
    records: list[tuple] = []
    record = records.append
    c0, c1, c2, c3, c4, c5 = chans = (ctl.position.x, ctl.position.y, ctl.position.z, ctl.attitude.roll,
                                      ctl.attitude.pitch, ctl.attitude.yaw)
    nominal = [ch.nominal for ch in chans]
    tick = max(1, n // 100)
    with _cycle_collector_paused():
        for k in range(n):
            t = k * dt_c
            q, euler, rates_b = plant.attitude()
            x = plant.x
            pos, vel = (x[0], x[1], x[2]), (x[3], x[4], x[5])
            pos_m, vel_m, q_m, rates_m = measure(noise, pos, vel, q, rates_b, t)
            rot = plant.rotors
            state = VehicleState(pos_m, vel_m, q_m, rates_m, True, False, rot[0] - rot[1] + rot[2] - rot[3])
            ref = traj.sample(t)
            cmd = ctl.update(t, state, ref, dt_c)
            mix = mixer.mix(cmd.thrust_n, cmd.torque_frd_n_m)
            ctl.apply_actuation(mix.thrust_n, mix.torque_frd_n_m, euler[0], euler[1])
            wrench = advance_plant(plant, mix.rotor_speed_rad_s, dist, t, n_sub, dt_p, m0)
            sp = cmd.setpoint
            record((t, pos, vel, euler, rates_b, ref.position_ned_m, (sp.roll_rad, sp.pitch_rad, ref.yaw_rad),
                    mix.thrust_n, cmd.thrust_n, mix.torque_frd_n_m, mix.rotor_speed_rad_s, mix.saturated, wrench,
                    plant.mass_kg, (c0.status_row, c1.status_row, c2.status_row, c3.status_row, c4.status_row,
                     c5.status_row),
                    (c0.v_applied, c1.v_applied, c2.v_applied, c3.v_applied, c4.v_applied, c5.v_applied)))
            if progress is not None and k % tick == 0:
                progress(k / n)
    if progress is not None:
        progress(1.0)
    log, status, mass = _columns(names, records, n)
    w = log["wrench_applied"]
    log["xi_external"] = np.hstack([w[:, :3] / mass[:, None], w[:, 3:] / np.asarray([jx, jy, jz])[None, :]])
    log["xi_hat"] = status[:, :, 0]
    log["gains_rel"] = status[:, :, 1:] / np.asarray(nominal)[None, :, :]
    # lumped disturbance over each period: ξ = mean γ̈_true − v_applied (the last period has no successor)
    gamma_dot = np.hstack([log["velocity_ned_m_s"], log["rates_frd_rad_s"]])  # what the channels see
    lumped = np.full((n, 6), np.nan)
    if n > 1:
        lumped[:-1] = np.diff(gamma_dot, axis=0) / dt_c - log["v_applied"][:-1]
    log["xi_lumped"] = lumped
    wall = time.perf_counter() - wall0
    metrics = compute_metrics(log, t_step=dist.step_time_s)
    metrics.update({
        "controller": controller.kind,
        "duration_s": duration,
        "controller_rate_hz": rate_c,
        "physics_rate_hz": rate_p,
        "plant_model": vehicle.model,
        "nan_events": ctl.invalid_input_events + ctl.nonfinite_output_events,
        "dt_out_of_range_events": ctl.dt_out_of_range_events,
        "wall_time_s": wall,
        "sim_speed_x": duration / wall if wall > 0 else None,
    })
    return SimResult(log, metrics)

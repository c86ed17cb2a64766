"""One campaign run, on whichever process executes it: a :class:`~companion.campaign.spec.Run` in, one
row out (a plain dict: the run's identity, its swept values, status, error, wall time, worker and every
metric). Never raises for a run that fails: the failure is the row.

- ``offline``: the simulator ``companion sim`` runs, on the same built configs (bit-identical metrics
  for the same key): the paper's six-channel scheme against a vehicle file, or the thrust-attitude
  controller behind a zoo vehicle's own autopilot (the companion believes the zoo vehicle's spec,
  ``zoo_nominal``; the swept truth flies). A cooperative deadline stops a run past ``timeout_s``.
- ``mavlink``: ``sitl run`` and ``companion fly`` as two processes in lockstep on a free loopback port,
  the resolved configs written as TOML files into a temporary folder; the run is ``ok`` only if the
  companion exits 0 (landed and disarmed) and the SITL's truth agrees. Its row carries the companion's
  metrics (on its telemetry) and ``truth_rmse_position_m``, the same flight scored on the SITL's true
  trajectory (what the offline simulator's ``rmse_position_m`` is).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.campaign.spec import Run, config_table
from companion.config import CompanionConfig
from companion.guidance.trajectory import TrajectoryConfig
from mavlink_bridge.common.configfile import write_table
from mavlink_bridge.common.schema import build
from sitl.physics.airframe import VehicleConfig
from sitl.scenario import ScenarioConfig
from sitl.zoo import ZooVehicle

__all__ = ["execute_run", "run_offline", "run_mavlink", "RunTimeout", "TIMING_METRICS", "identity"]

TIMING_METRICS = frozenset({"wall_time_s", "sim_speed_x"})
"""Metrics that measure the machine, not the flight (excluded from bit-identity checks)."""


class RunTimeout(Exception):
    """A run went past its ``timeout_s``."""


def identity(run: Run) -> dict[str, Any]:
    """The columns that say which run a row is (for a row of a run that never returned, too)."""
    row: dict[str, Any] = {"key": run.key, "runner": run.runner, "controller": run.controller,
                           "vehicle": run.vehicle, "scenario": run.scenario, "seed": run.seed}
    row.update({f"sweep.{k}": v for k, v in run.sweep})
    return row


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def execute_run(run: Run) -> dict[str, Any]:
    """Run ``run`` and return its row (module docstring); a failure or a timeout is a row too."""
    row = identity(run)
    t0 = time.perf_counter()
    status, error, metrics = "ok", None, {}
    try:
        metrics = run_offline(run) if run.runner == "offline" else run_mavlink(run)
        status, error = _judge(run, metrics)
    except RunTimeout as exc:
        status, error = "timeout", str(exc)
    except Exception as exc:  # noqa: BLE001 - a run that raises is recorded, the campaign goes on
        status, error = "failed", f"{type(exc).__name__}: {exc}"
    row.update({"status": status, "error": error, "wall_s": time.perf_counter() - t0, "worker": _worker_name(),
                "metrics_json": json.dumps(metrics, sort_keys=True, default=str)})
    row.update({f"metric.{k}": v for k, v in metrics.items() if isinstance(v, (int, float, str, bool)) or v is None})
    return row


def _judge(run: Run, metrics: dict[str, Any]) -> tuple[str, str | None]:
    """A run's status. A MAVLink run is judged by the SITL's ground truth as well as by the companion:
    a vehicle left armed, a touchdown faster than the companion's own impact speed (``[touchdown]
    impact_speed_m_s``), or an excursion beyond its geofence radius fails the run whatever the
    companion's exit code says."""
    rmse = metrics.get("rmse_position_m")
    if run.runner == "mavlink":
        companion = run.tables.get("companion", {})
        impact = companion.get("touchdown", {}).get("impact_speed_m_s", TRUTH_IMPACT_SPEED_M_S)
        fence = companion.get("geofence", {}).get("radius_m", TRUTH_MAX_DISTANCE_M)
        if metrics.get("truth_armed"):
            return "failed", "the SITL's truth: the vehicle was left armed"
        if (metrics.get("truth_max_touchdown_speed_m_s") or 0.0) > impact:
            return "failed", (f"the SITL's truth: a touchdown at {metrics['truth_max_touchdown_speed_m_s']:.1f} m/s "
                              f"(an impact: > {impact} m/s)")
        if (metrics.get("truth_max_distance_m") or 0.0) > fence:
            return "failed", f"the SITL's truth: {metrics['truth_max_distance_m']:.1f} m from the start"
        if metrics.get("exit_code") != 0:
            return "failed", f"companion exit {metrics.get('exit_code')}: {metrics.get('result', '')}"
    if not isinstance(rmse, (int, float)) or not math.isfinite(rmse):
        return "failed", f"no finite position RMSE ({rmse!r})"
    if metrics.get("nan_events"):
        return "failed", f"{metrics['nan_events']} non-finite controller events"
    return "ok", None


TRUTH_METRICS = ("max_distance_m", "max_altitude_m", "max_tilt_deg", "touchdown_count", "max_touchdown_speed_m_s",
                 "armed", "mode", "on_ground", "realtime_fallback_offboard_s", "realtime_fallback_s",
                 "rotor_saturation_fraction")
"""What a MAVLink run's row keeps of the SITL's ground truth (``sitl run --truth-summary``), as ``truth_*``
(``realtime_fallback_offboard_s``: the time the vehicle flew armed in OFFBOARD with no setpoints driving the
lockstep; ``realtime_fallback_s``: the simulated time run in real time between two setpoints' steps, in any
mode, the preflight and the landing too; a flight with any is not the deterministic one its key names;
``rotor_saturation_fraction``: the
share of its autopilot periods flown armed and off the ground with a rotor clipped, which the companion's own
metric of that name cannot see over MAVLink and leaves empty)."""
TRUTH_IMPACT_SPEED_M_S = 1.2  # without a companion table: its default [touchdown] impact_speed_m_s
TRUTH_MAX_DISTANCE_M = 50.0  # ... and its default geofence radius


def _deadline(timeout_s: float) -> Any:
    end = time.monotonic() + timeout_s

    def check(_frac: float) -> None:
        if time.monotonic() > end:
            raise RunTimeout(f"past its timeout of {timeout_s:g} s")
    return check


def run_offline(run: Run) -> dict[str, Any]:
    """The offline simulator on the run's configs; its metrics (``companion sim``'s metrics.json)."""
    from companion.offline.sim import simulate
    from companion.offline.split import companion_for, simulate_split

    t = run.tables
    companion = build(CompanionConfig, t["companion"])
    scenario = build(ScenarioConfig, t["scenario"])
    reference = build(TrajectoryConfig, t["reference"])
    progress = _deadline(run.timeout_s)
    if run.is_zoo:
        truth, believed = build(ZooVehicle, t["zoo"]), build(ZooVehicle, t["zoo_nominal"])
        flown = companion_for(believed, companion)
        if t.get("identify"):
            flown = _identified(truth, flown)
        res = simulate_split(truth, flown, scenario, reference, progress=progress)
    else:
        res = simulate(build(VehicleConfig, t["vehicle"]), companion.controller, scenario, reference,
                       progress=progress)
    metrics: dict[str, Any] = dict(res.metrics)
    metrics["scenario"] = scenario.name
    return metrics


_IDENTIFIED: dict[str, Any] = {}  # per worker: zoo truth and companion → what the hover found (None: refused)
IDENTIFY_WITH = "bsnn"  # the controller kind that flies the identification hover (default.toml's)


def _identified(truth: ZooVehicle, companion: CompanionConfig) -> CompanionConfig:
    """What the zoo bench does once per vehicle: the identification hover on the calm vehicle (its truth,
    not the run's scenario), then the bandwidths it picks; the defaults kept if it refuses. Cached per
    worker, so every scenario and seed of a vehicle flies the same identified config."""
    from companion.control.identify import IdentificationError
    from companion.offline.split import identify_vehicle, tuned

    # one hover per vehicle whatever the run's controller (the bench's way): flown with the default kind
    hover = dataclasses.replace(companion, controller=companion.controller.with_kind(IDENTIFY_WITH))
    key = json.dumps([config_table(truth), config_table(hover)], sort_keys=True)
    if key not in _IDENTIFIED:
        try:
            _IDENTIFIED[key] = identify_vehicle(truth, hover)
        except IdentificationError:
            _IDENTIFIED[key] = None
        while len(_IDENTIFIED) > 64:
            _IDENTIFIED.pop(next(iter(_IDENTIFIED)))
    found = _IDENTIFIED[key]
    return companion if found is None else tuned(companion, found)


def mavlink_commands(run: Run, tmp: Path, port: int) -> tuple[list[str], list[str]]:
    """The SITL's and the companion's command lines for ``run`` on loopback ``port``, with the configs they
    read written into ``tmp``: the SITL in lockstep at the companion's loop period, its ground truth to
    ``tmp/truth.json``; the companion's report in ``tmp/r``. An ``identify`` run flies ``fly --identify`` and
    starts the scenario's clock one hover late (:func:`~companion.flight.identification.scenario_clock_args`),
    so its events meet the mission when they meet a plain run's."""
    from companion.flight.identification import scenario_clock_args
    from companion.offline.split import companion_for

    t = run.tables
    scenario = dict(t["scenario"], reference=t["reference"])
    write_table(tmp / "scenario.toml", scenario)
    companion = t["companion"]
    if run.is_zoo:  # the companion believes the zoo vehicle's spec: its mass and its thrust map
        from companion.campaign.spec import config_table

        believed = companion_for(build(ZooVehicle, t["zoo_nominal"]), build(CompanionConfig, companion))
        companion = config_table(believed)
        vehicle_args = ["--zoo", str(write_table(tmp / "zoo.toml", t["zoo"]))]
    else:
        vehicle_args = ["--vehicle", str(write_table(tmp / "vehicle.toml", t["vehicle"]))]
    companion = dict(companion, link=dict(companion["link"], lockstep=True))
    write_table(tmp / "companion.toml", companion)
    identify = bool(t.get("identify"))
    sitl_cmd = [sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{port}",
                "--speed", "lockstep", "--lockstep-period", str(1.0 / companion["link"]["loop_rate_hz"]),
                "--log-level", "WARNING", "--duration", str(run.timeout_s + 60.0),
                "--scenario", str(tmp / "scenario.toml"), "--truth-summary", str(tmp / "truth.json"),
                "--truth-log", str(tmp / "truth.npz"),
                *vehicle_args, *scenario_clock_args(identify)]
    fly_cmd = [sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{port}",
               "--config", str(tmp / "companion.toml"), "--mission", run.mission, "--report", str(tmp / "r"),
               "--lockstep", "--quiet", "--no-plots", *(["--identify"] if identify else [])]
    return sitl_cmd, fly_cmd


def run_mavlink(run: Run) -> dict[str, Any]:
    """A SITL process and a companion process in lockstep on a free loopback port
    (:func:`mavlink_commands`); the companion's metrics.json (with its ``exit_code``)."""
    from companion.offline.report import score_on_truth
    from mavlink_bridge.mavlink.wire import free_port

    t = run.tables
    with tempfile.TemporaryDirectory(prefix="campaign-") as tmp_name:
        tmp = Path(tmp_name)
        sitl_cmd, fly_cmd = mavlink_commands(run, tmp, free_port())
        sitl = subprocess.Popen(sitl_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            try:
                fly = subprocess.run(fly_cmd, capture_output=True, text=True, timeout=run.timeout_s)
            except subprocess.TimeoutExpired:
                raise RunTimeout(f"the flight went past its timeout of {run.timeout_s:g} s") from None
        finally:
            sitl.terminate()
            try:
                _, sitl_err = sitl.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                sitl.kill()
                _, sitl_err = sitl.communicate()
        metrics_path = tmp / "r" / "metrics.json"
        if not metrics_path.is_file():
            tail = (fly.stderr or "").strip().splitlines()[-1:] or (sitl_err or b"").decode(errors="replace")[-300:]
            raise RuntimeError(f"the companion exited {fly.returncode} without metrics: {tail}")
        metrics: dict[str, Any] = json.loads(metrics_path.read_text())
        metrics["scenario"] = t["scenario"]["name"]
        truth_path = tmp / "truth.json"
        if not truth_path.is_file():
            raise RuntimeError("the SITL wrote no ground truth (--truth-summary)")
        truth = json.loads(truth_path.read_text())
        metrics.update({f"truth_{k}": truth[k] for k in TRUTH_METRICS})
        metrics.update(score_on_truth(tmp / "r" / "log.npz", tmp / "truth.npz"))
        return metrics

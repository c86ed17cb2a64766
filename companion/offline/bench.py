"""Benchmarks: controllers × scenarios from one run, the BsNN ablation, update cost, simulator speed.

Everything is measured in the same run on the same seeds, sample rates and nominal gains, so every
ratio is against a baseline measured beside it. Timing numbers are medians (this VM deschedules
processes now and then, so maxima mean little).
"""
from __future__ import annotations

import dataclasses
import json
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from companion.config import load_companion
from companion.control import (
    CONTROLLER_KINDS,
    ControllerConfig,
    PaperController,
    ThrustAttitudeController,
    VehicleState,
)
from companion.control.bspline import UniformBSplineBasis
from companion.control.controller import Reference
from companion.control.leso import Leso
from companion.guidance.trajectory import Trajectory
from companion.offline.configs import load_scenario_with_reference, load_vehicle
from companion.offline.sim import simulate
from mavlink_bridge.common.configfile import builtin_config_dir
from mavlink_bridge.common.frames import quat_from_euler

__all__ = ["run_bench", "ablation_configs", "update_cost_us", "identification_fit_ms"]

ABLATION_SCENARIOS = ("helix_disturbed", "mass_mismatch", "turbulence", "step_wind")


def ablation_configs(base: ControllerConfig) -> dict[str, ControllerConfig]:
    """The BsNN variants of the ablation: no leakage, no projection, learning rate ×10, e-gradient rule, and
    learning from the raw error (``learning_filter = "none"``; the six-channel default low-passes it)."""
    b = dataclasses.replace(base, kind="bsnn")
    nb = b.bsnn
    return {
        "bsnn_no_leakage": dataclasses.replace(b, bsnn=dataclasses.replace(nb, leakage_per_s=0.0)),
        "bsnn_no_projection": dataclasses.replace(b, bsnn=dataclasses.replace(nb, projection="none")),
        "bsnn_lr_x10": dataclasses.replace(
            b, bsnn=dataclasses.replace(nb, learning_rate_per_s=10 * nb.learning_rate_per_s)
        ),
        "bsnn_e_gradient": dataclasses.replace(b, bsnn=dataclasses.replace(nb, rule="error_gradient")),
        "bsnn_raw_error": dataclasses.replace(b, bsnn=dataclasses.replace(nb, learning_filter="none")),
    }


def _recorded_flight(base: ControllerConfig, vehicle_path: Path, seconds: float = 8.0,
                     ) -> tuple[list[VehicleState], list[Reference], float]:
    """States and references of a real closed-loop run (helix_disturbed), to replay for timing.

    A constant input would wind the integrators up, saturate the outputs and gate learning off:
    it would time the cheap path. Replaying a flight times what a flight costs.
    """
    scenario, reference = load_scenario_with_reference(builtin_config_dir() / "scenarios" / "helix_disturbed.toml")
    scenario = dataclasses.replace(scenario, duration_s=seconds)
    log = simulate(load_vehicle(vehicle_path), base, scenario, reference).log
    traj = Trajectory(reference)
    # .tolist(): plain floats, as a vehicle's telemetry gives them (numpy scalars are ~10x slower)
    states = [VehicleState(tuple(p), tuple(v), quat_from_euler(*e), tuple(w))
              for p, v, e, w in zip(log["position_ned_m"].tolist(), log["velocity_ned_m_s"].tolist(),
                                    log["euler_rad"].tolist(), log["rates_frd_rad_s"].tolist())]
    refs = [traj.sample(t) for t in log["t_s"].tolist()]
    return states, refs, 1.0 / scenario.controller_rate_hz


def update_cost_us(base: ControllerConfig, vehicle_path: Path, repeat: int = 7) -> dict[str, dict[str, float]]:
    """µs per update, median over ``repeat`` replays of a recorded flight, per kind and form.

    Also the bare arithmetic of one channel (a basis evaluation and an observer step) times the
    number of channels: the floor the controller's overhead is judged against.
    """
    states, refs, dt = _recorded_flight(base, vehicle_path)
    out: dict[str, dict[str, float]] = {}
    for kind in CONTROLLER_KINDS:
        cfg = base.with_kind(kind)
        row = {}
        for form, cls in (("six_channel_us", PaperController), ("thrust_attitude_us", ThrustAttitudeController)):
            samples = []
            for _ in range(repeat):
                ctl = cls(cfg, dt)
                t0 = time.perf_counter()
                for i, (st, rf) in enumerate(zip(states, refs)):
                    ctl.update(i * dt, st, rf, dt)
                samples.append((time.perf_counter() - t0) / len(states) * 1e6)
            row[form] = statistics.median(samples)
        out[kind] = row
    basis = UniformBSplineBasis(base.bsnn.basis_count, base.bsnn.order)
    obs = Leso(1, 15.0, dt)
    obs.reset(0.0)
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for st in states:
            y = st.position_ned_m[0]
            basis.active(y / 0.2 if -0.2 < y < 0.2 else 1.0)
            obs.step(y, 0.1, dt)
        samples.append((time.perf_counter() - t0) / len(states) * 1e6)
    bare = statistics.median(samples)
    out["bare_basis_plus_observer_one_channel"] = {"six_channel_us": 6 * bare, "thrust_attitude_us": 3 * bare}
    return out


def identification_fit_ms(dt_s: float = 0.01, repeat: int = 5) -> float:
    """ms for the fit ``fly --identify`` makes inside one control step when its hover ends
    (:meth:`~companion.flight.identification.IdentificationRun.result` of the in-flight hover), median of
    ``repeat``: the hover's doublets at ``dt_s`` against a vehicle whose roll follows the setpoint through a
    0.1 s lag after 40 ms and whose vertical acceleration follows the thrust through a 50 ms lag after 20 ms
    (hover at 0.5), with 0.2 mrad and 5 mm/s of telemetry noise."""
    from collections import deque

    import numpy as np

    from companion.flight.identification import IdentificationRun

    run = IdentificationRun.in_flight()
    rng = np.random.default_rng(1)
    roll_q, thrust_q = deque([0.0] * 4, maxlen=4), deque([0.5] * 2, maxlen=2)  # 40 and 20 ms at 100 Hz
    roll, thrust_lagged, vz = 0.0, 0.5, 0.0
    for i in range(int(run.segment_s / dt_s)):
        roll_sent, thrust_sent = run.step(i * dt_s, 0.0, 0.5, roll + rng.normal(0.0, 2e-4), vz + rng.normal(0.0, 5e-3))
        roll += (dt_s / 0.1) * (roll_q[0] - roll)
        thrust_lagged += (dt_s / 0.05) * (thrust_q[0] - thrust_lagged)
        vz += (9.81 - 19.62 * thrust_lagged) * dt_s  # NED: down positive; 0.5 holds the weight
        roll_q.append(roll_sent)
        thrust_q.append(thrust_sent)
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run.result(dt_s)
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def _run_one(args: tuple) -> dict:
    name, cfg, scenario_path, vehicle_path = args
    vehicle = load_vehicle(vehicle_path)
    scenario, reference = load_scenario_with_reference(scenario_path)
    res = simulate(vehicle, cfg, scenario, reference)
    return {**res.metrics, "scenario": scenario.name, "variant": name}


def _fmt(x, spec: str = ".3f") -> str:
    if x is None:
        return "—"
    return format(x, spec)


def run_bench(out_dir: str | Path, *, config_path: str | Path | None = None,
              vehicle_path: str | Path | None = None, scenarios: list[Path] | None = None,
              workers: int | None = None) -> str:
    """Run every benchmark, write ``bench.md`` and ``bench.json`` into ``out_dir``; return the text."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = load_companion(config_path).controller
    vehicle_path = vehicle_path or builtin_config_dir() / "vehicles" / "os4_plus.toml"
    scen = scenarios or sorted((builtin_config_dir() / "scenarios").glob("*.toml"))
    cost = update_cost_us(base, Path(vehicle_path))
    fit_ms = identification_fit_ms()
    from companion.flight.identification import IdentificationRun

    hover_s = IdentificationRun.in_flight().segment_s

    jobs = [(kind, base.with_kind(kind), p, vehicle_path) for p in scen for kind in CONTROLLER_KINDS]
    jobs += [(name, cfg, p, vehicle_path) for p in scen if p.stem in ABLATION_SCENARIOS
             for name, cfg in ablation_configs(base).items()]
    workers = workers or min(2, os.cpu_count() or 1)
    wall0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(_run_one, jobs))
    table_wall = time.perf_counter() - wall0
    # the simulator's speed, alone on the machine: the reference case at 1 kHz physics / 250 Hz control,
    # five runs each (one run moves by 5-10 % on this VM), the median reported with the range
    helix = builtin_config_dir() / "scenarios" / "helix_disturbed.toml"
    speeds = {kind: sorted(_run_one((kind, base.with_kind(kind), helix, vehicle_path))["sim_speed_x"]
                           for _ in range(5)) for kind in ("bsnn", "pid")}
    ref_speed, pid_speed = statistics.median(speeds["bsnn"]), statistics.median(speeds["pid"])

    by = {(r["scenario"], r["variant"]): r for r in results}
    lines = [
        "# Benchmark",
        "",
        f"{len(results)} closed-loop runs in {table_wall:.1f} s wall on {workers} workers; "
        "same seeds, rates and nominal gains for every row.",
        "",
        "## Controllers × scenarios (offline simulator, six-channel scheme)",
        "",
        "| scenario | controller | RMSE pos [m] | ÷ pid | max err [m] | RMSE yaw [rad] | settle [s] | ∫u² [N²s] "
        "| rotor sat | ξ̂ RMSE x,y,z [m/s²] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in scen:
        name = p.stem
        pid = by.get((name, "pid"))
        for kind in CONTROLLER_KINDS:
            r = by[(name, kind)]
            ratio = r["rmse_position_m"] / pid["rmse_position_m"] if pid and pid["rmse_position_m"] > 0 else None
            settle = r["settle_time_after_disturbance_s"]
            settled = r["settled_after_disturbance"]
            settle_s = "—" if settle is None else (f"{settle:.2f}" if settled else f">{settle:.1f}")
            xi = r["disturbance_estimate_rmse"]
            xi_s = "—" if kind == "pid" else f"{xi['x']:.2f}, {xi['y']:.2f}, {xi['z']:.2f}"
            lines.append(f"| {name} | {kind} | {_fmt(r['rmse_position_m'], '.4f')} | {_fmt(ratio, '.2f')} | "
                         f"{_fmt(r['max_error_position_m'])} | {_fmt(r['rmse_yaw_rad'], '.4f')} | {settle_s} | "
                         f"{_fmt(r['control_effort_n2s'], '.0f')} | "
                         f"{_fmt(r['rotor_saturation_fraction'], '.3f')} | {xi_s} |")
    lines += ["", "## Ablation of the B-spline networks (RMSE position [m]; ÷ ladrc in brackets)", "",
              "| scenario | ladrc | bsnn | " + " | ".join(ablation_configs(base)) + " |",
              "|---|---|---|" + "---|" * len(ablation_configs(base))]
    for p in scen:
        if p.stem not in ABLATION_SCENARIOS:
            continue
        lad = by[(p.stem, "ladrc")]["rmse_position_m"]
        cells = []
        for v in ("bsnn", *ablation_configs(base)):
            r = by[(p.stem, v)]
            rng = r.get("gain_range_rel", {}).get("x", [1, 1])
            cells.append(
                f"{r['rmse_position_m']:.4f} ({r['rmse_position_m'] / lad:.2f}; k∈[{rng[0]:.2f},{rng[1]:.2f}])"
            )
        lines.append(f"| {p.stem} | {lad:.4f} | " + " | ".join(cells) + " |")
    lines += ["", "k∈[…] is the range of the x channel's gains relative to nominal over the run.", "",
              "## Cost of one controller update (µs, median of 7 replays of an 8 s recorded flight at 250 Hz)", "",
              "| controller | six-channel (offline scheme) | thrust-attitude (MAVLink split) |", "|---|---|---|"]
    for k, us in cost.items():
        lines.append(f"| {k} | {us['six_channel_us']:.1f} | {us['thrust_attitude_us']:.1f} |")
    bare = cost["bare_basis_plus_observer_one_channel"]["six_channel_us"]
    lines += ["", "bsnn six-channel ÷ bare arithmetic (basis + observer ×6): "
              f"{cost['bsnn']['six_channel_us'] / bare:.2f}; "
              f"target ≤ 30 µs: {'met' if cost['bsnn']['six_channel_us'] <= 30 else 'NOT met'}", "",
              "## Cost of the in-flight identification fit (`fly --identify` retunes inside one control step)", "",
              f"- {fit_ms:.1f} ms for the {hover_s:g} s hover's fit at 100 Hz (median of 5), "
              f"{fit_ms / 10.0:.1f} control periods of 10 ms in which the vehicle flies on its last setpoint (a "
              "plain scan of the grid, one least-squares solve per point, took 0.7 s there: "
              "companion/control/identify.py, _grid_search)", "",
              "## Simulator speed (1 kHz physics, 250 Hz control, helix_disturbed, alone on the machine)", "",
              f"- bsnn: {ref_speed:.1f}× real time (median of 5; {speeds['bsnn'][0]:.1f}–{speeds['bsnn'][-1]:.1f}); "
              f"pid: {pid_speed:.1f}× ({speeds['pid'][0]:.1f}–{speeds['pid'][-1]:.1f}); target ≥ 60× for bsnn: "
              f"{'met' if ref_speed >= 60 else 'NOT met'} (38–45× before the rigid body's step was compiled, "
              "sitl/physics/kernel.py)", ""]
    text = "\n".join(lines)
    (out / "bench.md").write_text(text)
    (out / "bench.json").write_text(json.dumps({"runs": results, "update_cost_us": cost,
                                                "identification_fit_ms": fit_ms,
                                                "sim_speed_x": {"bsnn": ref_speed, "pid": pid_speed},
                                                "sim_speed_x_runs": speeds},
                                               indent=1, default=str))
    return text

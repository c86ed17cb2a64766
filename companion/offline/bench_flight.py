"""Flight benchmarks over real MAVLink: loop rate and jitter in real time, lockstep flight speed, and
the controllers × scenarios table flown against the SITL, beside the offline simulator's numbers.

Each flight is ``companion fly`` against ``sitl run`` in subprocesses on free loopback ports (the
product as a user runs it). Two flights at a time on this 2-core machine.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from companion.flight.identification import IdentificationRun, scenario_clock_args
from mavlink_bridge.common.configfile import builtin_config_dir
from mavlink_bridge.mavlink.wire import free_port

__all__ = ["run_flight_bench", "fly_once"]

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = ("helix_calm", "helix_disturbed", "step_wind", "turbulence", "mass_mismatch")
TARGETS_M = {"helix_disturbed": 0.040, "step_wind": 0.020, "turbulence": 0.075, "helix_calm": 0.015}
"""Issue 9's targets for ``bsnn`` over MAVLink (RMSE, m; the wind step also ≤ 0.6× ``pid``)."""
WIND_STEP_RATIO = 0.6


def fly_once(kind: str, scenario: str | None, mission: str = "helix", lockstep: bool = True,
             loop_rate_hz: float = 100.0, identify: bool = False) -> dict:
    """One flight (``identify``: ``fly --identify``); returns its metrics.json (with ``exit_code``) and the
    flight scored on the SITL's truth (:func:`~companion.offline.report.score_on_truth`)."""
    from companion.offline.report import score_on_truth

    port = free_port()
    with tempfile.TemporaryDirectory(prefix="bench-flight-") as tmp_name:  # removed with what the flight wrote
        tmp = Path(tmp_name)
        (tmp / "c.toml").write_text(f"[link]\nloop_rate_hz = {loop_rate_hz}\n")  # an overlay on default.toml
        period = 1.0 / loop_rate_hz
        sitl = [sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{port}", "--log-level",
                "WARNING", "--duration", "600", "--truth-log", str(tmp / "truth.npz")]
        sitl += ["--speed", "lockstep", "--lockstep-period", str(period)] if lockstep else ["--speed", "1"]
        if scenario:
            sitl += ["--scenario", str(builtin_config_dir() / "scenarios" / f"{scenario}.toml"),
                     *scenario_clock_args(identify)]
        proc = subprocess.Popen(sitl, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "companion.cli",
                    "fly",
                    "--connect",
                    f"udpin:127.0.0.1:{port}",
                    "--controller",
                    kind,
                    "--config",
                    str(tmp / "c.toml"),
                    "--mission",
                    str(builtin_config_dir() / "missions" / f"{mission}.toml"),
                    "--report",
                    str(tmp / "r"),
                    "--quiet",
                ]
                + (["--lockstep"] if lockstep else []) + (["--identify"] if identify else []),
                cwd=REPO,
                capture_output=True,
                timeout=600,
            )
            metrics: dict = json.loads((tmp / "r" / "metrics.json").read_text())
        finally:
            proc.terminate()
            proc.wait(10)
        return {**metrics, **score_on_truth(tmp / "r" / "log.npz", tmp / "truth.npz")}  # the SITL wrote it at exit


def _offline_rmse() -> dict:
    from companion.config import load_companion
    from companion.offline.configs import load_scenario_with_reference, load_vehicle
    from companion.offline.sim import simulate

    base = load_companion(builtin_config_dir() / "companion" / "default.toml").controller
    vehicle = load_vehicle(builtin_config_dir() / "vehicles" / "os4_plus.toml")
    out = {}
    for name in SCENARIOS:
        scenario, ref = load_scenario_with_reference(builtin_config_dir() / "scenarios" / f"{name}.toml")
        for kind in ("pid", "ladrc", "bsnn"):
            out[(name, kind)] = simulate(vehicle, base.with_kind(kind), scenario, ref).metrics["rmse_position_m"]
    return out


ROW_HEAD = "| scenario | controller | exit | RMSE [m] | ÷ pid | on the truth [m] | ÷ pid | max err [m] |"
"""The first columns of a flights table (:func:`_rows`): the RMSE on the companion's telemetry, then on the
SITL's truth (``sitl run --truth-log``)."""


def _rows(flights: dict, last: Callable[[str, str, dict], str]) -> list[str]:
    """A table's rows: scenario, controller, exit, RMSE and ÷ pid on the telemetry and on the truth, max
    error, then ``last(scenario, kind, metrics)``."""
    def value_and_ratio(m: dict, pid: dict, key: str) -> str:
        r, p = m.get(key), pid.get(key)
        return f"{'—' if r is None else f'{r:.4f}'} | {f'{r / p:.2f}' if r is not None and p else '—'}"

    rows = []
    for s in SCENARIOS:
        pid = flights[("pid", s)]
        for k in ("pid", "ladrc", "bsnn"):
            m = flights[(k, s)]
            rows.append(f"| {s} | {k} | {m['exit_code']} | {value_and_ratio(m, pid, 'rmse_position_m')} | "
                        f"{value_and_ratio(m, pid, 'truth_rmse_position_m')} | "
                        f"{m.get('max_error_position_m', float('nan')):.3f} | {last(s, k, m)} |")
    return rows


def run_flight_bench(out_dir: str | Path = "out/bench") -> str:
    jobs = [(k, s) for s in SCENARIOS for k in ("pid", "ladrc", "bsnn")]
    with ThreadPoolExecutor(2) as ex:
        flights = dict(zip(jobs, ex.map(lambda j: fly_once(*j), jobs)))
        identified = dict(zip(jobs, ex.map(lambda j: fly_once(j[0], j[1], identify=True), jobs)))
        realtime = dict(zip((100.0, 250.0), ex.map(lambda r: fly_once("bsnn", None, "hover", False, r),
                                                   (100.0, 250.0))))
    offline = _offline_rmse()
    lines = [
        "# Flights over MAVLink",
        "",
        "## Controllers × scenarios: the helix mission flown over MAVLink (lockstep, 100 Hz, the SITL's",
        "PX4-style attitude loop) beside the offline six-channel simulator on the same scenario",
        "",
        "The RMSE over MAVLink on the companion's telemetry (what it flies on, noise included), and the same",
        "flight on the SITL's truth (`sitl run --truth-log`, at each step's `time_boot_ms`).",
        "",
        f"{ROW_HEAD} offline RMSE [m] | lockstep speed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += _rows(flights, lambda s, k, m: f"{offline[(s, k)]:.4f} | {m.get('sim_speed_x') or 0:.1f}×")
    hover_s = IdentificationRun.in_flight().segment_s
    lines += ["", "The offline column flies the paper's full scheme with its own fast torque loop and the",
              "default config; over MAVLink the vehicle's slower attitude loop sits inside the position loop",
              "(configs/companion/default.toml), and the mission includes the scenario-independent take-off.",
              "", "## After the identification hover in the flight (`fly --identify`)", "",
              f"The same flights with the {hover_s:g} s identification hover after take-off and the controller "
              "retuned in",
              f"the air. The SITL starts the scenario's clock {hover_s:g} s late (`sitl run --scenario-start-s`), so "
              "every",
              "event meets the mission when it meets the table above's: paired with it, but for turbulence, whose",
              "draws run through the hover.", "",
              f"{ROW_HEAD} identified |",
              "|---|---|---|---|---|---|---|---|---|"]
    lines += _rows(identified, lambda s, k, m: "yes" if m.get("identified") else
                   f"refused: {m.get('identification_error')}")
    lines += ["", "## bsnn against issue 9's targets over MAVLink", "",
              "On the companion's RMSE, as the issue measured it (the truth's in brackets).", "",
              "| scenario | target [m] | defaults | after `fly --identify` |", "|---|---|---|---|"]
    for s, target in TARGETS_M.items():
        cells = []
        for table in (flights, identified):
            r, pid = table[("bsnn", s)].get("rmse_position_m"), table[("pid", s)].get("rmse_position_m")
            met = r is not None and r <= target and (s != "step_wind" or bool(pid and r <= WIND_STEP_RATIO * pid))
            ratio = f", {r / pid:.2f}× pid" if s == "step_wind" and r is not None and pid else ""
            truth = table[("bsnn", s)].get("truth_rmse_position_m")
            on_truth = f" ({truth:.4f})" if truth is not None else ""
            cells.append(f"{r if r is None else f'{r:.4f}'}{ratio} {'✓' if met else '✗'}{on_truth}")
        extra = f" and ≤ {WIND_STEP_RATIO}× pid" if s == "step_wind" else ""
        lines.append(f"| {s} | {target}{extra} | {cells[0]} | {cells[1]} |")
    lines += ["",
              "", "## Real-time loop (bsnn, hover mission, SITL at 1×)", "",
              "| loop rate | achieved [Hz] | wall period p50 [ms] | p99 [ms] | vehicle dt p50 / p99 [ms] | exit |",
              "|---|---|---|---|---|---|"]
    for rate, m in realtime.items():
        lines.append(f"| {rate:.0f} Hz | {m.get('achieved_loop_rate_hz') or 0:.1f} | "
                     f"{1000 * (m.get('loop_period_wall_p50_s') or 0):.2f} | "
                     f"{1000 * (m.get('loop_period_wall_p99_s') or 0):.2f} | "
                     f"{1000 * m['dt_p50_s']:.1f} / {1000 * m['dt_p99_s']:.1f} | {m['exit_code']} |")
    speeds = [m.get("sim_speed_x") or 0 for m in flights.values()]
    lines += ["", f"Lockstep flight speed (whole flight incl. preflight, two flights at once on 2 cores): "
              f"median {sorted(speeds)[len(speeds) // 2]:.1f}× real time.", ""]
    text = "\n".join(lines)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "flights.md").write_text(text)
    (out / "flights.json").write_text(json.dumps({**{f"{k}/{s}": m for (k, s), m in flights.items()},
                                                  **{f"{k}/{s}/identified": m for (k, s), m in identified.items()}},
                                                 indent=1))
    return text

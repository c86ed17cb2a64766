"""Campaigns on real Dask, on loopback: a LocalCluster of two worker processes, a `dask scheduler` and a
`dask worker` started as processes, a worker killed mid-campaign, an interrupted campaign resumed, a
failing run, SITL flights, and a scheduler nobody answers."""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.campaign.engine import run_campaign
from companion.campaign.runner import TIMING_METRICS
from companion.campaign.spec import load_spec
from companion.campaign.store import read_rows
from mavlink_bridge.mavlink.wire import free_port

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "configs" / "campaigns" / "smoke.toml"  # 2 controllers × 2 sweeps × 3 seeds, 8 s flights


def _metrics(row: dict) -> dict:
    return {k: v for k, v in json.loads(row["metrics_json"]).items() if k not in TIMING_METRICS}


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    res = run_campaign(load_spec(SMOKE), out, workers=2, progress=False)
    return out, res


def test_a_local_cluster_runs_every_key_once_and_matches_companion_sim(local_campaign, tmp_path):
    out, res = local_campaign
    rows = read_rows(out)
    assert res.total == 12 and res.ok == 12 and res.failed == 0 and res.workers == 2
    assert sorted(r["key"] for r in rows) == sorted(r.key for r in load_spec(SMOKE).runs())
    assert all(r["status"] == "ok" and 0.0 < r["metric.rmse_position_m"] < 0.2 for r in rows)
    assert all(r["worker"].startswith("tcp://127.0.0.1:") for r in rows)
    # two runs reproduced by the plain command line, from files written by hand: bit-identical metrics
    scenario_text = (REPO / "configs" / "scenarios" / "turbulence.toml").read_text()
    for row in (rows[0], rows[-1]):
        omega = row["sweep.controller.position_xy.omega_o_rad_s"]
        (tmp_path / "c.toml").write_text(f"[controller.position_xy]\nomega_o_rad_s = {omega!r}\n")
        (tmp_path / "s.toml").write_text(scenario_text.replace("duration_s = 40.0", "duration_s = 8.0")
                                         .replace("seed = 11", f"seed = {row['seed']}"))
        rep = tmp_path / f"r-{row['key']}"
        subprocess.run([sys.executable, "-m", "companion.cli", "sim", "--scenario", str(tmp_path / "s.toml"),
                        "--config", str(tmp_path / "c.toml"), "--controller", row["controller"], "--report",
                        str(rep), "--quiet"], check=True, capture_output=True, timeout=120, cwd=REPO)
        plain = json.loads((rep / "metrics.json").read_text())
        assert {k: v for k, v in plain.items() if k not in TIMING_METRICS} == _metrics(row)


def test_a_remote_scheduler_and_worker_give_bit_identical_metrics(local_campaign, tmp_path):
    local_out, _ = local_campaign
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                              "--port", str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--host", "127.0.0.1",
                               "--nthreads", "1", "--nworkers", "1", "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, cwd=REPO)
    try:
        out = tmp_path / "remote"
        res = subprocess.run([sys.executable, "-m", "companion.cli", "campaign", str(SMOKE), "--out", str(out),
                              "--scheduler", addr, "--connect-timeout", "60", "--quiet"],
                             capture_output=True, text=True, timeout=300, cwd=REPO)
        assert res.returncode == 0, res.stderr
        assert "12 ok, 0 failed" in res.stdout
    finally:
        for p in (worker, sched):
            p.terminate()
            p.wait(20)
    remote = {r["key"]: r for r in read_rows(out)}
    local = {r["key"]: r for r in read_rows(local_out)}
    assert remote.keys() == local.keys()
    assert all(_metrics(remote[k]) == _metrics(local[k]) for k in local)
    assert {r["worker"] for r in remote.values()} != {r["worker"] for r in local.values()}


def test_a_killed_worker_loses_nothing_and_counts_nothing_twice(tmp_path):
    killed: list[int] = []

    def kill_one(row, client):
        if not killed:
            pids = client.run(os.getpid)  # {worker address: pid}
            victim = next(iter(pids.values()))
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    res = run_campaign(load_spec(SMOKE), tmp_path, workers=2, progress=False, on_row=kill_one, window=12)
    rows = read_rows(tmp_path)
    keys = [r["key"] for r in rows]
    assert killed and res.total == 12
    assert len(keys) == len(set(keys)) == 12
    assert sorted(keys) == sorted(r.key for r in load_spec(SMOKE).runs())
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows if r["status"] != "ok"]


def test_an_interrupted_campaign_resumes_with_only_the_missing_keys(tmp_path):
    def stop_after_five(row, client, seen=[]):  # noqa: B006 - a counter across calls
        seen.append(row["key"])
        if len(seen) == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(load_spec(SMOKE), tmp_path, workers=2, progress=False, on_row=stop_after_five)
    first = {r["key"] for r in read_rows(tmp_path)}
    assert len(first) == 5  # what finished was stored before the interrupt went on
    res = run_campaign(load_spec(SMOKE), tmp_path, workers=2, progress=False)
    assert res.skipped == 5 and res.ok == 7
    keys = [r["key"] for r in read_rows(tmp_path)]
    assert len(keys) == len(set(keys)) == 12 and first <= set(keys)


def test_a_run_that_raises_is_recorded_and_the_others_complete(tmp_path):
    spec = load_spec(SMOKE)
    runs = spec.runs()[:4]
    broken = dataclasses.replace(runs[1], tables={**runs[1].tables, "vehicle": {"mass_kg": "heavy"}})
    res = run_campaign(spec, tmp_path, workers=2, progress=False, runs=[runs[0], broken, *runs[2:]])
    rows = {r["key"]: r for r in read_rows(tmp_path)}
    assert res.ok == 3 and res.failed == 1
    assert rows[broken.key]["status"] == "failed" and "mass_kg" in rows[broken.key]["error"]
    assert all(rows[r.key]["status"] == "ok" for r in (runs[0], *runs[2:]))


def test_a_run_past_its_timeout_is_recorded_as_such_and_retried_on_request(tmp_path):
    spec = dataclasses.replace(load_spec(SMOKE), timeout_s=0.05)
    res = run_campaign(spec, tmp_path, workers=1, progress=False, runs=spec.runs()[:2])
    rows = read_rows(tmp_path)
    assert res.failed == 2 and {r["status"] for r in rows} == {"timeout"}
    assert all("timeout of 0.05 s" in r["error"] for r in rows)
    again = run_campaign(spec, tmp_path, workers=1, progress=False, runs=spec.runs()[:2])
    assert again.skipped == 2 and again.ok == again.failed == 0  # a rerun skips failures by default
    # --retry-failed with a timeout that fits: both run again, and the successes supersede the failures
    fixed = load_spec(SMOKE)
    retried = run_campaign(fixed, tmp_path, workers=1, progress=False, runs=fixed.runs()[:2], retry_failed=True)
    assert retried.skipped == 0 and retried.ok == 2
    rows = read_rows(tmp_path)
    assert len(rows) == 2 and {r["status"] for r in rows} == {"ok"}
    assert run_campaign(fixed, tmp_path, workers=1, progress=False, runs=fixed.runs()[:2],
                        retry_failed=True).skipped == 2  # nothing left to retry


def test_mavlink_runs_fly_land_and_disarm_in_one_campaign(tmp_path):
    spec_path = tmp_path / "flights.toml"
    spec_path.write_text('name = "flights"\nrunners = ["mavlink", "offline"]\ncontrollers = ["pid", "bsnn"]\n'
                         'scenarios = ["hover_calm"]\nmission = "hover"\nseeds = [1]\ntimeout_s = 240.0\n')
    res = run_campaign(load_spec(spec_path), tmp_path / "out", workers=2, progress=False)
    rows = read_rows(tmp_path / "out")
    flights = [r for r in rows if r["runner"] == "mavlink"]
    assert res.total == 4 and res.ok == 4, [r["error"] for r in rows]
    assert len(flights) == 2
    for r in flights:
        assert r["metric.exit_code"] == 0.0  # landed and disarmed: the companion's exit 0
        assert 0.0 < r["metric.rmse_position_m"] < 0.1
        # and so says the SITL's ground truth: on the ground, disarmed, one soft touchdown, never far
        assert r["metric.truth_on_ground"] and not r["metric.truth_armed"]
        assert r["metric.truth_touchdown_count"] == 1 and 0.2 < r["metric.truth_max_touchdown_speed_m_s"] < 1.0
        assert r["metric.truth_max_altitude_m"] > 1.0 and r["metric.truth_max_distance_m"] < 0.2
        # the flight scored on the SITL's true trajectory: hover_calm has no sensor noise, so the truth at each
        # step's time_boot_ms is what the telemetry said (float32 on the wire), and the two RMSEs agree
        assert r["metric.telemetry_error_rms_m"] < 1e-5
        assert r["metric.truth_realtime_fallback_offboard_s"] == 0.0  # every step driven by a setpoint: lockstep held
        assert r["metric.truth_realtime_fallback_s"] == 0.0  # ... in every mode, the run-out after the last not counted
        assert r["metric.truth_rotor_saturation_fraction"] < 0.01  # the SITL's mixer, the 1 % (0.2 % here)
        assert r["metric.rotor_saturation_fraction"] is None  # which the companion cannot see over MAVLink
        assert r["metric.truth_rmse_position_m"] == pytest.approx(r["metric.rmse_position_m"], abs=1e-5)
    from companion.campaign.report import write_campaign_report

    text = write_campaign_report(tmp_path / "out", plots=False)
    assert "| pid | mavlink |" in text and "| bsnn | mavlink |" in text
    truth = write_campaign_report(tmp_path / "out", plots=False, metric="truth_rmse_position_m")
    assert "Scored by `truth_rmse_position_m`" in truth
    assert "| pid | offline | os4_plus | hover_calm | 1 | 0 |" in truth  # offline: its own RMSE is on the truth
    with pytest.raises(ValueError, match="no run has the metric 'rmse_m'"):
        write_campaign_report(tmp_path / "out", plots=False, metric="rmse_m")


def test_a_scheduler_nobody_answers_is_a_clear_error_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "companion.cli", "campaign", str(SMOKE), "--out", str(out),
                          "--scheduler", f"tcp://127.0.0.1:{free_port()}", "--connect-timeout", "3"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 4, res.stderr
    assert "no Dask scheduler answered" in res.stderr and "Traceback" not in res.stderr
    assert time.monotonic() - t0 < 60
    assert not out.exists()

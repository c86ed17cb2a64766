"""The campaign runner's own costs, measured: throughput from 1 to 2 local workers, the runner's overhead
over the bare simulations, and what a 10,000-run campaign costs.

The same 24 offline runs (bsnn and ladrc, turbulence, 12 seeds, 8 s flights at 1 kHz physics and
250 Hz control) are flown three ways in one process tree: bare (``execute_run`` in a loop, in this
process), through a ``LocalCluster`` of 1 worker, then of 2; each way twice, interleaved, and the
faster of the two counts. The runner's overhead is the 1-worker
campaign's wall time (from the first submission to the last row stored) over the bare loop's; the
cluster's start is reported on its own. The metrics must be bit-identical across the three.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.campaign.engine import run_campaign
from companion.campaign.runner import TIMING_METRICS, execute_run
from companion.campaign.spec import load_spec
from companion.campaign.store import read_rows

__all__ = ["run_campaign_bench"]

SPEC = """name = "bench"
controllers = ["ladrc", "bsnn"]
vehicles = ["os4_plus"]
scenarios = ["turbulence"]
seeds = { start = 1, count = 12 }

[[sweep]]
key = "scenario.duration_s"
values = [8.0]
"""


def _metrics(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in json.loads(row["metrics_json"]).items() if k not in TIMING_METRICS}


def run_campaign_bench(out_dir: str | Path = "out/bench") -> str:
    """Measure (module docstring); write ``campaign.md`` and ``campaign.json`` into ``out_dir``. The campaigns'
    folders live in a temporary directory, removed at the end."""
    with tempfile.TemporaryDirectory(prefix="campaign-bench-") as tmp_name:
        return _measure(Path(tmp_name), Path(out_dir))


def _measure(tmp: Path, out: Path) -> str:
    (tmp / "bench.toml").write_text(SPEC)
    spec = load_spec(tmp / "bench.toml")
    runs = spec.runs()
    # each way twice, interleaved, and the faster of the two counts: on this VM one measurement moves by
    # 5-10 % from one minute to the next, and the first bare loop pays this process's warm-up
    bare: list[dict[str, Any]] = []
    bare_s = math.inf
    results: dict[int, tuple[Any, float]] = {}
    best_dir: dict[int, Path] = {}
    for rep in range(2):
        t0 = time.perf_counter()
        rows = [execute_run(r) for r in runs]
        if time.perf_counter() - t0 < bare_s:
            bare, bare_s = rows, time.perf_counter() - t0
        for n in (1, 2):
            t0 = time.perf_counter()
            res = run_campaign(spec, tmp / f"w{n}-{rep}", workers=n, progress=False)
            if n not in results or res.run_wall_s < results[n][0].run_wall_s:
                results[n] = (res, time.perf_counter() - t0)
                best_dir[n] = tmp / f"w{n}-{rep}"
    sim_s = sum(float(r["wall_s"]) for r in bare)
    identical = all({r["key"]: _metrics(r) for r in read_rows(tmp / f"w{n}-{rep}")}
                    == {r["key"]: _metrics(r) for r in bare} for n in (1, 2) for rep in range(2))
    one, two = results[1][0], results[2][0]
    overhead = one.run_wall_s / bare_s - 1.0
    # the overhead split: the runs' own time inside the worker against the bare loop's, and the rest
    inside_s = sum(float(r["wall_s"]) for r in read_rows(best_dir[1]))
    in_worker, runner_own = inside_s / sim_s - 1.0, one.run_wall_s / inside_s - 1.0
    scaling = one.run_wall_s / two.run_wall_s
    per_run_s = two.run_wall_s / len(runs) * 2  # worker-seconds per 8 s run at 2 workers
    speed = 8.0 / (sim_s / len(runs))
    flight_40s_worker_s = 40.0 / speed * (1.0 + max(overhead, 0.0))
    lines = ["# Campaign runner", "",
             f"{len(runs)} offline runs (ladrc, bsnn; turbulence; 8 s flights; 1 kHz physics, 250 Hz control), "
             "the same runs three ways.", "",
             "| how | wall [s] | runs/s | vs bare |", "|---|---|---|---|",
             f"| bare loop, this process | {bare_s:.2f} | {len(runs) / bare_s:.2f} | 1.00 |"]
    for n in (1, 2):
        res, total = results[n]
        lines.append(f"| LocalCluster, {n} worker{'s' if n > 1 else ''} (runs only; with cluster start "
                     f"{total:.1f} s) | {res.run_wall_s:.2f} | {len(runs) / res.run_wall_s:.2f} | "
                     f"{bare_s / res.run_wall_s:.2f} |")
    lines += ["",
              f"- Throughput from 1 to 2 workers: **{scaling:.2f}×** (target ≥ 1.8: "
              f"{'met' if scaling >= 1.8 else 'NOT met'}).",
              f"- Runner overhead at 1 worker over the bare simulations: **{100 * overhead:+.1f} %** "
              f"(target ≤ 5 %: {'met' if overhead <= 0.05 else 'NOT met'}); the cluster's start and stop, "
              f"{results[1][1] - one.run_wall_s:.1f} s, is paid once per campaign. Of it: the runs themselves, "
              f"timed inside the worker process, {100 * in_worker:+.1f} % against the same runs in the bare "
              f"loop; the runner's own work (scheduling, transfer, the store) {100 * runner_own:+.1f} %.",
              f"- Metrics bit-identical across the bare loop and both clusters: **{'yes' if identical else 'NO'}**.",
              f"- Per run in a campaign: {per_run_s:.2f} worker-s for an 8 s flight ({speed:.0f}× real time "
              "inside the simulator).",
              f"- A 10,000-run campaign of 40 s flights: about {flight_40s_worker_s * 10_000 / 3600:.1f} "
              f"worker-hours ({flight_40s_worker_s:.2f} worker-s a run), i.e. "
              f"{flight_40s_worker_s * 10_000 / 3600 / 2:.1f} h on this 2-core machine.", ""]
    text = "\n".join(lines)
    out.mkdir(parents=True, exist_ok=True)
    (out / "campaign.md").write_text(text)
    (out / "campaign.json").write_text(json.dumps({
        "runs": len(runs), "bare_s": bare_s, "sim_s": sim_s,
        "workers": {n: {"run_wall_s": r.run_wall_s, "total_s": t} for n, (r, t) in results.items()},
        "scaling_1_to_2": scaling, "overhead_1_worker": overhead, "overhead_runs_in_worker": in_worker,
        "overhead_runner_own": runner_own, "bit_identical": identical,
        "worker_hours_10k_40s": flight_40s_worker_s * 10_000 / 3600}, indent=1) + "\n")
    if not identical:
        raise RuntimeError("campaign metrics differ from the bare runs: see campaign.md")
    return text

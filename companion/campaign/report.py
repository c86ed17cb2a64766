"""``companion campaign report DIR``: statistics a reviewer can check, and plots.

From the dataset of :mod:`companion.campaign.store`:

- per group (runner × controller × vehicle × scenario × swept values): runs, failures, and the median,
  90th percentile and worst position RMSE of the runs that succeeded (:func:`group_stats`);
- paired comparisons between controllers on the same seeds of the same cell (:func:`paired`): the mean
  of the per-seed RMSE ratios with its bootstrap 95 % interval (resampling seeds; seeded, so the
  interval is reproducible), and over the whole campaign the median per-run ratio with its interval;
- plots: a box plot of RMSE per scenario (controllers side by side, per vehicle), RMSE against each
  swept parameter per controller (median and the 10-90 % band), and a heat map of the median RMSE per
  controller for a two-parameter sweep;
- the MAVLink runs that left lockstep (flew armed in OFFBOARD in real time: they do not repeat);
- ``summary.md`` with the tables, and ``summary.json`` with the same numbers.
"""
from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.campaign.engine import CAMPAIGN_FILE
from companion.campaign.stats import median_ci, paired_ratio_ci, summary
from companion.campaign.store import read_rows

__all__ = ["write_campaign_report", "group_stats", "paired", "score", "METRIC", "TRUTH_METRIC", "CELL"]

METRIC = "rmse_position_m"
"""What the report scores by default: the position RMSE of each run's own metrics.json (offline, on the
simulator's truth; over MAVLink, on the companion's telemetry, its noise included)."""
TRUTH_METRIC = "truth_rmse_position_m"
"""Every run on the truth: a MAVLink run's flight on the SITL's true trajectory (the runner's
``truth_rmse_position_m``), an offline run's ``rmse_position_m`` (which is on the truth already)."""
FALLBACK_METRIC = "truth_realtime_fallback_offboard_s"
"""A MAVLink run's time (s) flown armed in OFFBOARD in real time, lockstep lost (``sitl run --truth-summary``)."""
CELL = ("runner", "vehicle", "scenario")
"""With the swept values, what a controller comparison holds fixed (and the seed pairs the runs)."""


_METRIC_TEXT = {
    METRIC: "the position RMSE, m, each run measured: offline on the simulator's truth, over MAVLink on the "
            "companion's telemetry, its noise included; `--metric truth_rmse_position_m` scores those on the truth",
    TRUTH_METRIC: "the position RMSE, m, on the truth: over MAVLink the SITL's true trajectory at each control step's "
                  "time, offline the simulator's",
}


def _sweep_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    return sorted({k for r in rows for k in r if k.startswith("sweep.")})


def _cell(row: dict[str, Any], sweeps: Sequence[str]) -> tuple[Any, ...]:
    return tuple(row.get(k) for k in CELL) + tuple(row.get(k) for k in sweeps)


def _order(v: Any) -> tuple[int, float, str]:
    """Numbers in numeric order, then anything else by its text."""
    return (0, float(v), "") if isinstance(v, (int, float)) else (1, 0.0, str(v))


def score(row: dict[str, Any], metric: str = METRIC) -> Any:
    """The value ``row`` is scored by: its ``metric.<metric>`` column (:data:`TRUTH_METRIC` of an offline
    run: its ``rmse_position_m``)."""
    if metric == TRUTH_METRIC and row.get("runner") == "offline":
        metric = "rmse_position_m"
    return row.get(f"metric.{metric}")


def _ok(row: dict[str, Any], metric: str) -> bool:
    v = score(row, metric)
    return row.get("status") == "ok" and isinstance(v, (int, float)) and math.isfinite(v)


def group_stats(rows: Sequence[dict[str, Any]], metric: str = METRIC) -> list[dict[str, Any]]:
    """One entry per controller × cell: ``runs``, ``failed`` (failed, or with no finite ``metric``),
    ``median``, ``p90``, ``worst`` (of :func:`score`; None when no run succeeded)."""
    sweeps = _sweep_columns(rows)
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["controller"], *_cell(r, sweeps))].append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple(str(x) for x in k)):
        members = groups[key]
        values = [float(score(r, metric)) for r in members if _ok(r, metric)]
        med, p90, worst = summary(values) if values else (None, None, None)
        entry: dict[str, Any] = {"controller": key[0], **dict(zip(CELL, key[1:1 + len(CELL)])),
                                 **dict(zip(sweeps, key[1 + len(CELL):])), "runs": len(members),
                                 "failed": len(members) - len(values), "median": med, "p90": p90, "worst": worst}
        out.append(entry)
    return out


def paired(rows: Sequence[dict[str, Any]], a: str, b: str, seed: int = 2026, metric: str = METRIC) -> dict[str, Any]:
    """``a`` against ``b`` on the same seeds: per cell the mean per-seed ratio RMSE_a/RMSE_b with its
    bootstrap 95 % interval, and over every pair of the campaign the median ratio with its interval.
    Only seeds where both succeeded pair up (and where ``b``'s RMSE is not exactly 0: a calm run that
    starts on its reference)."""
    rng = np.random.default_rng(seed)
    sweeps = _sweep_columns(rows)
    by: dict[tuple[Any, ...], dict[str, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        if _ok(r, metric) and r["controller"] in (a, b):
            by[_cell(r, sweeps)][r["controller"]][r["seed"]] = float(score(r, metric))
    cells = []
    every: list[float] = []
    for cell in sorted(by, key=lambda c: tuple(str(x) for x in c)):
        ea, eb = by[cell][a], by[cell][b]
        seeds = sorted(s for s in set(ea) & set(eb) if eb[s] > 0.0)  # a ratio to an exact 0 is undefined
        if not seeds:
            continue
        xa, xb = [ea[s] for s in seeds], [eb[s] for s in seeds]
        mean, lo, hi = paired_ratio_ci(xa, xb, rng)
        every += [x / y for x, y in zip(xa, xb)]
        cells.append({**dict(zip(CELL, cell)), **dict(zip(sweeps, cell[len(CELL):])), "pairs": len(seeds),
                      "ratio_mean": mean, "ci_low": lo, "ci_high": hi})
    overall = median_ci(every, rng) if every else None
    return {"a": a, "b": b, "seed": seed, "cells": cells, "pairs": len(every),
            "median_ratio": overall[0] if overall else None, "median_ci": list(overall[1:]) if overall else None}


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.{digits}g}" if abs(x) < 1e-3 or abs(x) >= 1e4 else f"{x:.{digits}f}"
    return str(x)


def _val(x: Any) -> str:
    """A swept value or a cell's name as the spec wrote it (``10``, not ``10.0000``)."""
    return f"{x:g}" if isinstance(x, float) else ("—" if x is None else str(x))


def _plots(rows: Sequence[dict[str, Any]], out: Path, controllers: Sequence[str], metric: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files: list[str] = []
    good = [r for r in rows if _ok(r, metric)]
    sweeps = [k for k in _sweep_columns(good) if len({r.get(k) for r in good}) > 1]
    for scen in sorted({r["scenario"] for r in good}):
        sub = [r for r in good if r["scenario"] == scen]
        vehicles = sorted({r["vehicle"] for r in sub})
        data, labels = [], []
        for v in vehicles:
            for c in controllers:
                x = [score(r, metric) for r in sub if r["vehicle"] == v and r["controller"] == c]
                if x:
                    data.append(x)
                    labels.append(f"{c}\n{v}" if len(vehicles) > 1 else c)
        fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(data) + 2), 4))
        ax.boxplot(data, tick_labels=labels)
        ax.set_ylabel("position RMSE [m]")
        ax.set_title(f"{scen}: RMSE per run (all seeds and swept values)")
        ax.grid(alpha=0.3)
        name = f"box_{scen}.png"
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    for key in sweeps:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for c in controllers:
            xs = sorted({r[key] for r in good if r["controller"] == c}, key=_order)
            if not xs:
                continue
            per = [[score(r, metric) for r in good if r["controller"] == c and r[key] == x] for x in xs]
            med = [float(np.median(p)) for p in per]
            ax.plot(xs, med, marker="o", label=c)
            ax.fill_between(xs, [float(np.percentile(p, 10)) for p in per], [float(np.percentile(p, 90)) for p in per],
                            alpha=0.15)
        ax.set_xlabel(key.removeprefix("sweep."))
        ax.set_ylabel("position RMSE [m]: median, 10-90 %")
        ax.set_title("RMSE against the swept value (over the other axes)")
        ax.grid(alpha=0.3)
        ax.legend()
        name = f"sweep_{key.removeprefix('sweep.').replace('.', '_')}.png"
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    if len(sweeps) >= 2:
        kx, ky = sweeps[0], sweeps[1]
        xs = sorted({r[kx] for r in good}, key=_order)
        ys = sorted({r[ky] for r in good}, key=_order)
        fig, axes = plt.subplots(1, len(controllers), figsize=(4.2 * len(controllers), 3.8), squeeze=False)
        for ax, c in zip(axes[0], controllers):
            grid = np.full((len(ys), len(xs)), np.nan)
            for i, y in enumerate(ys):
                for j, x in enumerate(xs):
                    v = [score(r, metric) for r in good if r["controller"] == c and r[kx] == x and r[ky] == y]
                    if v:
                        grid[i, j] = float(np.median(v))
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xs)), [_val(x) for x in xs])
            ax.set_yticks(range(len(ys)), [_val(y) for y in ys])
            ax.set_xlabel(kx.removeprefix("sweep."))
            ax.set_ylabel(ky.removeprefix("sweep."))
            ax.set_title(f"{c}: median RMSE [m]")
            fig.colorbar(im, ax=ax)
        fig.tight_layout()
        fig.savefig(out / "heatmap.png", dpi=110)
        plt.close(fig)
        files.append("heatmap.png")
    return files


def write_campaign_report(out_dir: str | Path, seed: int = 2026, plots: bool = True, metric: str = METRIC) -> str:
    """Write ``summary.md``, ``summary.json`` and the plots into ``out_dir/report``, scoring each run by
    ``metric`` (:func:`score`); returns the markdown. ValueError when there are no rows, or no row has
    ``metric``."""
    out_dir = Path(out_dir)
    rows = read_rows(out_dir)
    if not rows:
        raise ValueError(f"{out_dir}: no campaign results (runs/part-*.parquet) to report on")
    if not any(isinstance(score(r, metric), (int, float)) for r in rows):
        have = sorted({k.removeprefix("metric.") for r in rows for k, v in r.items()
                       if k.startswith("metric.") and isinstance(v, (int, float)) and not isinstance(v, bool)})
        raise ValueError(f"no run has the metric {metric!r}; these runs have: {', '.join(have)}")
    meta_path = out_dir / CAMPAIGN_FILE
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    present = {r["controller"] for r in rows}
    controllers = [c for c in meta.get("controllers", []) if c in present] + sorted(
        present - set(meta.get("controllers", [])))
    report = out_dir / "report"
    report.mkdir(parents=True, exist_ok=True)
    groups = group_stats(rows, metric)
    sweeps = _sweep_columns(rows)
    comparisons = [paired(rows, a, b, seed, metric) for i, b in enumerate(controllers) for a in controllers[i + 1:]]
    n_failed = sum(1 for r in rows if r.get("status") != "ok")
    lines = [f"# Campaign {meta.get('name', out_dir.name)}", "", meta.get("description", ""), "",
             f"{len(rows)} runs ({n_failed} failed or timed out), {len({r['seed'] for r in rows})} seeds. "
             f"Scored by `{metric}` ({_METRIC_TEXT.get(metric, 'a metric of metrics.json')}), over the runs "
             "that succeeded; failures are counted, never averaged in.", "",
             "## Per group", ""]
    cols = ["controller", *CELL, *sweeps]
    lines.append("| " + " | ".join([c.removeprefix("sweep.") for c in cols] + ["runs", "failed", "median", "p90",
                                                                                "worst"]) + " |")
    lines.append("|" + "---|" * (len(cols) + 5))
    for g in groups:
        lines.append("| " + " | ".join(_val(g.get(c)) for c in cols) + f" | {g['runs']} | {g['failed']} | "
                     f"{_fmt(g['median'])} | {_fmt(g['p90'])} | {_fmt(g['worst'])} |")
    if comparisons:
        lines += ["", "## Paired comparisons (same cell, same seeds)", "",
                  f"Mean per-seed RMSE ratio with its bootstrap 95 % interval (resampling seeds, {2000} "
                  f"resamples, generator seed {seed}).", ""]
        for comp in comparisons:
            a, b = comp["a"], comp["b"]
            lines.append(f"### {a} ÷ {b}")
            lines.append("")
            if comp["median_ratio"] is not None:
                lo, hi = comp["median_ci"]
                lines.append(f"Over all {comp['pairs']} pairs: median ratio **{comp['median_ratio']:.3f}** "
                             f"[95 % CI {lo:.3f}, {hi:.3f}].")
                lines.append("")
            cell_cols = [*CELL, *sweeps]
            lines.append("| " + " | ".join(c.removeprefix("sweep.") for c in cell_cols) + " | pairs | ratio | "
                         "95 % CI |")
            lines.append("|" + "---|" * (len(cell_cols) + 3))
            for c in comp["cells"]:
                lines.append("| " + " | ".join(_val(c.get(k)) for k in cell_cols) + f" | {c['pairs']} | "
                             f"{c['ratio_mean']:.3f} | [{c['ci_low']:.3f}, {c['ci_high']:.3f}] |")
            lines.append("")
    unlocked = [r for r in rows if (r.get(f"metric.{FALLBACK_METRIC}") or 0.0) > 0.0]
    if unlocked:
        lines += ["", "## Runs that left lockstep", "",
                  f"{len(unlocked)} MAVLink run(s) flew part of the flight armed in OFFBOARD in real time, with no "
                  "setpoint driving the SITL's lockstep (a control step slower than its 0.2 s fallback): such a run "
                  "does not repeat its key.", "", "| key | controller | vehicle | scenario | seed | real time [s] |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['key']} | {r['controller']} | {r['vehicle']} | {r['scenario']} | {r['seed']} | "
                  f"{float(r[f'metric.{FALLBACK_METRIC}']):.2f} |" for r in unlocked[:50]]
    failures = [r for r in rows if r.get("status") != "ok"]
    if failures:
        lines += ["", "## Failed runs", "", "| key | controller | vehicle | scenario | seed | status | error |",
                  "|---|---|---|---|---|---|---|"]
        for r in failures[:50]:
            err = str(r.get("error") or "").replace("|", "/")[:160]
            lines.append(f"| {r['key']} | {r['controller']} | {r['vehicle']} | {r['scenario']} | {r['seed']} | "
                         f"{r['status']} | {err} |")
        if len(failures) > 50:
            lines.append(f"| … {len(failures) - 50} more | | | | | | |")
    files = _plots(rows, report, controllers, metric) if plots else []
    if files:
        lines += ["", "## Plots", ""] + [f"![{f}]({f})" for f in files]
    text = "\n".join(lines) + "\n"
    (report / "summary.md").write_text(text)
    (report / "summary.json").write_text(json.dumps({"metric": metric, "groups": groups, "comparisons": comparisons,
                                                     "runs": len(rows), "failed": n_failed,
                                                     "left_lockstep": [r["key"] for r in unlocked]}, indent=1) + "\n")
    return text

"""The campaign report on a fixed small dataset: statistics equal hand-computed values, the bootstrap
interval is reproducible with its seed, and the store keeps a key once."""
from __future__ import annotations

import json

import numpy as np
import pytest

from companion.campaign.report import group_stats, paired, write_campaign_report
from companion.campaign.store import RunStore, read_rows


def _row(controller: str, seed: int, rmse: float | None, status: str = "ok", gain: float = 1.0) -> dict:
    return {"key": f"{controller}-{seed}-{gain}", "runner": "offline", "controller": controller, "vehicle": "v",
            "scenario": "s", "seed": seed, "sweep.controller.x": gain, "status": status,
            "error": None if status == "ok" else "boom", "wall_s": 0.1, "worker": "w", "metrics_json": "{}",
            "metric.rmse_position_m": rmse}


# pid: 1, 2, 3, 4 (and a failure); bsnn: half of pid on every seed
ROWS = ([_row("pid", s, float(s)) for s in (1, 2, 3, 4)] + [_row("pid", 5, None, "failed")]
        + [_row("bsnn", s, s / 2) for s in (1, 2, 3, 4)] + [_row("bsnn", 5, 9.0)])


@pytest.fixture()
def dataset(tmp_path):
    store = RunStore(tmp_path, batch_rows=3)
    for r in ROWS:
        store.add(r)
    assert store.add(dict(ROWS[0])) is False  # a key once
    store.close()
    (tmp_path / "campaign.json").write_text(json.dumps({"name": "t", "controllers": ["pid", "bsnn"]}))
    return tmp_path


def test_the_store_round_trips_in_parts_and_keeps_a_key_once(dataset):
    rows = read_rows(dataset)
    assert len(list((dataset / "runs").glob("part-*.parquet"))) == 4  # 10 rows in parts of 3
    assert sorted(r["key"] for r in rows) == sorted(r["key"] for r in ROWS)
    assert RunStore(dataset).keys() == {r["key"] for r in ROWS}


def test_group_statistics_equal_the_hand_computed_ones(dataset):
    g = {x["controller"]: x for x in group_stats(read_rows(dataset))}
    assert g["pid"]["runs"] == 5 and g["pid"]["failed"] == 1
    assert g["pid"]["median"] == 2.5          # of 1, 2, 3, 4
    assert g["pid"]["p90"] == pytest.approx(3.7)  # 3 + 0.7 (4 - 3): linear between order statistics
    assert g["pid"]["worst"] == 4.0
    assert g["bsnn"]["failed"] == 0 and g["bsnn"]["worst"] == 9.0 and g["bsnn"]["median"] == 1.5


def test_paired_ratios_pair_only_seeds_where_both_succeeded(dataset):
    comp = paired(read_rows(dataset), "bsnn", "pid", seed=7)
    (cell,) = comp["cells"]
    assert cell["pairs"] == 4 and comp["pairs"] == 4    # seed 5 failed for pid: no pair
    assert cell["ratio_mean"] == 0.5
    assert cell["ci_low"] == cell["ci_high"] == 0.5     # every ratio is 0.5: a degenerate interval
    assert comp["median_ratio"] == 0.5


def test_the_bootstrap_interval_is_reproducible_with_its_seed():
    rng = np.random.default_rng(0)
    rows = []
    for s in range(1, 21):
        base = float(rng.uniform(1, 2))
        rows += [_row("pid", s, base), _row("bsnn", s, base * float(rng.uniform(0.5, 1.1)))]
    a, b, c = paired(rows, "bsnn", "pid", seed=11), paired(rows, "bsnn", "pid", seed=11), paired(rows, "bsnn",
                                                                                                  "pid", seed=12)
    assert a["cells"][0]["ci_low"] == b["cells"][0]["ci_low"] and a["median_ci"] == b["median_ci"]
    assert a["cells"][0]["ci_low"] != c["cells"][0]["ci_low"]
    # the same resampling by hand
    ratios = np.array([r2["metric.rmse_position_m"] / r1["metric.rmse_position_m"]
                       for r1, r2 in zip(rows[0::2], rows[1::2])])
    idx = np.random.default_rng(11).integers(0, 20, size=(2000, 20))
    assert a["cells"][0]["ci_low"] == pytest.approx(np.percentile(ratios[idx].mean(axis=1), 2.5))
    assert a["cells"][0]["ci_low"] < ratios.mean() < a["cells"][0]["ci_high"]


def test_the_report_writes_tables_and_plots(dataset):
    text = write_campaign_report(dataset, seed=3)
    assert "| pid | offline | v | s | 1 | 5 | 1 | 2.5000 | 3.7000 | 4.0000 |" in text
    assert "### bsnn ÷ pid" in text and "median ratio **0.500**" in text
    assert "## Failed runs" in text and "boom" in text
    assert (dataset / "report" / "box_s.png").stat().st_size > 1000
    summary = json.loads((dataset / "report" / "summary.json").read_text())
    assert summary["failed"] == 1 and summary["runs"] == 10


def test_a_report_without_results_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no campaign results"):
        write_campaign_report(tmp_path)


def test_a_run_that_left_lockstep_is_listed_and_one_that_did_not_is_not(tmp_path):
    rows = [dict(_row("bsnn", 1, 0.1), runner="mavlink", **{"metric.truth_realtime_fallback_offboard_s": 0.54}),
            dict(_row("bsnn", 2, 0.1), runner="mavlink", **{"metric.truth_realtime_fallback_offboard_s": 0.0}),
            _row("pid", 1, 0.2)]
    store = RunStore(tmp_path)
    for r in rows:
        store.add(r)
    store.close()
    text = write_campaign_report(tmp_path, plots=False)
    assert "## Runs that left lockstep" in text and "1 MAVLink run(s)" in text
    assert "| bsnn-1-1.0 | bsnn | v | s | 1 | 0.54 |" in text and "bsnn-2-1.0" not in text.split("left lockstep")[1]
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["left_lockstep"] == ["bsnn-1-1.0"]
    assert "left lockstep" not in write_campaign_report(_without_fallbacks(tmp_path, rows), plots=False)


def _without_fallbacks(tmp_path, rows):
    out = tmp_path / "clean"
    store = RunStore(out)
    for r in rows:
        store.add({k: v for k, v in r.items() if k != "metric.truth_realtime_fallback_offboard_s"})
    store.close()
    return out

"""How a run is judged: a MAVLink run by the SITL's ground truth as well as by the companion's exit."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from companion.campaign.runner import _judge
from companion.campaign.spec import load_spec

SMOKE = Path(__file__).resolve().parents[2] / "configs" / "campaigns" / "smoke.toml"
GOOD = {"exit_code": 0, "rmse_position_m": 0.01, "nan_events": 0, "truth_armed": False, "truth_on_ground": True,
        "truth_max_touchdown_speed_m_s": 0.7, "truth_max_distance_m": 0.3}


@pytest.fixture(scope="module")
def flight():
    return dataclasses.replace(load_spec(SMOKE).runs()[0], runner="mavlink")


@pytest.mark.parametrize("change,reason", [
    ({"truth_armed": True}, "left armed"),
    ({"truth_max_touchdown_speed_m_s": 3.1}, "touchdown at 3.1 m/s"),
    ({"truth_max_distance_m": 147.0}, "147.0 m from the start"),
    ({"exit_code": 6, "result": "impact"}, "companion exit 6"),
    ({"nan_events": 2}, "non-finite"),
])
def test_the_truth_fails_a_flight_whatever_the_companion_says(flight, change, reason):
    status, error = _judge(flight, {**GOOD, **change})
    assert status == "failed" and error is not None and reason in error


def test_a_clean_flight_is_ok(flight):
    assert _judge(flight, GOOD) == ("ok", None)


def test_the_limits_are_the_runs_own_companion_config(flight):
    import copy

    tables = copy.deepcopy(flight.tables)
    tables["companion"]["geofence"]["radius_m"] = 5.0
    tables["companion"]["touchdown"]["impact_speed_m_s"] = 0.5
    tight = dataclasses.replace(flight, tables=tables)
    assert _judge(flight, {**GOOD, "truth_max_distance_m": 6.0}) == ("ok", None)
    assert "6.0 m from the start" in str(_judge(tight, {**GOOD, "truth_max_distance_m": 6.0,
                                                           "truth_max_touchdown_speed_m_s": 0.4})[1])
    assert "touchdown at 0.7 m/s" in str(_judge(tight, GOOD)[1])

"""A MAVLink flight scored on the SITL's truth (``truth_tracking``): the true position at each row's vehicle
time, the mission's rows only, and clear errors for a log or a truth that cannot be aligned."""
from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
import pytest

from companion.offline.metrics import truth_tracking
from mavlink_bridge.common.records import FlightLog

OFFSET_N_M = 0.03  # the vehicle flies 3 cm north of its reference
NOISE_M = 0.01  # per axis, on the telemetry


def _flight(n: int = 2000, t0_vehicle_s: float = 7.005) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """A 100 Hz log whose vehicle clock starts between two 2 ms truth samples, on a 1 m/s eastward ramp
    (so that a wrong alignment shows: 1 ms off is 1 mm); the truth at 500 Hz from 0 s."""
    rng = np.random.default_rng(5)
    t_vehicle = t0_vehicle_s + 0.01 * np.arange(n)
    tt = 0.002 * np.arange(1, int((t_vehicle[-1] + 1.0) / 0.002))
    true = np.column_stack([np.full_like(tt, OFFSET_N_M), 1.0 * tt, np.full_like(tt, -2.0)])
    reference = np.column_stack([np.zeros(n), t_vehicle, np.full(n, -2.0)])
    measured = np.column_stack([np.full(n, OFFSET_N_M), t_vehicle, np.full(n, -2.0)]) + \
        rng.normal(0.0, NOISE_M, (n, 3))
    in_mission = np.zeros(n, dtype=bool)
    in_mission[200:1800] = True
    reference[~in_mission, 0] = 5.0  # take-off and landing far off: outside what is scored
    log = {"t_s": t_vehicle - t0_vehicle_s, "vehicle_time_s": t_vehicle, "position_ned_m": measured,
           "reference_ned_m": reference, "in_mission": in_mission}
    return log, tt, true


def test_the_truth_at_each_rows_vehicle_time_less_its_reference_over_the_mission():
    log, tt, true = _flight()
    m = truth_tracking(cast(FlightLog, log), tt, true)
    assert m["truth_rmse_position_m"] == pytest.approx(OFFSET_N_M, abs=1e-9)  # the noise is not in it
    assert m["truth_max_error_position_m"] == pytest.approx(OFFSET_N_M, abs=1e-9)
    assert m["truth_rmse_position_axis_m"]["y"] < 1e-9  # interpolated between samples, no lag
    assert m["telemetry_error_rms_m"] == pytest.approx(math.sqrt(3.0) * NOISE_M, rel=0.05)
    shifted = dict(log, vehicle_time_s=log["vehicle_time_s"] - 0.001)  # the clock read 1 ms early
    assert truth_tracking(cast(FlightLog, shifted), tt, true)["truth_rmse_position_axis_m"]["y"] == \
        pytest.approx(0.001, rel=1e-6)


def test_a_log_without_vehicle_time_or_a_truth_that_does_not_cover_it_is_a_clear_error():
    log, tt, true = _flight()
    with pytest.raises(ValueError, match="no vehicle_time_s"):
        truth_tracking(cast(FlightLog, {k: v for k, v in log.items() if k != "vehicle_time_s"}), tt, true)
    with pytest.raises(ValueError, match="does not cover"):
        truth_tracking(cast(FlightLog, log), tt[:5000], true[:5000])  # the truth ends at 10 s, the flight later
    with pytest.raises(ValueError, match="not a trajectory"):
        truth_tracking(cast(FlightLog, log), tt, true[:, :2])
    with pytest.raises(ValueError, match="not a trajectory"):
        truth_tracking(cast(FlightLog, log), tt[::-1], true)

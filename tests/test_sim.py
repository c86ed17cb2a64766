"""Closed-loop flights of the offline simulator (the paper's six-channel scheme on the bundled plant).

Bounds were set from measured runs with margin (README, "Results"); each one is exceeded by the
baseline or by a broken build, so these tests can fail.
"""
import math

import numpy as np
import pytest

from mavlink_bridge.common.records import CHANNELS

pytestmark = pytest.mark.slow  # closed-loop offline flights of tens of simulated seconds

KINDS = ("pid", "ladrc", "bsnn")


@pytest.mark.parametrize("kind", KINDS)
def test_every_controller_hovers(fly, kind):
    m = fly("hover_calm", kind, duration_s=10.0).metrics
    assert m["rmse_position_m"] < 1e-3 and m["max_error_position_m"] < 5e-3
    assert m["nan_events"] == 0 and m["rotor_saturation_fraction"] == 0.0


@pytest.mark.parametrize("kind", ["ladrc", "bsnn"])
def test_observer_is_unbiased_in_calm_hover(fly, kind):
    log = fly("hover_calm", kind, duration_s=10.0).log
    xi = log["xi_hat"][log["t_s"] > 1.0]
    assert np.max(np.abs(xi[:, :3])) < 1e-3  # m/s²: no false disturbance when there is none
    assert np.max(np.abs(xi[:, 3:])) < 1e-2  # rad/s²


@pytest.mark.parametrize("kind", KINDS)
def test_every_controller_tracks_the_calm_helix(fly, kind):
    m = fly("helix_calm", kind).metrics
    assert m["rmse_position_m"] < 0.005 and m["max_error_position_m"] < 0.02
    assert m["rmse_yaw_rad"] < 1e-3


def test_disturbed_helix_bsnn_and_ladrc_reject_what_pid_cannot(fly):
    pid = fly("helix_disturbed", "pid").metrics
    for kind in ("ladrc", "bsnn"):
        m = fly("helix_disturbed", kind).metrics
        assert m["rmse_position_m"] < 0.04 and m["max_error_position_m"] < 0.15
        assert m["rmse_position_m"] <= pid["rmse_position_m"] / 3.0
        assert m["settled_after_disturbance"] and m["rotor_saturation_fraction"] < 0.01
    assert pid["rmse_position_m"] > 0.1 and not pid["settled_after_disturbance"]


@pytest.mark.parametrize("kind", ["ladrc", "bsnn"])
def test_disturbance_estimate_tracks_the_applied_disturbance(fly, kind):
    res = fly("helix_disturbed", kind)
    log, m = res.log, res.metrics
    ok = np.isfinite(log["xi_lumped"]).all(axis=1) & (log["t_s"] > 1.0)
    for i, ch in enumerate(CHANNELS[:3]):
        truth, est = log["xi_lumped"][ok, i], log["xi_hat"][ok, i]
        assert np.corrcoef(truth, est)[0, 1] > 0.9, ch
        assert m["disturbance_estimate_rmse"][ch] < 0.6 * np.std(truth), ch
    # the external part: the north force the scenario applies, in m/s², is what ξ̂_x follows
    ext = log["xi_external"][ok, 0]
    assert np.corrcoef(ext, log["xi_hat"][ok, 0])[0, 1] > 0.9
    # the payload (+0.15 kg at 15 s) is not an external force: it shows up in ξ̂_z beyond the applied
    # force as the thrust's mass error, ξ = (g − v_z)(1 − m_nom/m_true) = 0.23 g once ξ̂ is cancelled
    t = log["t_s"]
    extra = log["xi_hat"][:, 2] - log["xi_external"][:, 2]
    before = extra[(t > 10) & (t < 15)].mean()
    after = extra[(t > 17) & (t < 25)].mean()
    r = 1.0 - 0.65 / 0.80
    assert abs(before) < 0.3
    assert after == pytest.approx(9.81 * r / (1.0 - r), rel=0.2)


def test_wrong_mass_is_absorbed(fly):
    pid = fly("mass_mismatch", "pid").metrics
    m = fly("mass_mismatch", "bsnn").metrics
    assert m["rmse_position_m"] < 0.01 and m["rmse_position_m"] < pid["rmse_position_m"] / 3


def test_gains_stay_bounded_and_the_loop_stable_under_sensor_noise_for_60_s(fly, base_controller):
    res = fly("sensor_noise", "bsnn")
    m = res.metrics
    assert m["duration_s"] >= 60.0
    b = base_controller.bsnn
    g = res.log["gains_rel"]
    assert g[:, :, 0].min() >= b.kp_bounds[0] - 1e-9 and g[:, :, 0].max() <= b.kp_bounds[1] + 1e-9
    assert g[:, :, 1].min() >= b.kd_bounds[0] - 1e-9 and g[:, :, 1].max() <= b.kd_bounds[1] + 1e-9
    assert g[:, :, 2].min() >= b.ki_bounds[0] - 1e-9 and g[:, :, 2].max() <= b.ki_bounds[1] + 1e-9
    assert np.abs(g - 1.0).max() > 0.01  # the networks did adapt
    assert m["rmse_position_m"] < 0.03 and m["nan_events"] == 0 and m["rotor_saturation_fraction"] < 0.01
    # stable, not slowly diverging: the last 20 s are no worse than the first 20 s after the ramp
    t = res.log["t_s"]
    e = np.linalg.norm(res.log["position_ned_m"] - res.log["reference_ned_m"], axis=1)
    assert e[t > 40].max() < 1.5 * e[(t > 5) & (t < 25)].max()


@pytest.mark.parametrize("kind", KINDS)
def test_lowest_supported_rate_50_hz(fly, kind):
    m = fly("low_rate", kind).metrics
    assert m["controller_rate_hz"] == 50.0
    bound = 0.2 if kind == "pid" else 0.04
    assert m["rmse_position_m"] < bound and m["nan_events"] == 0
    # at 50 Hz the attitude observer runs at ω_o·dt = 1.2: brief rotor saturation, measured 2.4 % (bsnn)
    assert m["rotor_saturation_fraction"] < 0.05


def test_metrics_schema(fly):
    m = fly("helix_disturbed", "bsnn").metrics
    for key in ("controller", "duration_s", "rmse_position_m", "max_error_position_m", "rmse_yaw_rad",
                "settle_time_after_disturbance_s", "control_effort_n2s", "rotor_saturation_fraction",
                "disturbance_estimate_rmse", "nan_events", "wall_time_s", "sim_speed_x"):
        assert key in m, key
    assert set(m["disturbance_estimate_rmse"]) == set(CHANNELS)
    assert m["settle_time_after_disturbance_s"] is not None  # the scenario has a payload step
    assert all(math.isfinite(v) for v in m["disturbance_estimate_rmse"].values())


def test_report_writes_metrics_and_plots(fly, tmp_path):
    import json

    from companion.offline.report import PLOT_FILES, write_report

    res = fly("helix_disturbed", "bsnn", duration_s=5.0)
    out = write_report(res.log, res.metrics, tmp_path / "r", "test")
    assert json.loads((out / "metrics.json").read_text())["controller"] == "bsnn"
    for name in PLOT_FILES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    assert np.load(out / "log.npz")["t_s"].shape == res.log["t_s"].shape

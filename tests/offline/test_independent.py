"""The controller in a simulator apart from the product's (companion/offline/independent.py): issue 9's
complaint was the controller oscillating in someone else's simulator while the product's own showed nothing.
Each flight is 20 s of RK4 at 1 kHz (3-4 s of wall time): the slow tier."""
from __future__ import annotations

import dataclasses
import math

import pytest

from companion.offline.independent import (
    CASES,
    SIX_CHANNEL_HZ,
    VEHICLES,
    attitude_mean_delay_s,
    controller_config_for,
    fly_independent,
    identify_independent,
)

pytestmark = pytest.mark.slow
G = 9.81
CIRCLE, WIND, TURBULENCE = CASES


def _tilt_needed_deg() -> float:
    """The calm circle's tilt: its centripetal acceleration r ω² over g (drag adds under a degree)."""
    omega = 2 * math.pi / CIRCLE.period_s
    return math.degrees(math.atan(CIRCLE.radius_m * omega ** 2 / G))


@pytest.mark.parametrize("name", ["stiff", "sluggish", "sluggish, linked"])
def test_the_identification_hover_recovers_an_independent_vehicles_lag_and_hover_thrust(name):
    vehicle = VEHICLES[name]
    found, cfg = identify_independent(vehicle)
    lag = found.attitude_time_constant_s + found.attitude_delay_s
    truth = attitude_mean_delay_s(vehicle)
    assert abs(lag - truth) < 0.1 * truth, (lag, truth)
    assert abs(found.hover_thrust_normalized - 1.0 / vehicle.thrust_to_weight) < 0.01 / vehicle.thrust_to_weight
    assert found.attitude_r2 > 0.95 and found.thrust_r2 > 0.95
    # the slower loop gets the slower position loop
    assert cfg.position_xy.omega_c_rad_s < 2.5 if "sluggish" in name else cfg.position_xy.omega_c_rad_s > 2.5


def test_the_defaults_fly_issue_9s_stiff_vehicle_and_the_observer_beats_pid():
    """The issue's vehicle (23 rad/s attitude loop, 5 ms motors) on the defaults with the mass and thrust
    limits changed: where it measured ladrc and bsnn 3-7x worse than pid and limit-cycling at 42° of tilt,
    each must be at most half pid's error in every case, and hold the circle's tilt after the start."""
    vehicle = VEHICLES["stiff"]
    for case in CASES:
        pid = fly_independent("pid", case, vehicle)
        for kind in ("ladrc", "bsnn"):
            m = fly_independent(kind, case, vehicle)
            assert m["rmse_position_m"] < 0.5 * pid["rmse_position_m"], (case.name, kind, m, pid)
            if case is CIRCLE:
                assert m["max_tilt_late_deg"] < 1.5 * _tilt_needed_deg() and m["thrust_std_late"] < 0.005, m
            assert m["thrust_limit_fraction"] == 0.0


def test_a_sluggish_loop_limit_cycles_when_the_rate_feedforward_is_dropped_and_flies_with_it_folded():
    """PX4 drops the roll and pitch rates beside an attitude; sent as they are, the feed-forward is lost and
    the defaults limit-cycle behind a 5 rad/s loop; folded into the attitude (attitude_without_rates) they fly."""
    vehicle = VEHICLES["sluggish"]
    dropped = fly_independent("bsnn", CIRCLE, vehicle, fold=False)
    assert dropped["max_tilt_late_deg"] > 25.0 and dropped["rmse_position_m"] > 0.1, dropped
    folded = fly_independent("bsnn", CIRCLE, vehicle)
    assert folded["max_tilt_late_deg"] < 1.5 * _tilt_needed_deg() and folded["rmse_position_m"] < 0.03, folded


def test_the_identified_config_flies_the_sluggish_vehicle_better_than_its_defaults():
    vehicle = VEHICLES["sluggish"]
    _, cfg = identify_independent(vehicle)
    for case in (CIRCLE, WIND):
        default = fly_independent("bsnn", case, vehicle)
        identified = fly_independent("bsnn", case, vehicle, config=cfg)
        pid = fly_independent("pid", case, vehicle, config=cfg.with_kind("pid"))
        assert identified["rmse_position_m"] < 0.8 * default["rmse_position_m"], (case.name, identified, default)
        assert identified["rmse_position_m"] < 0.5 * pid["rmse_position_m"], (case.name, identified, pid)
        assert identified["max_tilt_late_deg"] < 1.5 * max(_tilt_needed_deg(), 8.0)  # the wind's lean is 8°


def test_behind_a_link_the_defaults_vertical_loop_limit_cycles_and_the_identified_one_does_not():
    """20 ms each way and 50 ms motors put 90 ms between a thrust command and its measured effect: the
    defaults' vertical observer (18 rad/s) closes its loop through that lag and limit-cycles, as issue 9's
    horizontal one did; the identification hover, flown on the cautious config, measures it and the retuned
    controller flies."""
    vehicle = VEHICLES["sluggish, linked"]
    default = fly_independent("bsnn", CIRCLE, vehicle)
    assert default["thrust_std_late"] > 0.1 and default["max_tilt_late_deg"] > 30.0, default
    _, cfg = identify_independent(vehicle)
    identified = fly_independent("bsnn", CIRCLE, vehicle, config=cfg)
    pid = fly_independent("pid", CIRCLE, vehicle, config=cfg.with_kind("pid"))
    assert identified["thrust_std_late"] < 0.02 and identified["max_tilt_late_deg"] < 1.5 * _tilt_needed_deg()
    assert identified["rmse_position_m"] < 0.5 * pid["rmse_position_m"], (identified, pid)


def test_the_six_channel_scheme_flies_the_independent_vehicle_on_torques():
    """PaperController on the rigid body's rotation (20 ms motors on the torques), its model's inertia the
    vehicle's: ladrc and bsnn under half pid's error on the calm circle and in the wind, and on the circle no
    more roll and pitch activity than pid's (the circle itself turns the tilt at 0.09 rad/s). Turbulence is the
    bench's (out/bench/independent.md): 8 s of wall time a flight here."""
    vehicle = dataclasses.replace(VEHICLES["stiff"], motor_time_constant_s=0.02)
    for case in (CIRCLE, WIND):
        pid = fly_independent("pid", case, vehicle, control_hz=SIX_CHANNEL_HZ, six_channel=True)
        for kind in ("ladrc", "bsnn"):
            m = fly_independent(kind, case, vehicle, control_hz=SIX_CHANNEL_HZ, six_channel=True)
            assert m["rmse_position_m"] < 0.5 * pid["rmse_position_m"], (case.name, kind, m, pid)
            if case is CIRCLE:
                assert m["rate_rms_late_rad_s"] < 1.2 * pid["rate_rms_late_rad_s"], (kind, m, pid)
                assert m["max_tilt_late_deg"] < 1.5 * _tilt_needed_deg()


def test_the_six_channel_networks_learn_in_the_loops_band_behind_slow_motors():
    """Behind 50 ms motors the six-channel attitude loop starts with a 4 Hz oscillation that ladrc damps out.
    Learning from the raw error, bsnn's networks raised k_d to the box's top in it and held it: 1.5 rad/s of
    roll and pitch rate and 18° of tilt on a circle that needs 6.9°. Learning on the error low-passed at each
    channel's ω_c (the six-channel default, ``bsnn.learning_filter = "auto"``) they fly it as ladrc does, the
    oscillation damped out over the flight's first half. The calm circle, 5 s of wall time a flight."""
    vehicle = dataclasses.replace(VEHICLES["stiff"], motor_time_constant_s=0.05)
    case = CIRCLE
    pid, ladrc, bsnn = (fly_independent(kind, case, vehicle, control_hz=SIX_CHANNEL_HZ, six_channel=True)
                        for kind in ("pid", "ladrc", "bsnn"))
    base = controller_config_for(vehicle, "bsnn")
    unfiltered = dataclasses.replace(base, bsnn=dataclasses.replace(base.bsnn, learning_filter="none"))
    raw = fly_independent("bsnn", case, vehicle, control_hz=SIX_CHANNEL_HZ, six_channel=True, config=unfiltered)
    assert bsnn["rmse_position_m"] < 1.1 * ladrc["rmse_position_m"], (bsnn, ladrc)
    assert bsnn["rmse_position_m"] < 0.2 * pid["rmse_position_m"], (bsnn, pid)
    assert bsnn["max_tilt_late_deg"] < 1.5 * _tilt_needed_deg(), bsnn
    assert bsnn["rate_rms_late_rad_s"] < 2.0 * pid["rate_rms_late_rad_s"], (bsnn, pid)
    # the raw rule's limit cycle, which the bounds above catch
    assert raw["rate_rms_late_rad_s"] > 5.0 * pid["rate_rms_late_rad_s"], (raw, pid)
    assert raw["max_tilt_late_deg"] > 2.0 * _tilt_needed_deg(), raw

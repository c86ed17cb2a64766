"""Identification: a known lag and delay are recovered from synthetic data; against zoo vehicles the hover
thrust and the attitude and thrust responses come back within stated tolerances; too little excitation
is refused with the reason."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import load_companion
from companion.control.config import MAX_ONE_WAY_DELAY_S, ChannelConfig, ResponseConfig
from companion.control.identify import (
    Excitation,
    IdentificationError,
    Identified,
    ThrustNotIdentified,
    bandwidths_for,
    corner_crossover_ratio,
    crossover_rad_s,
    identify,
    identify_attitude,
    identify_in_flight,
    reference_bandwidth_for,
    vertical_bandwidths_for,
)
from companion.flight.identification import overlay_toml
from companion.offline.split import companion_for, identify_vehicle, tuned
from sitl.zoo import load_zoo

DT = 0.01


def _first_order(u: np.ndarray, delay_s: float, tau_s: float) -> np.ndarray:
    k = int(round(delay_s / DT))
    x = np.concatenate([np.full(k, u[0]), u[:-k]]) if k else u
    y, acc = np.empty_like(x), x[0]
    for i, v in enumerate(x):
        acc += (1 - math.exp(-DT / tau_s)) * (v - acc)
        y[i] = acc
    return y


def test_a_known_lag_and_delay_are_recovered_from_synthetic_data():
    ex = Excitation()
    t = np.arange(0, ex.duration_s, DT)
    roll = np.array([ex.roll_offset(x) for x in t])
    thrust = 0.4 * np.array([ex.thrust_factor(x) for x in t])
    rng = np.random.default_rng(1)
    roll_meas = _first_order(roll, 0.06, 0.15) + rng.normal(0, 2e-4, len(t))
    az = 9.81 - 24.5 * _first_order(thrust, 0.03, 0.04)  # T_max/m = 24.5 m/s² per unit thrust: hover 0.4
    found = identify(DT, roll, roll_meas, thrust, az)
    assert found.attitude_time_constant_s == pytest.approx(0.15, rel=0.1)
    assert found.attitude_delay_s == pytest.approx(0.06, abs=0.011)
    assert found.thrust_time_constant_s == pytest.approx(0.04, rel=0.15)
    assert found.thrust_delay_s == pytest.approx(0.03, abs=0.011)
    assert found.hover_thrust_normalized == pytest.approx(9.81 / 24.5, rel=1e-3)


def _scanned(fit_one, dt: float) -> tuple[float, float]:
    """The plain scan the batched grid search replaced: every (τ, delay) in the grid's order, one
    least-squares solve each, the first strictly smaller residual kept."""
    from companion.control.identify import DELAYS_S, TIME_CONSTANTS_S

    best = (math.inf, 0.0, 0.0)
    for tau in TIME_CONSTANTS_S:
        for d in DELAYS_S:
            sse = fit_one(d, tau)
            if sse < best[0]:
                best = (sse, d, tau)
    return best[1], best[2]


@pytest.mark.parametrize("dt,noise", [(0.01, 2e-4), (0.004, 2e-4), (0.01, 0.0), (0.02, 3e-3)])
def test_the_batched_grid_search_chooses_what_the_plain_scan_chose(dt, noise):
    """Bit for bit: the delay grid's duplicates in whole samples (at 4 ms, 5 and 10 ms both round to 1 sample;
    the scan reports the first), a noise-free record (a residual of 0), and a noisy one."""
    from companion.control.identify import _fit, _fit_velocity, _lagged

    ex = Excitation()
    t = np.arange(0, ex.duration_s, dt)
    rng = np.random.default_rng(7)
    roll = np.array([ex.roll_offset(x) for x in t]) * 0.05
    roll_meas = _lagged(roll, dt, 0.045, 0.12) + rng.normal(0, noise, len(t))

    def roll_sse(d: float, tau: float) -> float:
        return float(np.sum((_lagged(roll, dt, d, tau) - roll_meas) ** 2))

    d, tau, r2, _ = _fit(roll, roll_meas, dt, affine=False)
    assert (d, tau) == _scanned(roll_sse, dt) and r2 == 1.0 - roll_sse(d, tau) / (np.var(roll_meas) * len(t))
    thrust = 0.4 * np.array([ex.thrust_factor(x) for x in t])
    az = 9.81 - 24.5 * _lagged(thrust, dt, 0.03, 0.04) + rng.normal(0, 50 * noise, len(t))

    def thrust_sse(d: float, tau: float) -> float:
        a = np.column_stack([np.ones(len(t)), _lagged(thrust, dt, d, tau)])
        c, *_ = np.linalg.lstsq(a, az, rcond=None)
        return float(np.sum((a @ c - az) ** 2))

    assert _fit(thrust, az, dt, affine=True)[:2] == _scanned(thrust_sse, dt)
    vz = np.concatenate([[0.0], np.cumsum(az) * dt])
    i0, i1 = int(3.0 / dt), int(5.5 / dt)
    n = i1 - i0
    s = np.linspace(-1.0, 1.0, n)
    fixed = [np.cumsum(np.ones(n)) * dt, np.cumsum(s) * dt, np.cumsum(s ** 2) * dt]

    def velocity_sse(d: float, tau: float) -> float:
        a = np.column_stack([*fixed, np.cumsum(_lagged(thrust, dt, d, tau)[i0:i1]) * dt])
        c, *_ = np.linalg.lstsq(a, vz[i0 + 1:i1 + 1] - vz[i0], rcond=None)
        return float(np.sum((a @ c - (vz[i0 + 1:i1 + 1] - vz[i0])) ** 2))

    assert _fit_velocity(thrust, vz, dt, (i0, i1), 2)[:2] == _scanned(velocity_sse, dt)


def test_the_in_flight_thrust_fit_sees_its_doublet_through_a_changing_vertical_force_and_a_noisy_velocity():
    """The mission's air: a vertical force of 1.2 m/s² at 0.12 Hz (the bundled SITL's helix_disturbed), a
    controller cancelling most of it in the thrust it sends, and 1 cm/s of noise on the measured velocity (the
    zoo's). Over the whole record the dedicated hover's fit is refused; the in-flight fit (around the doublet,
    on the velocity, a slow drift beside it) brings the lag, the delay and the thrust that held the vehicle
    back."""
    from companion.flight.identification import IdentificationRun

    run = IdentificationRun.in_flight()
    ex = run.ex
    t = np.arange(0.0, ex.duration_s, DT)
    roll = np.array([ex.roll_offset(x) for x in t])
    force = 1.2 * np.sin(2 * np.pi * 0.12 * t + 1.0)  # m/s², NED down
    cancel = 0.9 * force / 24.5  # the loop's thrust against 90 % of it (what it knows of it, from ξ̂)
    thrust = (0.4 + cancel) * np.array([ex.thrust_factor(x) for x in t])
    az = 9.81 - 24.5 * _first_order(thrust, 0.01, 0.03) + force
    vz = np.concatenate([[0.0], np.cumsum(az) * DT]) + np.random.default_rng(3).normal(0.0, 0.01, len(t) + 1)
    roll_meas = _first_order(roll, 0.04, 0.1)
    with pytest.raises(IdentificationError, match="does not fit"):
        identify(DT, roll, roll_meas, thrust, np.diff(vz) / DT)
    i0 = int(round((ex.thrust_start_s - 0.3) / DT))
    i1 = int(round((ex.thrust_start_s + 2 * ex.pulse_s + 0.5) / DT))
    found = identify_in_flight(DT, roll, roll_meas, thrust, vz, (i0, i1), run.thrust_drift_order)
    assert found.thrust_time_constant_s == pytest.approx(0.03, rel=0.3)
    assert found.thrust_delay_s == pytest.approx(0.01, abs=0.011)
    # the hover thrust in that air: what held the vehicle against its weight and the window's mean force
    held = (9.81 + np.mean(force[i0:i1])) / 24.5
    assert found.hover_thrust_normalized == pytest.approx(held, rel=0.01)
    assert found.thrust_r2 > 0.9


@pytest.mark.parametrize("name", ["os4", "px4_330", "iris_450"])
def test_against_a_zoo_vehicle_the_hover_thrust_and_the_responses_come_back(name):
    zoo = load_zoo(name)
    found = identify_vehicle(zoo, companion_for(zoo, load_companion(None)))
    true_hover = zoo.vehicle.mass_kg * 9.81 / zoo.vehicle.max_thrust_n
    # within 1 % (0.1 % measured; the whole hover's differentiated velocity, both channels held, read 3–7 % high)
    assert found.hover_thrust_normalized == pytest.approx(true_hover, rel=0.01)
    # the attitude loop (a cascade, fitted as lag + dead time): their sum is the loop's 1/P plus the round trip
    round_trip = zoo.transport.setpoint_delay_s + zoo.transport.telemetry_delay_s
    assert found.link_round_trip_s == pytest.approx(round_trip)  # what TIMESYNC reads behind the SITL
    total = found.attitude_time_constant_s + found.attitude_delay_s
    assert total == pytest.approx(1.0 / zoo.autopilot.attitude_p[0] + round_trip, rel=0.25)
    # a first-order fit of motors whose ω lags (thrust ∝ ω²): within 40 % of the motor's time constant
    assert found.thrust_time_constant_s == pytest.approx(zoo.vehicle.motor_time_constant_s, rel=0.4)
    assert abs(found.thrust_delay_s - round_trip) <= 0.02  # plus a sample or two of the loop
    assert min(found.attitude_r2, found.thrust_r2) > 0.7


def test_the_offline_hover_measures_the_vehicle_whatever_controller_flies_it():
    """The hover is flown with the gain networks not learning, one channel open at a time, the thrust fitted on
    its doublet's window: under pid, ladrc and bsnn (even learning at 16 /s) os4 comes out the same, where the
    whole hover's differentiated velocity refused it under pid (thrust R² 0.48) and read it 6 % heavy under
    bsnn."""
    zoo = load_zoo("os4")
    plain = companion_for(zoo, load_companion(None))
    c = plain.controller
    fast = dataclasses.replace(c, bsnn=dataclasses.replace(c.bsnn, learning_rate_per_s=16.0))
    found = {k: identify_vehicle(zoo, dataclasses.replace(plain, controller=fast.with_kind(k)))
             for k in ("pid", "ladrc", "bsnn")}
    assert found["bsnn"] == found["ladrc"]  # η = 0: the networks fly their nominal gains, the ladrc law
    true_hover = zoo.vehicle.mass_kg * 9.81 / zoo.vehicle.max_thrust_n
    for k, f in found.items():
        assert f.hover_thrust_normalized == pytest.approx(true_hover, rel=0.005), k
        assert min(f.attitude_r2, f.thrust_r2) > 0.95, k


def test_a_slow_vehicle_gets_a_slower_loop_and_a_stiff_one_a_faster_one():
    base = load_companion(None)
    xy = base.controller.position_xy
    omegas = {}
    for name in ("racer_250", "heavy_550"):
        zoo = load_zoo(name)
        cfg = tuned(companion_for(zoo, base), identify_vehicle(zoo, companion_for(zoo, base)))
        omegas[name] = cfg.controller.position_xy.omega_c_rad_s
        assert cfg.controller.response.attitude_time_constant_s > 0.0
    assert xy.omega_c_rad_s < omegas["racer_250"] <= 1.4 * xy.omega_c_rad_s
    assert omegas["heavy_550"] < 0.5 * xy.omega_c_rad_s


def test_too_little_excitation_is_refused_with_the_reason():
    zoo = load_zoo("os4")
    with pytest.raises(IdentificationError, match="excitation too small"):
        identify_vehicle(zoo, companion_for(zoo, load_companion(None)), Excitation(roll_rad=0.001))


def test_the_margin_holds_for_the_gain_boxs_upper_corner():
    ex = Excitation()
    t = np.arange(0, ex.duration_s, DT)
    roll = np.array([ex.roll_offset(x) for x in t])
    thrust = 0.4 * np.array([ex.thrust_factor(x) for x in t])
    found = identify(DT, roll, _first_order(roll, 0.1, 0.3), thrust, 9.81 - 24.5 * _first_order(thrust, 0.1, 0.08))
    lag = (2 / 20.0 + found.attitude_time_constant_s + found.thrust_time_constant_s
           + max(found.attitude_delay_s, found.thrust_delay_s))
    wc, wo = bandwidths_for(found, 2.5, 20.0, 20.0, corner_ratio=1.26)
    assert wc * 1.26 * lag == pytest.approx(0.79, rel=1e-6) and wo / wc == pytest.approx(16.0)


def test_crossover_of_the_pid_on_the_double_integrator():
    # |kp + j(kd w - ki/w)| = w^2 at the crossover; a pure k_p crosses at sqrt(k_p)
    for kp, kd, ki in ((1.8, 2.1, 0.5), (4.0, 0.0, 0.0), (0.3, 5.0, 2.0)):
        w = crossover_rad_s(kp, kd, ki)
        assert w ** 4 == pytest.approx(kp * kp + (kd * w - ki / w) ** 2, rel=1e-9)
    assert crossover_rad_s(4.0, 0.0, 0.0) == pytest.approx(2.0, rel=1e-9)


def test_the_gain_boxs_fastest_corner_is_more_than_its_kp_corner():
    box = ((0.8, 1.25), (0.8, 1.25), (0.5, 1.25))
    # with k_p alone the corner is sqrt(1.25) faster; k_d (and a low k_i) make the default box faster still
    assert corner_crossover_ratio((4.0, 0.0, 0.0), (0.8, 1.25), (1.0, 1.0), (1.0, 1.0)) == pytest.approx(
        math.sqrt(1.25), rel=1e-6)
    slow, fast = (ChannelConfig(omega_c_rad_s=w).gains for w in (1.0, 3.0))
    ratio = corner_crossover_ratio(slow, *box)
    assert ratio == pytest.approx(corner_crossover_ratio(fast, *box), rel=1e-6)  # the bandwidth scales out
    assert 1.2 < ratio < 1.3 and ratio > math.sqrt(1.25) + 0.1
    assert corner_crossover_ratio(slow, (1.0, 1.0), (1.0, 1.0), (1.0, 1.0)) == pytest.approx(1.0)


def test_a_stiff_vehicle_gets_a_faster_loop_than_the_defaults_but_at_most_1_4_times():
    ex = Excitation()
    t = np.arange(0, ex.duration_s, DT)
    roll = np.array([ex.roll_offset(x) for x in t])
    thrust = 0.4 * np.array([ex.thrust_factor(x) for x in t])
    for tau, expect_capped in ((0.08, False), (0.005, True)):
        found = identify(DT, roll, _first_order(roll, 0.0, tau), thrust,
                         9.81 - 24.5 * _first_order(thrust, 0.0, 0.01))
        lag = (2 / 20.0 + found.attitude_time_constant_s + found.thrust_time_constant_s
           + max(found.attitude_delay_s, found.thrust_delay_s))
        wc, wo = bandwidths_for(found, 2.5, 20.0, 20.0, corner_ratio=1.26)
        assert wc > 2.5 and wo / wc == pytest.approx(16.0)
        if expect_capped:
            assert wc == pytest.approx(1.4 * 2.5)
        else:
            assert wc * 1.26 * lag == pytest.approx(0.79, rel=1e-6) and wc < 1.4 * 2.5


def _found(tau_att: float, d_att: float) -> Identified:
    return Identified(tau_att, d_att, 0.03, 0.02, 0.4, 0.99, 0.99)


def test_the_reference_model_follows_the_vehicles_own_attitude_lag_between_the_default_and_its_cap():
    # its lag 2/w_r at an eighth of the vehicle's tau + d: 16 / (tau + d)
    assert reference_bandwidth_for(_found(0.30, 0.10), 20.0) == pytest.approx(40.0, rel=1e-12)
    assert reference_bandwidth_for(_found(0.20, 0.10), 20.0) == pytest.approx(16.0 / 0.3, rel=1e-12)
    assert reference_bandwidth_for(_found(0.02, 0.01), 20.0) == 60.0  # a stiff vehicle: the cap
    assert reference_bandwidth_for(_found(0.0, 0.0), 20.0) == 60.0
    assert reference_bandwidth_for(_found(0.80, 0.20), 20.0) == 20.0  # a sluggish one keeps the default
    assert reference_bandwidth_for(_found(0.02, 0.01), 80.0) == 80.0  # a user's faster default is kept


def test_tuned_flies_the_identified_reference_bandwidth_and_counts_its_lag():
    base = load_companion(None)
    zoo = load_zoo("os4")
    found = identify_vehicle(zoo, companion_for(zoo, base))
    cfg = tuned(companion_for(zoo, base), found)
    wr = cfg.controller.limits.attitude_reference_rad_s
    assert wr == pytest.approx(reference_bandwidth_for(found, base.controller.limits.attitude_reference_rad_s))
    assert wr > base.controller.limits.attitude_reference_rad_s
    lag = 2 / wr + found.attitude_time_constant_s + found.thrust_time_constant_s + max(found.attitude_delay_s,
                                                                                     found.thrust_delay_s)
    ratio = corner_crossover_ratio(base.controller.position_xy.gains, (0.8, 1.25), (0.8, 1.25), (0.5, 1.25))
    assert cfg.controller.position_xy.omega_c_rad_s * ratio * lag == pytest.approx(0.79, rel=1e-6)
    assert f"attitude_reference_rad_s = {wr:.2f}" in overlay_toml(cfg)


def test_the_vertical_loop_follows_the_thrusts_own_lag_between_its_cap_and_the_observer_at_twelve_omega_c():
    slow = Identified(0.34, 0.195, 0.08, 0.09, 0.6, 0.99, 0.99)  # heavy_550: 80 ms motors, 90 ms round trip
    wc, wo = vertical_bandwidths_for(slow, 3.0, 18.0, corner_ratio=1.26)
    assert wc == pytest.approx(0.4 / 0.17 / 1.26, rel=1e-12) and wc < 3.0
    assert wo == pytest.approx(12.0 * wc, rel=1e-12)
    stiff = Identified(0.02, 0.01, 0.011, 0.015, 0.3, 0.99, 0.99)  # racer_250
    assert vertical_bandwidths_for(stiff, 3.0, 18.0, corner_ratio=1.26) == pytest.approx((4.2, 50.4), rel=1e-12)
    assert vertical_bandwidths_for(Identified(0.02, 0.0, 0.0, 0.0, 0.3, 0.9, 0.9), 3.0, 18.0)[0] == pytest.approx(4.2)
    # tuned flies them, and the overlay carries them back into a config
    base = load_companion(None)
    zoo = load_zoo("heavy_550")
    found = identify_vehicle(zoo, companion_for(zoo, base))
    cfg = tuned(companion_for(zoo, base), found)
    ratio = corner_crossover_ratio(base.controller.position_z.gains, (0.8, 1.25), (0.8, 1.25), (0.5, 1.25))
    z = cfg.controller.position_z
    assert z.omega_c_rad_s * ratio * (found.thrust_time_constant_s + found.thrust_delay_s) == pytest.approx(0.4)
    assert z.omega_o_rad_s == pytest.approx(12.0 * z.omega_c_rad_s)
    assert f"[controller.position_z]\nomega_c_rad_s = {z.omega_c_rad_s:.3f}" in overlay_toml(cfg)


def test_an_identification_hover_stepped_unevenly_is_fitted_on_the_vehicles_clock():
    """Over a link in lockstep the loop's steps come 8 and 12 ms apart (a 4 ms lockstep period, 100 Hz
    telemetry): resampled onto the vehicle's clock the fit recovers the loop (0.1 s after 0.05 s)."""
    from companion.flight.identification import IdentificationRun

    run = IdentificationRun(Excitation(), settle_s=0.0)
    tau, delay, h = 0.1, 0.05, 0.001
    fine_t = np.arange(0.0, 7.5, h)
    cmd_fine = np.zeros_like(fine_t)  # the roll sent, held between steps
    roll = np.zeros_like(fine_t)
    t, k, sent = 0.0, 0, 0.0
    step_times = []
    while t < 7.4:
        step_times.append(t)
        t += 0.008 if k % 2 == 0 else 0.012
        k += 1
    j = 0
    for i, ti in enumerate(fine_t[1:], start=1):
        if j < len(step_times) and ti >= step_times[j]:
            meas = roll[i - 1]
            sent, _ = run.step(step_times[j], 0.0, 0.4, meas, 0.0)
            j += 1
        cmd_fine[i] = sent
        lagged = cmd_fine[max(0, i - int(round(delay / h)))]
        roll[i] = roll[i - 1] + h / tau * (lagged - roll[i - 1])
    # the thrust doublet is open loop too: a vertical speed that answers it at once (the roll is checked)
    dts = np.diff(np.asarray(run.t_s), prepend=run.t_s[0])
    run.vz = list(-24.5 * np.cumsum((np.asarray(run.thrust_cmd) - 0.4) * dts))
    found = run.result(0.01)
    assert found.attitude_time_constant_s + found.attitude_delay_s == pytest.approx(tau + delay + 0.01, abs=0.02)
    assert found.attitude_r2 > 0.98


def test_a_vehicle_that_strays_during_the_excitation_gets_its_controller_back_and_a_refusal():
    """Open-loop doublets hold nothing: a vehicle that moves more than MAX_EXCURSION_M from where it was when an
    open-loop doublet began ends the excitation there (what the controller asks goes out unchanged from that
    step) and the fit is refused with the distance. Wander while the controller holds the vehicle (a slow
    integral in a steady wind, a cautious loop in gusts) is the controller's, not counted."""
    from companion.flight.identification import MAX_EXCURSION_M, IdentificationRun

    ex = Excitation()
    run = IdentificationRun(ex, settle_s=0.0)
    t_doublet = ex.roll_start_s + 0.1
    assert run.step(0.0, 0.01, 0.4, 0.0, 0.0, (0.0, 0.6, 0.0)) == (0.01, 0.4)
    assert run.step(t_doublet - 0.2, 0.01, 0.4, 0.0, 0.0, (0.0, 1.9, 0.0)) == (0.01, 0.4)  # closed loop: held from here
    # the roll doublet opens the roll alone (held from the step before, plus the pulse); the thrust stays closed
    assert run.step(t_doublet, 0.015, 0.45, 0.0, 0.0, (0.0, 0.9, 0.0)) == (pytest.approx(0.01 + ex.roll_rad), 0.45)
    moved = (0.0, 0.9 + MAX_EXCURSION_M + 0.01, 0.0)
    assert run.step(t_doublet + 0.01, 0.02, 0.41, 0.0, 0.0, moved) == (0.02, 0.41)
    t_thrust = ex.thrust_start_s + 0.1  # no later doublet either
    assert run.step(t_thrust, 0.03, 0.42, 0.0, 0.0, (0.0, 0.0, 0.0)) == (0.03, 0.42)
    with pytest.raises(IdentificationError, match=r"moved 0\.51 m during an open-loop doublet") as exc:
        run.result(0.01)
    assert not isinstance(exc.value, ThrustNotIdentified)  # the roll doublet itself was cut: nothing to fit


def test_a_guard_tripped_by_the_thrust_doublet_keeps_the_attitude_fitted_before_it():
    """In the mission's air the roll doublet is closed loop and done 1.9 s before the thrust doublet opens; a
    gust that carries the vehicle past the guard during the thrust doublet costs the thrust alone: refused as
    ThrustNotIdentified with the attitude's τ and dead time (the vehicle's: 0.1 s after 0.04 s), on which
    the flight retunes its horizontal loop."""
    from companion.flight.identification import MAX_EXCURSION_M, IdentificationRun

    run = IdentificationRun.in_flight()
    ex = run.ex
    k_delay, a = 4, 1.0 - math.exp(-DT / 0.1)
    sent: list[float] = []
    roll = 0.0
    for i in range(int(run.segment_s / DT)):
        t = i * DT
        t_ex = t - run.settle_s
        away = MAX_EXCURSION_M + 0.1 if t_ex > ex.thrust_start_s + 0.1 else 0.0  # the gust, mid-doublet
        cmd, _ = run.step(t, 0.0, 0.4, roll, 0.0, (0.0, away, 0.0))
        sent.append(cmd)
        roll += a * ((sent[-1 - k_delay] if len(sent) > k_delay else 0.0) - roll)
    assert run.strayed is not None
    with pytest.raises(ThrustNotIdentified, match=r"moved 0\.60 m during an open-loop doublet") as exc:
        run.result(DT)
    tau, delay, r2 = exc.value.attitude
    assert tau == pytest.approx(0.1, rel=0.15) and delay == pytest.approx(0.04, abs=0.011) and r2 > 0.98
    with pytest.raises(IdentificationError, match="excitation too small"):  # a roll that never moved
        identify_attitude(DT, np.zeros(300), np.zeros(300))


def test_an_attitude_that_fits_and_a_thrust_that_does_not_says_so_with_the_attitude():
    """The in-flight fit whose velocity does not answer the thrust doublet (gusts, noise) but whose roll
    answers its doublet: refused as ThrustNotIdentified, carrying the attitude's τ and dead time, on which the
    flight retunes its horizontal loop alone."""
    from companion.flight.identification import IdentificationRun

    run = IdentificationRun.in_flight()
    ex = run.ex
    t = np.arange(0.0, ex.duration_s, DT)
    roll = np.array([ex.roll_offset(x) for x in t])
    thrust = 0.4 * np.array([ex.thrust_factor(x) for x in t])
    vz = np.random.default_rng(5).normal(0.0, 0.3, len(t) + 1)  # gusts: nothing of the doublet in it
    i0 = int(round((ex.thrust_start_s - 0.3) / DT))
    i1 = int(round((ex.thrust_start_s + 2 * ex.pulse_s + 0.5) / DT))
    with pytest.raises(ThrustNotIdentified) as exc:
        identify_in_flight(DT, roll, _first_order(roll, 0.04, 0.1), thrust, vz, (i0, i1), run.thrust_drift_order)
    tau, delay, r2 = exc.value.attitude
    assert tau == pytest.approx(0.1, rel=0.1) and delay == pytest.approx(0.04, abs=0.011) and r2 > 0.98


def test_a_measured_link_round_trip_replaces_the_thrust_fits_dead_time_and_keeps_its_whole_lag():
    """The thrust fit's dead time stands for the link's round trip until TIMESYNC measured it; measured, the
    round trip is split evenly both ways and the thrust's time constant keeps the fit's whole lag
    (``τ_T + d_T``, the part of the fit that is well determined), never below 0. The attitude is the fit's."""
    import dataclasses

    fit = Identified(0.097, 0.05, 0.019, 0.010, 0.32, 0.98, 0.99)  # os4 in 1 cm/s of velocity noise
    plain = fit.response()
    assert plain.setpoint_delay_s == plain.telemetry_delay_s == pytest.approx(0.005)
    assert plain.thrust_time_constant_s == pytest.approx(0.019)
    none = dataclasses.replace(fit, link_round_trip_s=0.0).response()  # os4 has no link delay
    assert none.setpoint_delay_s == none.telemetry_delay_s == 0.0
    assert none.thrust_time_constant_s == pytest.approx(0.029)
    assert (none.attitude_time_constant_s, none.attitude_delay_s) == (0.097, 0.05)
    long = dataclasses.replace(fit, link_round_trip_s=0.08).response()  # more link than the fit's whole lag
    assert long.setpoint_delay_s == long.telemetry_delay_s == pytest.approx(0.04)
    assert long.thrust_time_constant_s == 0.0


def test_a_retune_on_the_attitude_alone_takes_the_measured_link_too():
    """A thrust fit refused leaves the vertical loop as cautious as the slowest vehicle's; its link is the
    measured round trip when there is one (os4's 0 ms, not the slowest vehicle's 45 ms each way, which would
    shift the reference of a 1 m/s helix 45 mm)."""
    from companion.flight.identification import SLOWEST_RESPONSE, tuned_on_attitude

    base = load_companion(None)
    blind = tuned_on_attitude(base, (0.097, 0.05, 0.99), base.thrust_map).controller.response
    assert blind.setpoint_delay_s == blind.telemetry_delay_s == pytest.approx(0.5 * SLOWEST_RESPONSE.thrust_delay_s)
    seen = tuned_on_attitude(base, (0.097, 0.05, 0.99), base.thrust_map, 0.0).controller.response
    assert seen.setpoint_delay_s == seen.telemetry_delay_s == 0.0
    assert seen.thrust_time_constant_s == pytest.approx(SLOWEST_RESPONSE.thrust_time_constant_s
                                                        + SLOWEST_RESPONSE.thrust_delay_s)
    assert (seen.attitude_time_constant_s, seen.attitude_delay_s) == (0.097, 0.05)


def test_the_cautious_config_keeps_the_slower_observer_and_an_identified_one_gets_the_faster():
    """An unknown vehicle takes off with its horizontal observer at 12 ω_c (the response is a guess); once the
    response is measured (whole, or the attitude alone) the observer runs at 16 ω_c."""
    from companion.flight.identification import SLOWEST_RESPONSE, cautious, tuned, tuned_on_attitude

    base = load_companion(None)
    attitude_fit = tuned_on_attitude(base, (0.097, 0.05, 0.99), base.thrust_map, 0.0)
    slow, fast, attitude_only = (c.controller.position_xy
                                 for c in (cautious(base), tuned(base, SLOWEST_RESPONSE), attitude_fit))
    for xy, ratio in ((slow, 12.0), (fast, 16.0), (attitude_only, 16.0)):
        assert xy.omega_o_rad_s == pytest.approx(ratio * xy.omega_c_rad_s, rel=1e-12)
    assert slow.omega_c_rad_s == fast.omega_c_rad_s and slow.omega_o_rad_s < fast.omega_o_rad_s


def test_a_response_that_leaves_the_link_unknown_takes_the_measured_round_trip_split_evenly():
    """What `companion fly` does before take-off with the TIMESYNC round trip, and the offline split
    simulator with its zoo link's: only delays left at 0 with the compensation on are taken, the round trip
    halved each way; configured delays, compensation off, or nothing usable measured leave the response as
    it is."""
    unknown = ResponseConfig()
    assert unknown.link_unknown
    taken = unknown.with_measured_link(0.04)
    assert taken.setpoint_delay_s == taken.telemetry_delay_s == pytest.approx(0.02)
    assert taken.round_trip_s == pytest.approx(0.04) and not taken.link_unknown
    assert dataclasses.replace(taken, setpoint_delay_s=0.0, telemetry_delay_s=0.0) == unknown  # nothing else moved
    configured = ResponseConfig(setpoint_delay_s=0.01)
    assert configured.with_measured_link(0.04) is configured
    off = ResponseConfig(compensate_latency=False)
    assert off.with_measured_link(0.04) is off
    for bad in (None, 0.0, -0.01, math.nan, math.inf):
        assert unknown.with_measured_link(bad) is unknown
    huge = unknown.with_measured_link(5.0)  # held within what the config's schema allows each way
    assert huge.setpoint_delay_s == huge.telemetry_delay_s == MAX_ONE_WAY_DELAY_S

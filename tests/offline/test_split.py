"""The thrust-attitude controller behind vehicles' own attitude loops (the zoo, offline): the regression
that failed (observer-based controllers limit-cycling on a calm circle), ξ̂ against the force applied, and
the zoo's bad input. Bounds come from each vehicle's loop, not from a tuned run."""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import CompanionConfig, load_companion
from companion.guidance.trajectory import TrajectoryConfig
from companion.offline.split import companion_for, simulate_split
from mavlink_bridge.common.records import Metrics
from mavlink_bridge.common.schema import ConfigError
from sitl.physics.disturbance import DisturbanceConfig
from sitl.scenario import PayloadConfig, ScenarioConfig
from sitl.zoo import ZooVehicle, load_zoo

pytestmark = pytest.mark.slow  # closed-loop flights of 12-20 simulated seconds

REPO = Path(__file__).resolve().parents[2]
CIRCLE = TrajectoryConfig(kind="circle", radius_m=1.0, period_s=6.0, ramp_s=2.0, altitude_m=2.0)
HOVER = TrajectoryConfig(kind="hover", altitude_m=2.0)
G = 9.81


def _config(zoo: ZooVehicle, kind: str, observer_input: str = "auto") -> CompanionConfig:
    cfg = companion_for(zoo, load_companion(None))  # only the mass and the thrust map changed
    return dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller.with_kind(kind),
                                                                     observer_input=observer_input))


def _wind(zoo: ZooVehicle) -> tuple[DisturbanceConfig, ...]:
    return (DisturbanceConfig(kind="constant", axis="north", value=0.15 * zoo.vehicle.mass_kg * G),)


def _lag_s(zoo: ZooVehicle, cfg: CompanionConfig) -> float:
    """The loop's lag from virtual control to realised acceleration: the attitude reference model
    (2/ω_r), the vehicle's attitude loop (1/attitude_p), its motors and the link's round trip."""
    return (2.0 / cfg.controller.limits.attitude_reference_rad_s + 1.0 / zoo.autopilot.attitude_p[0]
            + zoo.vehicle.motor_time_constant_s + zoo.transport.setpoint_delay_s + zoo.transport.telemetry_delay_s)


@pytest.mark.parametrize("name", ["racer_250", "px4_330"])  # stiff (35 rad/s) and sluggish (PX4's 0.25 s)
@pytest.mark.parametrize("kind", ["ladrc", "bsnn"])
def test_a_calm_circle_and_a_wind_hover_within_the_loops_bound_and_no_limit_cycle(name, kind):
    zoo = load_zoo(name)
    cfg = _config(zoo, kind)
    kp = cfg.controller.position_xy.gains[0]
    omega = 2 * math.pi / CIRCLE.period_s
    # a lag T turns the centripetal acceleration by ω T: an along-track acceleration ω³ r T, held by k_p e
    bound = 2.0 * omega ** 3 * CIRCLE.radius_m * _lag_s(zoo, cfg) / kp
    m = simulate_split(zoo, cfg, ScenarioConfig(duration_s=12.0), CIRCLE).metrics
    assert m["rmse_position_m"] < bound, (m["rmse_position_m"], bound)
    tilt_needed = math.degrees(math.atan(omega ** 2 * CIRCLE.radius_m / G))
    assert m["tilt_max_deg"] < 2.5 * tilt_needed and (m["rotor_saturation_fraction"] or 0.0) < 0.01  # no limit cycle
    res = simulate_split(zoo, cfg, ScenarioConfig(duration_s=12.0, disturbance=_wind(zoo)), HOVER)
    # the wind's own transient: F/m through the loop, corrected at ω_c; then the observer holds it
    assert res.metrics["rmse_position_m"] < 0.15 * G / kp
    thrust = res.log["thrust_cmd_n"][400:] / (zoo.vehicle.mass_kg * G)
    assert thrust.std() < 0.02 and (res.metrics["rotor_saturation_fraction"] or 0.0) < 0.01


def test_the_commanded_observer_input_is_the_regression_it_limit_cycles_behind_a_sluggish_loop():
    zoo = load_zoo("px4_330")
    m = simulate_split(zoo, _config(zoo, "ladrc", "commanded"), ScenarioConfig(duration_s=12.0), CIRCLE).metrics
    assert m["tilt_max_deg"] > 30.0 and m["rmse_position_m"] > 0.1  # what the issue measured; "auto" fixes it


@pytest.mark.parametrize("name", ["racer_250", "px4_330"])
@pytest.mark.parametrize("observer_input", ["attitude", "accelerometer"])
def test_xi_hat_converges_to_the_applied_force_whatever_the_attitude_loops_lag(name, observer_input):
    zoo = load_zoo(name)
    res = simulate_split(zoo, _config(zoo, "ladrc", observer_input),
                         ScenarioConfig(duration_s=10.0, disturbance=_wind(zoo)), HOVER)
    xi = res.log["xi_hat"][-300:, 0]  # the last 3 s
    applied = 0.15 * G
    # drag at hover is nil, so the lumped disturbance is the wind itself; 3 % whatever the loop
    assert abs(xi.mean() - applied) < 0.03 * applied and xi.std() < 0.01 * applied


def test_the_accelerometer_input_reads_the_scenarios_accelerometer_noise_as_the_sitl_does():
    """Offline as over MAVLink, the accelerometer carries the scenario's noise (it once read the noise-free
    specific force offline, which flattered the accelerometer input): ξ̂ gets noisier with it."""
    from sitl.physics.disturbance import SensorNoiseConfig

    zoo = load_zoo("iris_450")
    spread = []
    for std in (0.0, 0.6):
        sc = ScenarioConfig(duration_s=6.0, disturbance=_wind(zoo), sensor_noise=SensorNoiseConfig(accel_m_s2=std))
        xi = simulate_split(zoo, _config(zoo, "ladrc", "accelerometer"), sc, HOVER).log["xi_hat"][-200:, 0]
        spread.append(float(xi.std()))
    assert spread[1] > 3.0 * spread[0] + 0.01, spread


def test_the_commanded_inputs_xi_hat_carries_the_loops_lag():
    """With the commanded input, ξ̂ also holds what the lag withheld: its error grows with the lag."""
    errs = []
    for name in ("racer_250", "px4_330"):
        zoo = load_zoo(name)
        m = simulate_split(zoo, _config(zoo, "ladrc", "commanded"), ScenarioConfig(duration_s=8.0), CIRCLE).metrics
        errs.append(m["disturbance_estimate_rmse"]["x"])
    assert errs[1] > 3 * errs[0], errs


def test_the_same_seed_gives_the_same_flight():
    zoo = load_zoo("iris_450")
    sc = ScenarioConfig(duration_s=4.0, seed=5, disturbance=(
        DisturbanceConfig(kind="turbulence", axis="east", value=2.0, tau_s=0.5),))
    a, b = (simulate_split(zoo, _config(zoo, "bsnn"), sc, CIRCLE) for _ in range(2))
    assert np.array_equal(a.log["position_ned_m"], b.log["position_ned_m"])


@pytest.mark.parametrize("old,new,key", [
    ("motor_time_constant_s = 0.03", "motor_time_constant_s = -0.01", "vehicle.motor_time_constant_s"),
    ("rotor_speed_max_rad_s = 400.0", "rotor_speed_max_rad_s = 150.0", "vehicle.rotor_speed_max_rad_s"),  # T/W < 1
])
def test_an_impossible_zoo_file_is_refused_with_the_key(tmp_path, old, new, key):
    bad = tmp_path / "bad.toml"
    text = (REPO / "configs" / "zoo" / "os4.toml").read_text()
    assert old in text
    bad.write_text(text.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_zoo(str(bad))
    assert err.value.key == key and err.value.file == str(bad)
    for cli in (["sitl.cli", "run", "--zoo", str(bad), "--duration", "1"],
                ["companion.cli", "sim", "--zoo", str(bad), "--duration", "1"]):
        r = subprocess.run([sys.executable, "-m", *cli], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and key in r.stderr and str(bad) in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("kind", ["ladrc", "bsnn"])
def test_px4_dropping_the_rates_is_made_up_by_the_fold_into_the_attitude(kind, monkeypatch):
    """PX4 drops SET_ATTITUDE_TARGET's roll and pitch rates (the SITL's PX4 personality too); the companion
    turns the attitude setpoint by them over 1/6.5 s instead, which for the os4's P loop (6.5 /s, PX4's
    default) asks for the same rate. Without the fold the defaults' observer loop runs without that
    feed-forward and oscillates in wind (over MAVLink: bsnn 0.56 m on the disturbed helix, 2x pid)."""
    import companion.flight.profiles as profiles

    zoo = load_zoo("os4")
    assert zoo.autopilot.personality == "px4" and zoo.autopilot.attitude_p[0] == pytest.approx(6.5)
    wind = ScenarioConfig(duration_s=12.0, disturbance=_wind(zoo))
    folded = simulate_split(zoo, _config(zoo, kind), wind, HOVER).metrics
    monkeypatch.setattr(profiles, "fold_roll_pitch_rates", lambda q, rates, lead: q)
    dropped = simulate_split(zoo, _config(zoo, kind), wind, HOVER).metrics
    assert folded["rmse_position_m"] < 0.5 * dropped["rmse_position_m"], (folded, dropped)


def test_the_fold_flies_px4_as_arducopter_flies_with_the_rates():
    """The same os4 behind PX4 (rates dropped, the companion's fold over 1/6.5 s) and behind ArduCopter (the
    rates taken as a feed-forward): for a P attitude loop of 6.5 /s the two ask for the same rate, so the
    flights agree (and ArduCopter, started in the air, does not sit out its arming delay and spool-up)."""
    px4 = load_zoo("os4")
    ardu = dataclasses.replace(px4, autopilot=dataclasses.replace(px4.autopilot, personality="ardupilot"))
    wind = ScenarioConfig(duration_s=12.0, disturbance=_wind(px4))
    for scenario, trajectory in ((ScenarioConfig(duration_s=12.0), CIRCLE), (wind, HOVER)):
        rmse = [simulate_split(z, _config(z, "bsnn"), scenario, trajectory).metrics["rmse_position_m"]
                for z in (px4, ardu)]
        assert rmse[0] == pytest.approx(rmse[1], rel=0.05), rmse
        assert rmse[0] < 0.02, rmse


def test_the_identified_vertical_loop_takes_a_payload_behind_slow_motors_and_a_long_link():
    """heavy_550 (80 ms motors, 40 ms each way) picks up a quarter of its mass while hovering. After its
    identification hover the vertical loop flies within the thrust's lag (vertical_bandwidths_for): the
    observer-based loop beats pid at the same bandwidths by 45 % or more. (Its start, too: the observer once
    read the hover as held up by g.)"""
    from companion.offline.split import identify_vehicle, tuned

    zoo = load_zoo("heavy_550")
    plain = companion_for(zoo, load_companion(None))
    flown = tuned(plain, identify_vehicle(zoo, plain))
    z = flown.controller.position_z
    assert z.omega_c_rad_s < plain.controller.position_z.omega_c_rad_s  # a 0.17 s lag: slower than the default
    m = zoo.vehicle.mass_kg
    scenario = ScenarioConfig(duration_s=12.0, payload=PayloadConfig(0.25 * m, 4.0))

    def fly(cfg: CompanionConfig, kind: str) -> Metrics:
        cfg = dataclasses.replace(cfg, controller=cfg.controller.with_kind(kind))
        return simulate_split(zoo, cfg, scenario, HOVER).metrics

    rmse = {k: fly(flown, k)["rmse_position_m"] for k in ("pid", "bsnn")}
    assert rmse["bsnn"] < 0.55 * rmse["pid"], rmse
    start = simulate_split(zoo, dataclasses.replace(flown, controller=flown.controller.with_kind("ladrc")),
                           ScenarioConfig(duration_s=3.0), HOVER).log
    assert np.abs(start["position_ned_m"][:, 2] + 2.0).max() < 0.06  # it dropped 0.11 m (0.040 m now: ω_c_z 1.85)


def _heavy_550_on_a_thrust_lag_read_short(factor: float) -> tuple[ZooVehicle, CompanionConfig, CompanionConfig]:
    """heavy_550, its config as its identification hover tunes it, and as it tunes it with the thrust's lag and
    dead time read at ``factor`` of what the hover measured."""
    from companion.offline.split import identify_vehicle, tuned

    zoo = load_zoo("heavy_550")
    plain = companion_for(zoo, load_companion(None))
    found = identify_vehicle(zoo, plain)
    short = dataclasses.replace(found, thrust_time_constant_s=factor * found.thrust_time_constant_s,
                                thrust_delay_s=factor * found.thrust_delay_s)
    return zoo, tuned(plain, found), tuned(plain, short)


@pytest.mark.parametrize("kind", ["ladrc", "bsnn"])
def test_the_vertical_loop_survives_a_thrust_lag_read_a_quarter_short(kind):
    """The in-flight fit in turbulence reads heavy_550's thrust lag up to 23 % short (0.131 s over MAVLink
    against the dedicated hover's 0.171 s). Tuned on that reading, the observer-based vertical loop must still
    not limit-cycle: in a calm hover, after the transient, the thrust varies by under 2 % of the weight and the
    height by under 5 mm. (At the earlier margin 0.6, ω_c 3.6 and ω_o 43: 12 N of thrust std on a 27 N vehicle.)"""
    zoo, identified, flown = _heavy_550_on_a_thrust_lag_read_short(0.77)
    assert flown.controller.position_z.omega_c_rad_s > identified.controller.position_z.omega_c_rad_s
    log = simulate_split(zoo, dataclasses.replace(flown, controller=flown.controller.with_kind(kind)),
                         ScenarioConfig(duration_s=12.0), HOVER).log
    after = np.asarray(log["t_s"]) > 6.0
    weight_n = zoo.vehicle.mass_kg * zoo.vehicle.gravity_m_s2
    assert np.std(np.asarray(log["thrust_cmd_n"])[after]) < 0.02 * weight_n
    assert np.std(np.asarray(log["position_ned_m"])[after, 2]) < 0.005


def test_a_vertical_loop_too_fast_for_the_thrust_falls_back_on_its_vertical_limit_cycle():
    """heavy_550 tuned on a thrust lag read 0.6 of what its hover measured (ω_c_z 3.2 against 1.9): in a calm
    hover `ladrc`'s vertical loop swings between its ±6 m/s² (the thrust 0.39-1.61 of the weight, level; the
    tilt guard alone never tripped, and the thrust's std over the last 9 s was 0.14 of the weight). The guard
    trips on the vertical, once, and the cautious vertical loop holds the thrust within 2 % of the weight over
    the last 5 s. With the guard off the swing goes on."""
    zoo, _, flown = _heavy_550_on_a_thrust_lag_read_short(0.6)
    flown = dataclasses.replace(flown, controller=flown.controller.with_kind("ladrc"))
    weight_n = zoo.vehicle.mass_kg * zoo.vehicle.gravity_m_s2
    scenario = ScenarioConfig(duration_s=15.0)
    res = simulate_split(zoo, flown, scenario, HOVER)
    m = res.metrics
    assert m["limit_cycles"] == 1 and m["limit_cycle_axis"] == "vertical" and m["limit_cycle_fallback"], m
    tripped_s = m["limit_cycle_s"]
    assert tripped_s is not None and 3.0 <= tripped_s < 9.0, tripped_s
    last = np.asarray(res.log["t_s"]) > 10.0
    assert np.std(np.asarray(res.log["thrust_cmd_n"])[last]) < 0.02 * weight_n
    off = simulate_split(zoo, _unguarded(flown), scenario, HOVER)
    assert off.metrics["limit_cycle_s"] is None
    assert np.std(np.asarray(off.log["thrust_cmd_n"])[last]) > 0.1 * weight_n


def test_a_vertical_swing_at_one_thrust_limit_with_a_payload_falls_back_too():
    """The same heavy_550 under `ladrc` picking up a quarter of its mass at 3 s: ξ̂ holds the payload's weight
    and the thrust swings between 0.68 and 1.61 of the (unladen) weight, at the upward limit and never the
    downward one (guarded only on both limits, it never tripped, the thrust's std over the last 5 s 0.35 of the
    weight). The guard trips on the vertical within a window of the pick-up, and the cautious vertical loop
    holds the laden hover's thrust within 2 % of the weight over the last 5 s; unguarded the swing goes on."""
    from sitl.physics.disturbance import PayloadConfig

    zoo, _, flown = _heavy_550_on_a_thrust_lag_read_short(0.6)
    flown = dataclasses.replace(flown, controller=flown.controller.with_kind("ladrc"))
    weight_n = zoo.vehicle.mass_kg * zoo.vehicle.gravity_m_s2
    scenario = ScenarioConfig(duration_s=15.0, payload=PayloadConfig(0.25 * zoo.vehicle.mass_kg, 3.0))
    res = simulate_split(zoo, flown, scenario, HOVER)
    m = res.metrics
    assert m["limit_cycles"] == 1 and m["limit_cycle_axis"] == "vertical" and m["limit_cycle_fallback"], m
    tripped_s = m["limit_cycle_s"]
    assert tripped_s is not None and 3.0 < tripped_s < 6.0, tripped_s
    last = np.asarray(res.log["t_s"]) > 10.0
    assert np.std(np.asarray(res.log["thrust_cmd_n"])[last]) < 0.02 * weight_n
    off = simulate_split(zoo, _unguarded(flown), scenario, HOVER)
    thrust_off = np.asarray(off.log["thrust_cmd_n"])[np.asarray(off.log["t_s"]) > 5.0]
    assert thrust_off.min() > 0.6 * weight_n  # the swing's bottom is far above the downward limit (0.39)
    assert np.std(thrust_off[-500:]) > 0.1 * weight_n


@pytest.mark.parametrize("name", ["heavy_550", "racer_250"])
def test_the_cautious_config_an_unknown_vehicle_takes_off_on_flies_the_slowest_and_a_stiff_one(name):
    """What `fly --identify` takes off and identifies on before it knows the vehicle: the defaults tuned for the
    zoo's slowest (heavy_550's measured response), the thrust map kept. The defaults themselves limit-cycle
    behind heavy_550's 0.3 s loop and 80 ms link (rotors saturated half the time); the cautious config holds
    it in a steady wind, and the stiff racer_250 too, with no limit cycle."""
    from companion.flight.identification import cautious

    zoo = load_zoo(name)
    plain = _config(zoo, "bsnn")
    scenario = ScenarioConfig(duration_s=12.0, disturbance=_wind(zoo))
    res = simulate_split(zoo, cautious(plain), scenario, HOVER)
    assert res.metrics["rmse_position_m"] < 0.1 and (res.metrics["rotor_saturation_fraction"] or 0.0) < 0.01
    thrust = res.log["thrust_cmd_n"][400:] / (zoo.vehicle.mass_kg * G)
    assert thrust.std() < 0.03
    if name == "heavy_550":  # the regression: the defaults on the slowest vehicle, their limit-cycle guard off
        m = simulate_split(zoo, _unguarded(plain), scenario, HOVER).metrics
        assert (m["rotor_saturation_fraction"] or 0.0) > 0.2


def _unguarded(cfg: CompanionConfig) -> CompanionConfig:
    return dataclasses.replace(cfg, limit_cycle=dataclasses.replace(cfg.limit_cycle, enabled=False))


@pytest.mark.parametrize("kind", ["pid", "bsnn"])
def test_the_defaults_limit_cycling_behind_the_slowest_vehicle_fall_back_to_the_cautious_loop(kind):
    """heavy_550 on the defaults in the zoo's steady wind: the position loop swings between its tilt limits
    (guard off: 50-51° of tilt, the rotors saturated 41 % (pid) and 64 % (bsnn) of the time); the guard trips
    within its first window and a half (3.0 s today) and the flight goes on on the cautious bandwidths, which
    hold the vehicle: the last 8 s within 15° of tilt and the rotors free (bsnn within 0.15 m), the whole run
    under half the unguarded error (bsnn 0.55 against 2.56 m, pid 0.93 against 2.33 m). No other zoo flight,
    on the defaults or identified, trips it (docs/controller.md)."""
    zoo = load_zoo("heavy_550")
    plain = _config(zoo, kind)
    scenario = ScenarioConfig(duration_s=20.0, disturbance=_wind(zoo))
    res = simulate_split(zoo, plain, scenario, HOVER)
    off = simulate_split(zoo, _unguarded(plain), scenario, HOVER).metrics
    m = res.metrics
    assert m["limit_cycle_fallback"] and m["limit_cycles"] == 1 and m["limit_cycle_s"] is not None
    assert 3.0 <= m["limit_cycle_s"] < 4.5, m["limit_cycle_s"]
    assert off["limit_cycle_s"] is None and (off["rotor_saturation_fraction"] or 0.0) > 0.2
    assert m["rmse_position_m"] < 0.5 * off["rmse_position_m"], (m["rmse_position_m"], off["rmse_position_m"])
    last = np.asarray(res.log["t_s"]) > 12.0
    error_m = np.linalg.norm(res.log["position_ned_m"][last] - res.log["reference_ned_m"][last], axis=1)
    euler = res.log["euler_rad"][last]
    tilt_deg = np.degrees(np.arccos(np.cos(euler[:, 0]) * np.cos(euler[:, 1])))
    assert tilt_deg.max() < 15.0, tilt_deg.max()
    # the observer cancels the wind; pid's integrator, at the cautious ω_c, is still winding in (0.71 m)
    assert error_m.max() < (0.15 if kind == "bsnn" else 1.0), error_m.max()
    assert not res.log["mixer_saturated"][last].any()


@pytest.mark.parametrize("name", ["px4_330", "heavy_550"])  # PX4's default loop, and the sluggish one
def test_a_weak_motor_is_where_the_gain_networks_earn_their_place(name):
    """configs/scenarios/zoo_motor_fault.toml: hovering after identification, rotor 1 loses 20 % of its thrust
    (ArduPilot's SIM_ENGINE_MUL 0.8). The autopilot's rate integrator takes the torque up while the vehicle
    tilts away; the networks raise the gains with the error and bring it back sooner than ladrc at the same
    bandwidths (readme_zoo, 5 seeds: 0.79× on px4_330, 0.87× on heavy_550). Both keep it flying, upright:
    inside three quarters of the 35° tilt limit, unsaturated (heavy_550 leans 17–21° into the lost thrust on
    the bandwidths its hover now identifies, 14° on the slower ones it read before)."""
    from companion.offline.configs import load_scenario_with_reference
    from companion.offline.split import identify_vehicle, tuned

    zoo = load_zoo(name)
    plain = companion_for(zoo, load_companion(None))
    flown = tuned(plain, identify_vehicle(zoo, plain))
    scenario, reference = load_scenario_with_reference(REPO / "configs/scenarios/zoo_motor_fault.toml")
    assert scenario.motor_fault.rotor == 1 and scenario.motor_fault.thrust_factor == 0.8
    m = {k: simulate_split(zoo, dataclasses.replace(flown, controller=flown.controller.with_kind(k)), scenario,
                           reference).metrics for k in ("ladrc", "bsnn")}
    assert m["bsnn"]["rmse_position_m"] < 0.9 * m["ladrc"]["rmse_position_m"], m
    for k in m:
        tilt_limit_deg = flown.controller.limits.tilt_max_deg
        assert m[k]["tilt_max_deg"] < 0.75 * tilt_limit_deg and (m[k]["rotor_saturation_fraction"] or 0.0) < 0.01, \
            (k, m[k])
        assert m[k]["nan_events"] == 0

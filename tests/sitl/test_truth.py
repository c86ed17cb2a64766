"""The SITL's ground truth of a flight (``FlightTruth``): what tests and campaigns judge a flight by; and
weight-relative scenarios (one file for vehicles of any size)."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from sitl.autopilot.modes import AutopilotConfig
from sitl.physics.airframe import VehicleConfig
from sitl.scenario import ScenarioConfig
from sitl.simulation import SimulatedVehicle
from tests.sitl.conftest import REPO, free_udp_port


@pytest.mark.parametrize("model", ["rigid_body", "paper"])
def test_a_drop_is_one_touchdown_at_the_free_fall_speed(model):
    vehicle = VehicleConfig(model=model)
    sim = SimulatedVehicle(vehicle, AutopilotConfig(), ScenarioConfig(), position_ned_m=(0.0, 0.0, -3.0))
    sim.plant.rotors = [0.0] * 4  # disarmed in the air: it falls
    sim.advance(2.0)
    s = sim.truth_summary()
    expected = math.sqrt(2.0 * vehicle.gravity_m_s2 * 3.0)
    assert s["touchdown_count"] == 1 and s["on_ground"] and not s["armed"]
    # drag slows it a little; never faster than a vacuum (+ one physics step: contact is seen at its end)
    assert 0.95 * expected < s["max_touchdown_speed_m_s"] <= expected + vehicle.gravity_m_s2 / vehicle.physics_rate_hz
    assert s["touchdowns"][0]["t_s"] == pytest.approx(math.sqrt(2 * 3.0 / vehicle.gravity_m_s2), abs=0.05)
    assert s["max_altitude_m"] == pytest.approx(3.0) and s["airborne_s"] == pytest.approx(0.78, abs=0.05)
    json.dumps(s)  # JSON-ready


def test_distance_and_tilt_are_the_largest_seen():
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(), ScenarioConfig(), position_ned_m=(0.0, 0.0, -20.0))
    sim.plant.x[3], sim.plant.x[4] = 3.0, 4.0  # 5 m/s horizontally
    sim.plant.x[10] = 2.0  # rolling at 2 rad/s
    sim.advance(0.4)
    s = sim.truth_summary()
    assert 1.5 < s["max_distance_m"] <= 2.0 + 5.0 * 0.002  # ~5 m/s for 0.4 s (± one autopilot period), drag
    assert 20.0 < s["max_tilt_deg"] < 60.0, s  # ~2 rad/s for 0.4 s
    assert s["touchdown_count"] == 0 and not s["on_ground"]


def test_the_rotor_saturation_is_the_share_of_armed_periods_with_a_rotor_clipped():
    """What a campaign reads over MAVLink as ``truth_rotor_saturation_fraction`` (the companion cannot see it):
    armed and off the ground."""
    from mavlink_bridge.common.frames import quat_from_euler
    from mavlink_bridge.mavlink.modes import MavCmd, MavResult

    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(), ScenarioConfig(), position_ned_m=(0.0, 0.0, -30.0))
    ap = sim.autopilot
    level = (1.0, 0.0, 0.0, 0.0)

    def fly(q, thrust, seconds):
        for _ in range(round(seconds / 0.01)):
            ap.on_setpoint(sim.t, q, thrust, (0.0, 0.0, 0.0), 7)
            sim.advance(0.01)

    fly(level, ap.hover_thrust, 0.2)  # disarmed: the stream OFFBOARD needs
    assert sim.truth_summary()["rotor_saturation_fraction"] == 0.0  # no armed period yet
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, 6, 0)).result == MavResult.ACCEPTED
    ap.armed = True  # started in the air
    fly(level, ap.hover_thrust, 1.0)
    assert sim.truth_summary()["rotor_saturation_fraction"] == 0.0  # a level hover clips nothing
    fly(quat_from_euler(0.5, 0.0, 0.0), 1.0, 1.0)  # full thrust and a 29° roll demand: the torque clips
    f = sim.truth_summary()["rotor_saturation_fraction"]
    assert f == sim.flying_saturated_steps / sim.flying_steps and 0.3 < f <= 0.5 + 1e-9


def test_the_trajectory_is_the_true_position_at_every_period_on_the_simulators_clock():
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(), ScenarioConfig(), position_ned_m=(1.0, 2.0, -20.0),
                           record_trajectory=True)
    sim.plant.rotors = [0.0] * 4  # falling: the position changes every period
    sim.advance(0.1)
    tr = sim.truth.trajectory_arrays()
    assert tr["t_s"].shape == (50,) and tr["position_ned_m"].shape == (50, 3)  # 0.1 s at 500 Hz
    assert tr["t_s"][0] == pytest.approx(0.002) and tr["t_s"][-1] == pytest.approx(sim.t)
    assert list(tr["position_ned_m"][-1]) == list(sim.plant.x[:3])  # the state at the clock's time
    assert tr["position_ned_m"][-1][2] - tr["position_ned_m"][0][2] > 0.04  # ½ g t² ≈ 0.05 m down
    plain = SimulatedVehicle(VehicleConfig(), AutopilotConfig(), ScenarioConfig())
    plain.advance(0.1)
    assert plain.truth.trajectory_arrays()["t_s"].shape == (0,)  # kept only when asked


@pytest.mark.slow  # a SITL process
def test_sitl_run_writes_the_summary_and_the_trajectory_and_refuses_a_path_under_a_file(tmp_path):
    import numpy as np

    out, log = tmp_path / "truth.json", tmp_path / "truth_log"  # no .npz: the name is kept as given
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpin:127.0.0.1:{free_udp_port()}",
                        "--duration", "0.5", "--speed", "4", "--start-ned", "0,0,-1", "--log-level", "WARNING",
                        "--truth-summary", str(out), "--truth-log", str(log)], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    s = json.loads(out.read_text())
    assert s["touchdown_count"] == 1 and s["max_touchdown_speed_m_s"] > 3.0  # dropped from 1 m, disarmed
    with np.load(log) as tr:
        assert tr["position_ned_m"][0][2] == pytest.approx(-1.0, abs=0.01) and tr["position_ned_m"][-1][2] == 0.0
        assert tr["t_s"][-1] == pytest.approx(s["t_s"]) and np.all(np.diff(tr["t_s"]) > 0.0)
    (tmp_path / "file").write_text("x")
    for option in ("--truth-summary", "--truth-log"):
        bad = subprocess.run([sys.executable, "-m", "sitl.cli", "run", "--mavlink",
                              f"udpin:127.0.0.1:{free_udp_port()}", "--duration", "0.5", option,
                              str(tmp_path / "file" / "t")], cwd=REPO, capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and option in bad.stderr and "Traceback" not in bad.stderr, bad.stderr


def test_a_weight_relative_scenario_scales_forces_and_payload_to_the_vehicle():
    from sitl.physics.disturbance import DisturbanceConfig, PayloadConfig
    from sitl.scenario import load_scenario

    rel = ScenarioConfig(weight_relative=True, payload=PayloadConfig(0.25, 5.0), disturbance=(
        DisturbanceConfig(kind="constant", axis="north", value=0.15),
        DisturbanceConfig(kind="sinusoids", axis="down", amplitudes=(0.1, 0.2), frequencies_hz=(1.0, 2.0)),
        DisturbanceConfig(kind="constant", axis="roll", value=0.01)))
    for mass in (0.03, 2.5):
        s = rel.for_vehicle(mass, 9.81)
        assert not s.weight_relative and s.payload.mass_kg == pytest.approx(0.25 * mass)
        assert s.disturbance[0].value == pytest.approx(0.15 * mass * 9.81)
        assert s.disturbance[1].amplitudes == pytest.approx((0.1 * mass * 9.81, 0.2 * mass * 9.81))
        assert s.disturbance[2].value == 0.01  # a torque stays in N m
    absolute = ScenarioConfig(disturbance=rel.disturbance)
    assert absolute.for_vehicle(2.5, 9.81) is absolute
    # the SITL vehicle flies the scaled one: a 0.15 g wind pushes any vehicle at 0.15 g
    wind, _ = load_scenario(REPO / "configs" / "scenarios" / "zoo_hover_wind.toml")
    for mass in (0.03, 2.5):
        sim = SimulatedVehicle(VehicleConfig(mass_kg=mass), AutopilotConfig(), wind,
                               position_ned_m=(0.0, 0.0, -5.0))
        assert sim.scenario.disturbance[0].value == pytest.approx(0.15 * mass * sim.vehicle.gravity_m_s2)

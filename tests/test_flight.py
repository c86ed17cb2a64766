"""The companion flies over real UDP against the SITL in lockstep: missions, profiles, faults, records."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest

from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.modes import CopterMode
from mavlink_bridge.mavlink.wire import free_port
from mavlink_bridge.mavlink.wire import mavlink as M
from tests.flying import Flight, Relay, flight_overlay
from tests.sitl.conftest import REPO, free_udp_port

pytestmark = pytest.mark.slow  # flights of the companion against the SITL over UDP, each a subprocess pair


@pytest.fixture(scope="module")
def disturbed_flights(tmp_path_factory):
    """One lockstep flight of the helix mission under helix_disturbed per controller, same seeds."""
    out = {}
    for kind in ("pid", "ladrc", "bsnn"):
        f = Flight(tmp_path_factory.mktemp(kind))
        try:
            out[kind] = f.fly("--controller", kind, "--quiet")
        finally:
            f.close()
    return out


@pytest.mark.parametrize("kind", ["pid", "ladrc", "bsnn"])
def test_full_disturbed_mission_completes_lands_and_disarms(disturbed_flights, kind):
    r, m = disturbed_flights[kind]
    assert r.returncode == 0, r.stdout + r.stderr
    assert m["exit_code"] == 0 and m["result"] == "landed and disarmed"
    assert m["nan_events"] == 0 and m["setpoints_sent"] > 2000
    assert m["achieved_loop_rate_hz"] == pytest.approx(100.0, rel=0.05)
    assert m["rmse_position_m"] < (0.35 if kind == "pid" else 0.12)


def test_bsnn_and_ladrc_beat_pid_on_the_disturbed_mission(disturbed_flights):
    pid = disturbed_flights["pid"][1]["rmse_position_m"]
    for kind in ("ladrc", "bsnn"):
        assert disturbed_flights[kind][1]["rmse_position_m"] < 0.5 * pid


def test_calm_hover_mission(flight):
    f = flight(scenario=None)
    r, m = f.fly("--controller", "bsnn", "--quiet", mission="hover")
    assert r.returncode == 0 and m["rmse_position_m"] < 0.02 and m["max_error_position_m"] < 0.08


def test_a_lockstep_flight_is_the_same_every_run_down_to_its_touchdown(flight):
    """Twice the same flight: every metric of the flight identical, the touchdown the companion read in
    the vehicle's own LAND too (stepped through it, not flown by the SITL in real time after the hand-over).
    What may differ measures the machine (wall times, and the resends a stalled process draws, which step
    nothing). A third time through a relay that loses two of the LAND's ticks: each is resent after 40 ms,
    and the flight is the same but for those resends (a lost tick was not resent before, and the SITL ran
    that LAND on in real time)."""
    from pymavlink import mavutil

    # what measures the machine: wall times, and the resends a process stalled 40 ms draws (repeats, no step)
    machine = {"wall_time_s", "sim_speed_x", "loop_period_wall_p50_s", "loop_period_wall_p99_s",
               "setpoint_retransmits"}
    land_asked, ticks_seen, lost = [False], set(), [3, 60]

    def lose_two_ticks(msg: Any) -> Any:
        if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_NAV_LAND:
            land_asked[0] = True
        elif (land_asked[0] and msg.get_type() == "SET_ATTITUDE_TARGET" and msg.thrust == 0.0
              and msg.time_boot_ms not in ticks_seen):
            ticks_seen.add(msg.time_boot_ms)
            if len(ticks_seen) in lost:
                return None  # its first sending; a resend (the same instant) passes
        return msg

    runs = []
    for k in range(3):
        f = flight(scenario="helix_calm")
        relay = None
        if k == 2:
            companion_port = free_udp_port()
            relay = Relay(f.port, companion_port)
            relay.to_vehicle = lose_two_ticks
            f.port = companion_port
        try:
            r, m = f.fly("--controller", "ladrc", "--quiet", mission="hover", report=f"rep{k}")
        finally:
            if relay is not None:
                relay.close()
        assert r.returncode == 0, r.stdout + r.stderr
        log = mavutil.mavlink_connection(str(f.tmp / f"rep{k}" / "flight.tlog"))
        after_land: list[tuple[int, float, float]] | None = None
        while (msg := log.recv_match()) is not None:  # the vehicle's positions from the LAND asked on
            if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_NAV_LAND and after_land is None:
                after_land = []
            elif msg.get_type() == "LOCAL_POSITION_NED" and after_land is not None:
                after_land.append((msg.time_boot_ms, msg.z, msg.vz))
        runs.append((m, f.truth(), after_land))
    (a, truth_a, land_a), (b, truth_b, land_b), (c, truth_c, land_c) = runs
    assert a["touchdowns"] >= 1 and 0.0 < a["touchdown_speed_max_m_s"] < 1.0 and a["lockstep_ticks"] > 100
    assert {k: v for k, v in a.items() if k not in machine} == {k: v for k, v in b.items() if k not in machine}
    assert truth_a["max_touchdown_speed_m_s"] == truth_b["max_touchdown_speed_m_s"]
    assert land_a and len(land_a) > 100 and land_a == land_b  # the LAND sampled alike: one step a sample
    assert {t1 - t0 for (t0, _, _), (t1, _, _) in zip(land_a, land_a[1:], strict=False)} == {10}
    assert len(ticks_seen) > max(lost) and c["setpoint_retransmits"] >= 2  # the two lost ticks, resent
    assert {k: v for k, v in a.items() if k not in machine} == {k: v for k, v in c.items() if k not in machine}
    assert land_c == land_a  # stepped through, each instant 10 ms on from the last
    assert truth_c["max_touchdown_speed_m_s"] == truth_a["max_touchdown_speed_m_s"]


@pytest.mark.parametrize("extra", ["[controller.model]\nmass_kg = 0.455", "[thrust_map]\nmax_thrust_n = 26.0"],
                         ids=["mass-30%", "thrust-map+30%"])
def test_wrong_mass_or_thrust_map_in_the_companion_config_is_absorbed(flight, tmp_path, extra):
    """30 % wrong: the observer absorbs it (ξ_z ≈ 4 m/s², inside the channel's 6 m/s² limit)."""
    cfg = flight_overlay(tmp_path / "wrong.toml", extra)
    f = flight(scenario="helix_calm")
    r, m = f.fly("--controller", "bsnn", "--config", str(cfg), "--quiet")
    assert r.returncode == 0, r.stdout + r.stderr
    assert m["rmse_position_m"] < 0.1 and m["max_error_position_m"] < 0.4


def test_fly_identify_finds_the_vehicle_after_take_off_and_flies_the_mission_retuned(flight, tmp_path):
    """`fly --identify` with a thrust map 30 % wrong: the hover after take-off finds the SITL's own hover
    thrust and attitude loop (P 6.5 /s), the controller is retuned in the air, and the mission (its own
    8 s hover; the identification hover is outside its metrics) flies on it without a bump, better than the
    same flight on the wrong map alone (which the observer absorbs)."""
    from companion.offline.configs import load_vehicle

    cfg = flight_overlay(tmp_path / "wrong.toml", "[thrust_map]\nmax_thrust_n = 26.0")
    r, m = flight(scenario="helix_calm").fly("--controller", "bsnn", "--config", str(cfg), "--identify", "--quiet",
                                             report="identified", mission="hover")
    assert r.returncode == 0 and m["exit_code"] == 0, r.stdout + r.stderr
    v = load_vehicle(REPO / "configs" / "vehicles" / "os4_plus.toml")
    found = m["identified"]
    assert found["hover_thrust_normalized"] == pytest.approx(v.mass_kg * v.gravity_m_s2 / v.max_thrust_n, rel=0.05)
    assert found["attitude_time_constant_s"] + found["attitude_delay_s"] == pytest.approx(1.0 / 6.5, rel=0.25)
    assert found["link_round_trip_s"] == pytest.approx(0.0, abs=1e-6)  # TIMESYNC: the bundled link has no delay
    overlay = tomllib.loads((tmp_path / "identified" / "overlay.toml").read_text())
    assert overlay["thrust_map"]["max_thrust_n"] == pytest.approx(v.max_thrust_n, rel=0.05)
    assert overlay["controller"]["response"]["setpoint_delay_s"] == 0.0
    assert m["duration_s"] == pytest.approx(8.0, abs=0.1)  # the mission's hover alone
    assert m["max_error_position_m"] < 0.005 and m["nan_events"] == 0  # no bump at the handover
    _, plain = flight(scenario="helix_calm").fly("--controller", "bsnn", "--config", str(cfg), "--quiet",
                                                 report="plain", mission="hover")
    assert m["rmse_position_m"] < 0.5 * plain["rmse_position_m"], (m["rmse_position_m"], plain["rmse_position_m"])


def test_fly_identify_in_the_disturbed_helix_identifies_in_that_air_and_flies_inside_its_target(flight, tmp_path):
    """The demo's scenario (sinusoidal forces on every axis, a payload, a gust): the in-flight hover's closed-loop
    roll doublet and short thrust doublet keep the vehicle near its hover, the thrust fit around its doublet
    sees through the changing vertical force, and the mission flies on what was found inside the issue's
    0.040 m (0.029 m measured; 0.050 m on the defaults). With the dedicated hover's open-loop doublets and
    whole-record fit the vehicle strayed past 0.5 m and the fit was refused."""
    import numpy as np

    r, m = flight(scenario="helix_disturbed").fly("--controller", "bsnn", "--identify", "--quiet")
    assert r.returncode == 0 and m["exit_code"] == 0, r.stdout + r.stderr
    found = m["identified"]
    assert found is not None, m["identification_error"]
    assert found["attitude_r2"] > 0.95 and found["thrust_r2"] > 0.95, found
    assert found["attitude_time_constant_s"] + found["attitude_delay_s"] == pytest.approx(1.0 / 6.5, rel=0.25)
    log = np.load(tmp_path / "rep" / "log.npz")
    hover = (log["t_s"] > 4.0) & (log["t_s"] < 4.0 + 13.0)  # the identification hover (outside the mission)
    assert hover.sum() > 1000 and not log["in_mission"][hover].any()
    strayed = np.linalg.norm(log["position_ned_m"][hover] - log["reference_ned_m"][hover], axis=1).max()
    assert strayed < 0.3
    assert m["rmse_position_m"] < 0.040
    # one lockstep period (10 ms) of the vehicle's clock per control step, through the retune too: the fit
    # made inside one step took 0.7 s, and the SITL, without a setpoint for 0.2 s, went on in real time
    assert np.diff(log["vehicle_time_s"]).max() < 0.015


def _told_only_mass_and_thrust(tmp_path: Path, zoo_name: str) -> Path:
    """The companion overlay for a zoo vehicle with only what a user knows of it: its mass and its maximum
    thrust (:func:`companion.offline.split.companion_for`)."""
    from companion.config import load_companion
    from companion.offline.split import companion_for
    from sitl.zoo import load_zoo

    believed = companion_for(load_zoo(zoo_name), load_companion(None))
    mass_kg, lim = believed.controller.model.mass_kg, believed.controller.limits
    return flight_overlay(tmp_path / f"{zoo_name}.toml", f"[controller.model]\nmass_kg = {mass_kg}\n"
                          f"[controller.limits]\nthrust_min_n = {lim.thrust_min_n}\nthrust_max_n = {lim.thrust_max_n}\n"
                          f"[thrust_map]\nmax_thrust_n = {believed.thrust_map.max_thrust_n}")


def test_fly_identify_flies_the_slowest_zoo_vehicle_over_mavlink(flight, tmp_path):
    """heavy_550 (a 0.3 s PX4-style attitude loop, 80 ms motors, 40 ms of link each way) behind the SITL, the
    companion told only its mass and thrust map: on the defaults it limit-cycles (an impact at 1.4 m/s with the
    guard off; the next test); `fly --identify` takes off on the cautious config, identifies
    the vehicle in the steady wind and flies the hover mission on what it found, and the SITL's own truth
    says it landed softly and disarmed."""
    cfg = _told_only_mass_and_thrust(tmp_path, "heavy_550")
    f = flight("--zoo", "heavy_550", scenario="zoo_hover_wind")
    r, m = f.fly("--controller", "bsnn", "--config", str(cfg), "--identify", "--quiet", mission="hover")
    assert r.returncode == 0 and m["exit_code"] == 0, r.stdout + r.stderr
    assert m["identified"] is not None, m["identification_error"]
    assert m["identified"]["attitude_time_constant_s"] + m["identified"]["attitude_delay_s"] > 0.25  # a slow loop
    assert m["identified"]["link_round_trip_s"] == pytest.approx(0.080, abs=1e-6)  # its 40 ms each way, TIMESYNC
    assert m["rmse_position_m"] < 0.1 and m["max_error_position_m"] < 0.3
    truth = f.truth()
    assert not truth["armed"] and truth["on_ground"] and truth["max_touchdown_speed_m_s"] < 1.0, truth


def test_plain_fly_compensates_the_link_round_trip_it_measures_before_take_off(flight, tmp_path):
    """iris_450 (the zoo's model of PX4's Gazebo Iris, 20 ms of link each way), the companion told only its mass and
    thrust map and no identification: TIMESYNC reads the 40 ms round trip before take-off, the controller
    takes it as 20 ms each way, and the calm helix flies on the SITL's truth at about half the error it flies
    with the delays left out (0.009 against 0.019 m in the campaign of docs/controller.md). The same flight
    with ``compensate_latency = false`` is the contrast the bound must separate."""
    from companion.offline.report import score_on_truth

    base = _told_only_mass_and_thrust(tmp_path, "iris_450")
    off = flight_overlay(tmp_path / "iris_450_off.toml",
                         base.read_text() + "\n[controller.response]\ncompensate_latency = false\n")
    flown = {}
    for name, cfg in (("measured", base), ("left out", off)):
        truth_log = tmp_path / f"truth-{name.replace(' ', '_')}.npz"
        f = flight("--zoo", "iris_450", "--truth-log", str(truth_log), scenario="zoo_circle_calm")
        report = f"rep-{name.replace(' ', '_')}"
        r, m = f.fly("--controller", "bsnn", "--config", str(cfg), "--quiet", report=report)
        assert r.returncode == 0 and m["exit_code"] == 0, r.stdout + r.stderr
        truth = f.truth()
        assert not truth["armed"] and truth["on_ground"] and truth["max_touchdown_speed_m_s"] < 1.0, truth
        flown[name] = (m, score_on_truth(tmp_path / report / "log.npz", truth_log)["truth_rmse_position_m"])
    (m_on, rmse_on), (m_off, rmse_off) = flown["measured"], flown["left out"]
    assert m_on["link_compensated_s"] == pytest.approx(0.040, abs=1e-6), m_on["link_compensated_s"]
    assert m_off["link_compensated_s"] is None
    assert rmse_on < 0.013 < rmse_off, (rmse_on, rmse_off)


def test_the_defaults_on_the_slowest_zoo_vehicle_fall_back_to_the_cautious_loop_and_land_softly(flight, tmp_path):
    """heavy_550 on the defaults, plain `fly` (no identification; its 80 ms round trip compensated): the
    defaults' bandwidths are too fast for its 0.3 s loop and the position loop swings between its tilt limits
    within seconds of the take-off. The guard (``[limit_cycle]``, :mod:`companion.flight.safety`) sees it, the
    flight falls back to the cautious bandwidths and lands softly, exit 0 on the SITL's truth. The same flight
    with the guard off is the contrast: it came down at 1.4 m/s (exit 6) before the guard; whatever it does,
    a touchdown the SITL's truth reads above the 1.2 m/s impact speed is never exit 0, and the vehicle is
    left disarmed on the ground."""
    guarded = _told_only_mass_and_thrust(tmp_path, "heavy_550")
    unguarded = flight_overlay(tmp_path / "heavy_550_unguarded.toml",
                               guarded.read_text() + "\n[limit_cycle]\nenabled = false\n")
    flown = {}
    for name, cfg in (("guarded", guarded), ("unguarded", unguarded)):
        f = flight("--zoo", "heavy_550", scenario="zoo_circle_calm")
        r, m = f.fly("--controller", "bsnn", "--config", str(cfg), "--quiet", mission="hover", report=name)
        truth = f.truth()
        assert "Traceback" not in r.stderr, r.stderr
        assert m["link_compensated_s"] == pytest.approx(0.080, abs=1e-6)
        assert not truth["armed"] and truth["on_ground"], truth
        if truth["max_touchdown_speed_m_s"] > 1.2:
            assert r.returncode == 6 and m["exit_code"] == 6 and "impact" in r.stdout + r.stderr, (r.stdout, truth)
        assert r.returncode != 0 or m["impacts"] == 0, m  # a success has no impact of its own telemetry either
        flown[name] = (r, m, truth)
    (r, m, truth), (_, m_off, _) = flown["guarded"], flown["unguarded"]
    assert r.returncode == 0 and m["exit_code"] == 0, r.stdout + r.stderr
    assert m["limit_cycle_fallback"] and 0.0 < m["limit_cycle_s"] < 10.0, m
    assert truth["max_touchdown_speed_m_s"] < 1.0, truth
    assert m_off["limit_cycle_s"] is None and not m_off["limit_cycle_fallback"]
    # the swing is cut short: 0.061 against 1.43 m today (tripped at 3.0 s on the vertical; 0.79 m when the tilt
    # alone counted; the unguarded flight, 48° of tilt, came down at 1.25 m/s)
    assert m["rmse_position_m"] < 0.75 * m_off["rmse_position_m"], (m["rmse_position_m"], m_off["rmse_position_m"])


def test_identify_over_mavlink_finds_a_noisy_zoo_vehicle_from_its_measured_vertical_velocity(flight, tmp_path):
    """`companion identify --connect` against px4_330 with the zoo's telemetry noise (1 cm/s of velocity):
    the standalone hover fits the thrust on the measured vertical velocity over its doublet's window, as `fly
    --identify` does. Fitted on the whole hover's differentiated velocity it refused every zoo vehicle (thrust
    R² 0.15-0.23, exit 2). The hover thrust within 2 % of the truth's m g / T_max, the thrust's lag and dead
    time within a quarter of the motors' plus the link's round trip, and the SITL's truth landed and disarmed."""
    from sitl.zoo import load_zoo

    zoo = load_zoo("px4_330")
    cfg = _told_only_mass_and_thrust(tmp_path, "px4_330")
    f = flight("--zoo", "px4_330", scenario="zoo_circle_calm")
    r = subprocess.run([sys.executable, "-m", "companion.cli", "identify", "--connect", f"udpin:127.0.0.1:{f.port}",
                        "--lockstep", "--config", str(cfg), "--report", str(tmp_path / "id"), "--quiet"],
                       cwd=REPO, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    found = json.loads((tmp_path / "id" / "identified.json").read_text())["identified"]
    v, link = zoo.vehicle, zoo.transport
    assert found["hover_thrust_normalized"] == pytest.approx(v.mass_kg * v.gravity_m_s2 / v.max_thrust_n, rel=0.02)
    assert found["thrust_r2"] > 0.95 and found["attitude_r2"] > 0.9, found
    thrust_lag_truth = v.motor_time_constant_s + link.setpoint_delay_s + link.telemetry_delay_s
    assert found["thrust_time_constant_s"] + found["thrust_delay_s"] == pytest.approx(thrust_lag_truth, rel=0.25)
    truth = f.truth()
    assert not truth["armed"] and truth["on_ground"] and truth["max_touchdown_speed_m_s"] < 1.0, truth


def test_a_model_error_beyond_the_channel_limit_fails_honestly(flight, tmp_path):
    """−30 % mass belief plus the disturbed scenario's payload: ξ_z ≈ 7.4 m/s² > the 6 m/s² limit. The
    vehicle sinks to the ground mid-mission; that is reported as a failure (exit 6), after a landing."""
    cfg = flight_overlay(tmp_path / "wrong.toml", "[controller.model]\nmass_kg = 0.455")
    f = flight()
    r, m = f.fly("--controller", "bsnn", "--config", str(cfg), "--quiet")
    assert r.returncode == 6, r.stdout + r.stderr
    assert "unexpected touchdown" in r.stdout and "disarmed" in r.stdout


def test_ardupilot_profile_sets_guid_options_waits_out_the_warm_up_and_flies(flight):
    f = flight("--personality", "ardupilot", "--imu-warmup", "8", scenario=None)
    gcs = VehicleLink(f"udpout:127.0.0.1:{f.observer_port}")
    assert gcs.connect(10) is not None
    gcs.send(gcs.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 2.0, M.MAV_PARAM_TYPE_INT32))  # the user's own bit
    assert gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_OPTIONS"
                    and m.param_value == 2.0, 5) is not None
    r, m = f.fly("--controller", "ladrc", "--quiet", mission="hover")
    gcs.drain()
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"GUID_OPTIONS", -1))
    after = gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_OPTIONS", 5)
    gcs.close()
    assert after is not None and after.param_value == 2.0, after  # restored: only bit 3 was ours
    assert r.returncode == 0, r.stdout + r.stderr
    assert m["arm_requests"] >= 2  # refused during the warm-up, then accepted
    # the mission clock waited out the arming delay and the spool-up: no wound-up take-off
    assert m["rmse_position_m"] < 0.02 and m["max_error_position_m"] < 0.1, m
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(f.tmp / "rep" / "flight.tlog"))
    seen = set()
    while (msg := log.recv_match(type=["PARAM_SET", "PARAM_VALUE", "HEARTBEAT"])) is not None:
        if msg.get_type() == "PARAM_SET" and msg.param_id == "GUID_OPTIONS" and msg.param_value == 10.0:
            seen.add("set")  # bit 3 added to the user's bit 1, not 8 over it
        if msg.get_type() == "PARAM_VALUE" and msg.param_id == "GUID_OPTIONS" and int(msg.param_value) & 8:
            seen.add("confirmed")
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.custom_mode == 20:
            seen.add("guided_nogps")
    assert seen == {"set", "confirmed", "guided_nogps"}


def test_tlog_is_readable_and_holds_setpoints_and_telemetry(disturbed_flights, tmp_path):
    from pymavlink import mavutil

    r, m = disturbed_flights["bsnn"]
    tlog = Path(r.stdout.split("report: ")[-1].strip().rstrip("/")) / "flight.tlog"
    log = mavutil.mavlink_connection(str(tlog))
    counts: dict[str, int] = {}
    commands: dict[int, int] = {}
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
        if msg.get_type() == "COMMAND_LONG":
            commands[msg.command] = commands.get(msg.command, 0) + 1
    assert counts["SET_ATTITUDE_TARGET"] == m["setpoints_sent"] + m["setpoint_retransmits"] + m["lockstep_ticks"]
    # the vehicle's LAND stepped in lockstep from the LAND to the disarm (the SITL's land detector: 3 s)
    assert 1.0 / 0.01 < m["lockstep_ticks"] < 10.0 / 0.01
    assert m["setpoint_retransmits"] < 0.05 * m["setpoints_sent"]  # a lossless link: rare (a slow answer)
    assert counts["POSITION_TARGET_LOCAL_NED"] > 3000  # the recorded reference
    assert counts["LOCAL_POSITION_NED"] > 2000 and counts["ATTITUDE_QUATERNION"] > 2000
    assert counts["COMMAND_ACK"] >= 4 and counts["HEARTBEAT"] > 10
    # each command of the sequence went out about once (an accepted ARM is not re-sent every tick); the
    # three stream rates at most twice (once untracked before the vehicle's first position, once tracked)
    assert m["arm_requests"] <= 2 and m["offboard_requests"] == 1
    assert commands.pop(M.MAV_CMD_SET_MESSAGE_INTERVAL) <= 6, commands
    assert commands == {M.MAV_CMD_DO_SET_MODE: 1, M.MAV_CMD_COMPONENT_ARM_DISARM: 1, M.MAV_CMD_NAV_LAND: 1}, commands


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_vehicle_forced_out_of_offboard_companion_stops_and_exits_3(flight, personality):
    """A "pilot" on the SITL's second port switches the vehicle to its hold mode mid-mission (PX4's HOLD,
    ArduCopter's ALT_HOLD): the companion stops commanding, exit 3, and never takes the hold's own setpoints,
    echoed before the HEARTBEAT says the mode changed, for another source's (no LAND into the pilot's mode)."""
    ardupilot = personality == "ardupilot"
    f = flight(*(("--personality", "ardupilot", "--imu-warmup", "0") if ardupilot else ()))
    proc = subprocess.Popen(f.companion_args("--controller", "ladrc"), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    hold = CopterMode.ALT_HOLD if ardupilot else (4 << 16 | 3 << 24)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # wait until it flies the mission
            if line.startswith("companion: mission"):
                break
        other = VehicleLink(f"udpout:127.0.0.1:{f.observer_port}")
        assert other.connect(10) is not None
        if ardupilot:  # a "pilot" switches to ALT_HOLD
            other.command(M.MAV_CMD_DO_SET_MODE, 1, CopterMode.ALT_HOLD)
        else:  # to HOLD
            other.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 3, out
        assert "left OFFBOARD" in out and "another source" not in out, out
        # the vehicle holds on its own; nobody is streaming setpoints any more
        other.drain()
        hb = other.wait(lambda m: m.get_type() == "HEARTBEAT", 5)
        assert hb.custom_mode == hold and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        other.close()
    finally:
        if proc.poll() is None:
            proc.kill()


def test_companion_killed_mid_flight_the_vehicle_fails_safe_lands_and_disarms(flight):
    f = flight()
    proc = subprocess.Popen(f.companion_args("--controller", "bsnn"), cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("companion: mission"):
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    obs = VehicleLink(f"udpout:127.0.0.1:{f.observer_port}")
    assert obs.connect(10) is not None
    assert obs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == (4 << 16 | 6 << 24), 10) is not None
    assert any("Failsafe" in t for t in obs.texts) or obs.wait(
        lambda m: m.get_type() == "STATUSTEXT" and "Failsafe" in m.text, 1) is None
    positions: list = []

    def landed(m) -> bool:
        if m.get_type() == "LOCAL_POSITION_NED":
            positions.append((m.time_boot_ms, m.x, m.y, m.z, m.vz))
        return m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND

    ext = obs.wait(landed, 30)
    assert ext is not None and len(positions) > 20
    # the touchdown at the LAND speed (0.7 m/s) + 0.3 at most, and the drift while it descended bounded
    t_end = positions[-1][0]
    touchdown = max(p[4] for p in positions if t_end - p[0] <= 500)
    drift = max(math.hypot(p[1] - positions[0][1], p[2] - positions[0][2]) for p in positions)
    assert touchdown <= 0.7 + 0.3, touchdown
    assert drift < 2.0, drift
    assert obs.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10)
    obs.close()


def test_arming_denied_bounded_retries_then_a_clear_failure(flight, tmp_path):
    cfg = flight_overlay(tmp_path / "short_arm.toml", "[offboard]\narm_max_wait_s = 3.0")
    f = flight("--personality", "ardupilot", "--imu-warmup", "600", scenario=None)
    r, m = f.fly("--controller", "pid", "--config", str(cfg), mission="hover", timeout=120)
    assert r.returncode == 5, r.stdout + r.stderr
    assert "arming refused" in r.stdout
    assert 2 <= m["arm_requests"] <= 6  # retried about once a second for 3 s


@pytest.mark.parametrize("segment,reason", [
    ('{ kind = "waypoints", waypoints_ned_m = [[80.0, 0.0, -2.0]], segment_time_s = 60 }', "leaves the geofence"),
    ('{ kind = "waypoints", waypoints_ned_m = [[20.0, 0.0, -2.0]], segment_time_s = 4 }', "of tilt"),
    ('{ kind = "helix", radius_m = 2.0, period_s = 30.0, climb_rate_m_s = 3.0 }', "climbs to"),
], ids=["geofence", "tilt", "altitude"])
def test_mission_beyond_the_limits_is_refused_before_arming(tmp_path, segment, reason):
    mission = tmp_path / "bad.toml"
    mission.write_text(f'name = "bad"\n[[segment]]\nduration_s = 70\ntrajectory = {segment}\n')
    r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--mission", str(mission), "--quiet",
                        "--report", str(tmp_path / "r")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and reason in r.stderr and str(mission) in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("conn,code,reason", [("carrier-pigeon:1", 2, "not a connection string"),
                                              ("serial:/dev/nonexistent-tty:921600", 4, "No such file"),
                                              ("serial:/dev/null:921600", 4, "not a serial device")])
def test_unknown_connection_strings_and_missing_devices_are_refused(tmp_path, conn, code, reason):
    r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--connect", conn, "--quiet",
                        "--report", str(tmp_path / "r")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == code and reason in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_ten_percent_packet_loss_the_mission_still_completes(flight):
    f = flight(scenario="helix_calm")
    companion_port = free_udp_port()
    relay = Relay(f.port, companion_port, drop=0.10)
    try:
        f.port = companion_port  # the companion listens behind the relay
        r, m = f.fly("--controller", "bsnn", "--quiet", mission="hover")
        assert r.returncode == 0, r.stdout + r.stderr
        assert relay.dropped > 0.05 * (relay.dropped + relay.passed)
        assert m["rmse_position_m"] < 0.1  # looser than the lossless 0.02
        assert m["setpoint_retransmits"] > 0 and m["command_retries"] >= 0
    finally:
        relay.close()


def _hover_with_a_dark_spell(flight, dark: Any, until: str) -> tuple[int, str, Any]:
    """A hover through a relay: ``dark(relay, True)`` once the mission begins, ``dark(relay, False)`` once a line
    of the companion's contains ``until``; the companion's exit code, its output and the :class:`Flight`."""
    f = flight(scenario=None)
    companion_port = free_udp_port()
    relay = Relay(f.port, companion_port)
    f.port = companion_port
    proc = subprocess.Popen(f.companion_args("--controller", "ladrc", mission="hover"), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("companion: mission"):
                break
        dark(relay, True)
        for line in proc.stdout:
            lines.append(line)
            if until in line:
                break
        dark(relay, False)
        out, _ = proc.communicate(timeout=120)
        return proc.returncode, "".join(lines) + out, f
    finally:
        relay.close()
        if proc.poll() is None:
            proc.kill()


def test_telemetry_blackout_runs_the_stale_path_and_the_flight_goes_on(flight):
    def blackout(relay: Relay, on: bool) -> None:  # nothing from the vehicle for ~1 s of wall time
        (relay.blackout.set if on else relay.blackout.clear)()

    code, text, f = _hover_with_a_dark_spell(flight, blackout, "telemetry stale")
    assert code == 0, text
    assert "telemetry stale: holding level" in text
    m = json.loads((f.tmp / "rep" / "metrics.json").read_text())
    assert m["stale_telemetry_events"] >= 1


def test_a_blackout_longer_than_the_stale_hold_hands_over_to_land_and_the_lockstep_land_ends_on_the_ground(flight):
    """No position or attitude from the vehicle (its HEARTBEATs and other streams come on) until the companion
    has asked for its LAND. The companion's setpoints repeat the last instant it knows; 0.2 s of repeats and
    the SITL flies on in real time, as a vehicle would, the companion's stale hold (0.3 s stale, then 2 s of
    hold, level at the hover thrust: in OFFBOARD, not stepped) and then its LAND; once the telemetry is back
    the companion's ticks step that LAND on from its first new instant, down to the disarm: exit 6 (the stale
    telemetry), the vehicle on the ground. (Before, the repeats stood the SITL's clock still: the hold was
    timed and never flown.)"""
    def positions_dark(relay: Relay, on: bool) -> None:
        relay.to_companion = (lambda m: None if m.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")
                              else m) if on else None

    code, text, f = _hover_with_a_dark_spell(flight, positions_dark, "asking the vehicle to land")
    assert code == 6 and "telemetry stale" in text, text
    truth = f.truth()
    assert truth["lockstep_repeats"] > 20, truth  # the companion repeated its last instant while dark ...
    # ... and the vehicle flew the hold in real time, in OFFBOARD: stale_telemetry_s + stale_hold_s, less the
    # SITL's 0.2 s before it runs on, and the LAND command's round trip
    assert truth["realtime_fallbacks"] >= 1 and 1.8 < truth["realtime_fallback_offboard_s"] < 3.0, truth
    # the total (any mode) holds that and its LAND's first instants, and not the run-out after the last step
    assert truth["realtime_fallback_offboard_s"] <= truth["realtime_fallback_s"] < 4.0, truth
    assert truth["max_altitude_m"] < 1.5 + 0.3, truth  # held level at the hover thrust: no climb away
    assert truth["on_ground"] and not truth["armed"] and truth["max_touchdown_speed_m_s"] < 1.0, truth


def test_ctrl_c_lands_the_vehicle_before_exiting(flight):
    f = flight(scenario=None)
    proc = subprocess.Popen(f.companion_args("--controller", "pid", mission="helix"), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("companion: mission"):
                break
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 130, out
        assert "interrupted: landing" in out and "landed and disarmed" in out
    finally:
        if proc.poll() is None:
            proc.kill()


def test_companion_report_rebuilds_the_plots_from_the_tlog(disturbed_flights, tmp_path):
    r, m = disturbed_flights["ladrc"]
    tlog = Path(r.stdout.split("report: ")[-1].strip().rstrip("/")) / "flight.tlog"
    out = tmp_path / "from_tlog"
    rr = subprocess.run([sys.executable, "-m", "companion.cli", "report", str(tlog), "-o", str(out)], cwd=REPO,
                        capture_output=True, text=True, timeout=120)
    assert rr.returncode == 0, rr.stderr
    for name in ("position.png", "path3d.png", "tracking_error.png", "actuators.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    s = json.loads((out / "summary.json").read_text())
    assert s["samples"] > 3000 and s["duration_s"] > 35.0
    # the whole flight (take-off and landing included) tracks about as well as the mission part
    assert 0.5 * m["rmse_position_m"] < s["rmse_position_m_whole_flight"] < 2.0 * m["rmse_position_m"]
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "report", str(tmp_path / "none.tlog")], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "file not found" in bad.stderr


def test_an_unreachable_vehicle_ends_with_a_clear_message(tmp_path):
    cfg = flight_overlay(tmp_path / "short.toml", "[offboard]\nconnect_timeout_s = 2.0")
    r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{free_udp_port()}",
                        "--config", str(cfg), "--report", str(tmp_path / "r")], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 4 and "no HEARTBEAT from an autopilot within 2 s" in r.stdout


def test_a_vehicle_of_another_type_is_refused_before_arming(tmp_path):
    """A fixed-wing HEARTBEAT (MAV_TYPE 1): refused with exit 2, nothing armed."""
    import threading

    port = free_udp_port()
    link_port = port
    stop = threading.Event()

    def plane() -> None:  # a minimal "vehicle" that announces itself as a fixed wing
        from mavlink_bridge.mavlink.wire import Codec

        codec = Codec(1, 1)
        hb = codec.encode(codec.mav.heartbeat_encode(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4, 1, 0, 3))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.wait(0.2):
                s.sendto(hb, ("127.0.0.1", link_port))

    import socket
    t = threading.Thread(target=plane, daemon=True)
    t.start()
    try:
        r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{port}",
                            "--report", str(tmp_path / "r"), "--quiet"], cwd=REPO, capture_output=True, text=True,
                           timeout=60)
    finally:
        stop.set()
        t.join(5)
    assert r.returncode == 2 and "not a quadrotor" in r.stderr and "Traceback" not in r.stderr


def test_a_full_mission_over_tcp(tmp_path):
    """`fly --connect tcp:` against the SITL's `tcpin:` endpoint: a byte stream, not datagrams."""
    port = free_port("tcp")
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"tcpin:127.0.0.1:{port}",
                             "--speed", "lockstep", "--log-level", "WARNING", "--duration", "120"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # the companion retries the refused connect until the SITL's listener is up
        r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--connect", f"tcp:127.0.0.1:{port}",
                            "--lockstep", "--controller", "ladrc", "--quiet", "--report", str(tmp_path / "r"),
                            "--mission", str(REPO / "configs" / "missions" / "hover.toml")], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        m = json.loads((tmp_path / "r" / "metrics.json").read_text())
        assert m["rmse_position_m"] < 0.05 and m["setpoints_sent"] > 1000
    finally:
        sitl.terminate()
        sitl.wait(20)


def test_a_tcp_vehicle_that_never_listens_ends_with_a_clear_message(tmp_path):
    port = free_port("tcp")  # nothing listens there
    cfg = flight_overlay(tmp_path / "short.toml", "[offboard]\nconnect_timeout_s = 1.0")
    r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--connect", f"tcp:127.0.0.1:{port}",
                        "--config", str(cfg), "--report", str(tmp_path / "r")], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 4 and "cannot connect to tcp:127.0.0.1" in r.stderr and "Traceback" not in r.stderr


def test_a_signed_flight_and_an_unsigned_companion_refused(flight, tmp_path):
    key = tmp_path / "key"
    key.write_text(bytes(range(1, 33)).hex() + "\n")
    f = flight("--signing-key-file", str(key), scenario=None)
    r, m = f.fly("--controller", "pid", "--quiet", "--signing-key-file", str(key), mission="hover")
    assert r.returncode == 0 and m["rmse_position_m"] < 0.05, r.stderr + r.stdout
    state = json.loads((tmp_path / "key.timestamps.json").read_text())  # the companion persisted its state
    assert state["timestamp"] > 3e13 and any(s[1] == 1 for s in state["streams"])  # the vehicle's stream
    g = flight("--signing-key-file", str(key), scenario=None)
    r, _ = g.fly("--controller", "pid", "--quiet", mission="hover", report="unsigned", timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "signs its MAVLink frames" in r.stdout + r.stderr and "--signing-key-file" in r.stdout + r.stderr
    # said at its first command unanswered (SET_MESSAGE_INTERVAL), not after OFFBOARD's last try (40 s on)
    assert "its SET_MESSAGE_INTERVAL went unanswered" in r.stdout + r.stderr, r.stdout + r.stderr


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_the_accelerometer_input_flies_on_the_vehicles_imu(flight, tmp_path, personality):
    """HIGHRES_IMU (PX4) or SCALED_IMU (ArduPilot), with bias and noise, read by the companion's observer."""
    scenario = tmp_path / "imu.toml"
    scenario.write_text((REPO / "configs" / "scenarios" / "step_wind.toml").read_text()
                        + "\n[sensor_noise]\naccel_m_s2 = 0.05\naccel_bias_m_s2 = [0.05, -0.05, 0.1]\n")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[controller]\nobserver_input = "accelerometer"\n')
    extra = ["--personality", "ardupilot", "--imu-warmup", "0"] if personality == "ardupilot" else []
    f = flight("--scenario", str(scenario), *extra, scenario=None)
    r, m = f.fly("--controller", "bsnn", "--config", str(cfg), "--quiet", mission="hover")
    assert r.returncode == 0, r.stdout + r.stderr
    assert m["imu_samples"] > 200 and not m["imu_fallback"]
    assert m["rmse_position_m"] < 0.05 and m["nan_events"] == 0


def test_a_full_mission_over_a_serial_link_through_a_pseudo_terminal_pair(tmp_path):
    """Two pseudo-terminals joined like a null-modem cable (a relay copies master to master): the SITL on
    one end, the companion on the other, `serial:DEVICE:BAUD` on both command lines."""
    import os
    import select as sel
    import threading
    import tty

    (m1, s1), (m2, s2) = os.openpty(), os.openpty()
    for fd in (m1, m2):
        tty.setraw(fd)
    stop = threading.Event()
    moved = [0]

    def relay() -> None:
        while not stop.is_set():
            ready, _, _ = sel.select([m1, m2], [], [], 0.05)
            for src in ready:
                try:
                    data = os.read(src, 65536)
                except OSError:
                    continue
                os.write(m2 if src == m1 else m1, data)
                moved[0] += len(data)

    t = threading.Thread(target=relay, daemon=True)
    t.start()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink",
                             f"serial:{os.ttyname(s2)}:921600", "--speed", "lockstep", "--log-level", "WARNING",
                             "--duration", "120"], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--connect",
                            f"serial:{os.ttyname(s1)}:921600", "--lockstep", "--controller", "pid", "--mission",
                            str(REPO / "configs" / "missions" / "hover.toml"), "--report", str(tmp_path / "r"),
                            "--quiet"], cwd=REPO, capture_output=True, text=True, timeout=180)
    finally:
        sitl.terminate()
        sitl.wait(20)
        stop.set()
        t.join(5)
        for fd in (m1, s1, m2, s2):
            os.close(fd)
    assert r.returncode == 0, r.stdout + r.stderr
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert m["rmse_position_m"] < 0.05 and moved[0] > 100_000


def test_the_link_round_trip_is_measured_and_too_much_of_it_is_refused_before_take_off(flight, tmp_path):
    """TIMESYNC at 2 Hz, read on the vehicle's clock in lockstep: over the bundled link the round trip is 0;
    through 2 × 150 ms of transport delay (beyond the 200 ms the position loop's 2.5 rad/s tolerates), 0.30 s
    to the ms, and the companion refuses."""
    text = (REPO / "configs" / "zoo" / "os4.toml").read_text()
    slow = tmp_path / "slow_link.toml"
    slow.write_text(text.split("[transport]")[0] + "[transport]\nsetpoint_delay_s = 0.15\ntelemetry_delay_s = 0.15\n")
    f = flight("--zoo", str(slow), scenario=None)
    r, m = f.fly("--controller", "pid", "--quiet", mission="hover")
    assert r.returncode == 2, r.stdout + r.stderr  # seen before take-off: it does not fly through it
    assert "link round trip" in r.stdout + r.stderr and "refusing to take off" in r.stdout + r.stderr
    assert m["link_rtt_p50_s"] == pytest.approx(0.30, abs=1e-3), m["link_rtt_p50_s"]
    g = flight(scenario=None)
    r, m = g.fly("--controller", "pid", "--quiet", mission="hover", report="fast")
    assert r.returncode == 0 and m["link_rtt_p50_s"] is not None, m
    assert m["link_rtt_p50_s"] == pytest.approx(0.0, abs=1e-3) and m["link_rtt_max_s"] < 1e-3, m


def test_a_ground_station_heartbeat_forwarded_by_arducopter_does_not_change_the_flight(flight):
    """ArduPilot routes a GCS's HEARTBEAT (mode 0, disarmed) from its GCS link to the companion's: the
    companion must take it for what it is, another system, and fly on."""
    import threading

    f = flight("--personality", "ardupilot", "--imu-warmup", "0", scenario=None)
    gcs = VehicleLink(f"udpout:127.0.0.1:{f.observer_port}", system=255, component=190)
    assert gcs.connect(10) is not None
    stop = threading.Event()

    def ground_station() -> None:  # a GCS heartbeat at 20 Hz for the whole flight, bounded in time (a lockstep
        deadline = time.monotonic() + 120.0  # hover takes about 3 s of wall time)
        while not stop.wait(0.05) and time.monotonic() < deadline:
            gcs.send(gcs.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
            gcs.poll(0.0)

    t = threading.Thread(target=ground_station, daemon=True)
    t.start()
    try:
        r, m = f.fly("--controller", "pid", "--quiet", mission="hover")
    finally:
        stop.set()
        t.join(5)
        gcs.close()
    assert r.returncode == 0, r.stdout + r.stderr
    assert m["foreign_messages"] >= 10  # the forwarded heartbeats reached the companion, and were ignored


@pytest.mark.parametrize("kind", ["pid", "ladrc", "bsnn"])
def test_the_ardupilot_profile_flies_the_helix_with_every_controller(flight, kind):
    f = flight("--personality", "ardupilot", "--imu-warmup", "0", scenario="helix_calm")
    r, m = f.fly("--controller", kind, "--quiet", mission="helix")
    assert r.returncode == 0, r.stdout + r.stderr
    assert m["rmse_position_m"] < 0.05 and m["touchdowns"] >= 1 and m["impacts"] == 0, m
    # the thrust the vehicle flew (ATTITUDE_TARGET at 10 Hz, asked for) was the companion's all along
    assert m["setpoint_echoes"] >= 100 and m["foreign_setpoints"] == 0, m

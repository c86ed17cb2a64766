"""The SITL vehicle over real UDP on 127.0.0.1, pymavlink as the client, lockstep where timing matters."""
import json
import math
import os
import struct
import time
from typing import Any

import numpy as np
import pytest

from mavlink_bridge.common.frames import euler_from_quat, quat_from_euler
from mavlink_bridge.mavlink.client import CommandError, VehicleLink
from mavlink_bridge.mavlink.modes import CopterMode, Px4AutoSub, Px4Main, px4_custom_mode
from mavlink_bridge.mavlink.wire import mavlink as M
from tests.sitl.conftest import free_udp_port

pytestmark = pytest.mark.slow  # the SITL as a process, driven over UDP

OFFBOARD = px4_custom_mode(Px4Main.OFFBOARD)
HOLD = px4_custom_mode(Px4Main.AUTO, Px4AutoSub.LOITER)
LAND = px4_custom_mode(Px4Main.AUTO, Px4AutoSub.LAND)
HOVER = 0.65 * 9.81 / (4 * 3.13e-5 * 400.0 ** 2)  # the bundled vehicle's hover thrust, normalised


class Lockstep:
    """Drive a lockstep SITL: one setpoint per step, then the telemetry of the new simulated time."""

    def __init__(self, link, period_s=0.01):
        self.link, self.period = link, period_s
        self.last: dict[str, Any] = {}
        link.listeners.append(lambda m: self.last.__setitem__(m.get_type(), m))
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, period_s * 1e6)
        self.t_ms = 0

    def setpoint(self, q=(1.0, 0.0, 0.0, 0.0), thrust=HOVER, rates=(0.0, 0.0, 0.0), type_mask=7):
        self.link.send(self.link.mav.set_attitude_target_encode(0, 1, 1, type_mask, list(q), *rates, thrust))

    def step(self, n=1, **kw):
        for _ in range(n):
            self.setpoint(**kw)
            m = self.link.wait(lambda m, t_prev=self.t_ms: m.get_type() == "LOCAL_POSITION_NED"
                               and m.time_boot_ms > t_prev, 5.0)
            assert m is not None, "lockstep stalled"
            self.t_ms = m.time_boot_ms
        return self.last

    def altitude(self):
        return -self.last["LOCAL_POSITION_NED"].z

    def roll(self):
        a = self.last["ATTITUDE_QUATERNION"]
        return euler_from_quat((a.q1, a.q2, a.q3, a.q4))[0]


def test_heartbeat_px4(sitl_factory):
    s = sitl_factory("--speed", "1")
    link = s.link()
    hb = s.first_heartbeat
    assert hb.get_srcComponent() == 1 and hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == HOLD and hb.system_status == M.MAV_STATE_STANDBY
    link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 3)
    assert hb is not None and hb.system_status == M.MAV_STATE_ACTIVE
    assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED


def test_px4_answers_its_first_partner_alone_and_hears_a_second_client(sitl_factory):
    """PX4's MAVLink receiver on UDP: the first sender is the partner; another client on the same port is
    handled (it can command the vehicle) but every reply, its COMMAND_ACK included, goes to the partner."""
    s = sitl_factory("--speed", "1")
    partner = s.link()
    other = s.link(connect=False, system=200)
    other.send(other.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    ack = partner.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.target_system == 200, 10.0)
    assert ack is not None and ack.command == M.MAV_CMD_COMPONENT_ARM_DISARM and ack.result == M.MAV_RESULT_ACCEPTED
    hb = partner.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 5.0)
    assert hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # the second client's command acted
    assert other.poll(0.0) == [] and not other.backlog  # the vehicle never answered the second client


def test_heartbeat_and_modes_ardupilot(sitl_factory):
    s = sitl_factory("--personality", "ardupilot", "--imu-warmup", "0")
    link = s.link()
    hb = s.first_heartbeat
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == CopterMode.STABILIZE
    link.command(M.MAV_CMD_DO_SET_MODE, 1, CopterMode.ALT_HOLD)
    hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == CopterMode.ALT_HOLD, 3)
    assert hb is not None
    # unlike PX4's OFFBOARD, GUIDED_NOGPS needs no setpoint stream, to be entered or armed in
    # (ArduCopter's ModeGuidedNoGPS::init, ModeGuided::allows_arming)
    assert link.command(M.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED_NOGPS).result == M.MAV_RESULT_ACCEPTED
    hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == CopterMode.GUIDED_NOGPS, 3)
    assert hb is not None
    assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED


def test_arming_refused_with_a_reason(sitl_factory):
    s = sitl_factory("--personality", "ardupilot", "--imu-warmup", "600")
    link = s.link()
    with pytest.raises(CommandError) as exc:
        link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert exc.value.result == M.MAV_RESULT_FAILED and "PreArm" in exc.value.text
    # force arming (param2 = 21196) overrides the checks
    assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196).result == M.MAV_RESULT_ACCEPTED
    s2 = sitl_factory("--start-ned", "0,0,-5")  # px4, in the air
    link2 = s2.link()
    with pytest.raises(CommandError) as exc:
        link2.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert exc.value.result == M.MAV_RESULT_TEMPORARILY_REJECTED and "not landed" in exc.value.text  # Commander


def test_offboard_refused_without_a_stream_and_granted_with_one(sitl_factory):
    s = sitl_factory("--speed", LOCKSTEP)
    link = s.link()
    with pytest.raises(CommandError) as exc:
        link.command(M.MAV_CMD_DO_SET_MODE, 1, Px4Main.OFFBOARD)
    assert exc.value.result == M.MAV_RESULT_TEMPORARILY_REJECTED and "Offboard" in exc.value.text
    drv = Lockstep(link)
    drv.step(100, thrust=0.0)  # 1 s of setpoints at 100 Hz
    assert (
        link.command(M.MAV_CMD_DO_SET_MODE, 1, Px4Main.OFFBOARD, on_wait=lambda: drv.setpoint(thrust=0.0)).result == 0
    )
    drv.step(110, thrust=0.0)  # more than a heartbeat period of simulated time
    assert drv.last["HEARTBEAT"].custom_mode == OFFBOARD


LOCKSTEP = "lockstep"


def _take_off_in_offboard(link, drv, altitude_m=1.5):
    drv.step(100)
    link.command(M.MAV_CMD_DO_SET_MODE, 1, Px4Main.OFFBOARD, on_wait=drv.setpoint)
    link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on_wait=drv.setpoint)
    start = drv.altitude()
    for _ in range(400):  # thrust above hover climbs
        drv.step(thrust=HOVER * 1.3)
        if drv.altitude() > altitude_m:
            break
    assert drv.altitude() > altitude_m > start
    assert drv.last["LOCAL_POSITION_NED"].vz < -0.3  # climbing (NED: negative down-velocity)
    return drv


def test_thrust_above_hover_climbs_and_attitude_step_is_tracked(sitl_factory):
    s = sitl_factory("--speed", LOCKSTEP)
    link = s.link()
    drv = _take_off_in_offboard(link, Lockstep(link))
    stamps = []
    for _ in range(50):
        drv.step(thrust=HOVER)
        stamps.append(drv.t_ms)
    # one lockstep period per step, to the ms: the companion takes its control period from these stamps
    assert set(np.diff(stamps)) == {10}
    q = quat_from_euler(0.2, 0.0, 0.0)
    # attitude P 6.5 /s (τ = 0.154 s) behind a 25 /s rate loop and the 30 ms motor lag: first order
    # alone gives 0.2 (1 − e^{−0.3/0.154}) = 0.171 rad at 0.3 s; the inner lags take a little more
    drv.step(30, q=q, thrust=HOVER / math.cos(0.2))  # 0.3 s
    assert 0.15 < drv.roll() < 0.185
    drv.step(50, q=q, thrust=HOVER / math.cos(0.2))  # 0.8 s
    assert drv.roll() == pytest.approx(0.2, abs=0.004)
    drv.step(12, q=q, thrust=HOVER / math.cos(0.2))  # ATTITUDE_TARGET streams at 10 Hz
    t = drv.last["ATTITUDE_TARGET"]
    assert euler_from_quat(tuple(t.q))[0] == pytest.approx(0.2, abs=1e-6)


def test_px4_flies_a_rates_only_setpoint_and_echoes_no_attitude_for_it(sitl_factory):
    """A rates-only SET_ATTITUDE_TARGET (type_mask bit 7, q = 0, as MAVSDK's set_attitude_rate sends it) is
    PX4's rate setpoint: no vehicle_attitude_setpoint is published, so no ATTITUDE_TARGET comes of it; the
    vehicle turns at the rate (0.5 rad/s of yaw for 0.6 s: 0.22–0.32 rad, behind the rate loop's lag) and stays in
    OFFBOARD. The next attitude setpoint is echoed again."""
    s = sitl_factory("--speed", LOCKSTEP)
    link = s.link()
    drv = _take_off_in_offboard(link, Lockstep(link))
    drv.step(12, thrust=HOVER)
    a = drv.last["ATTITUDE_QUATERNION"]
    yaw0 = euler_from_quat((a.q1, a.q2, a.q3, a.q4))[2]
    drv.last.pop("ATTITUDE_TARGET", None)
    drv.step(60, q=(0.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.5), type_mask=128, thrust=HOVER)
    assert "ATTITUDE_TARGET" not in drv.last
    a = drv.last["ATTITUDE_QUATERNION"]
    assert 0.22 < euler_from_quat((a.q1, a.q2, a.q3, a.q4))[2] - yaw0 < 0.32
    assert drv.last["HEARTBEAT"].custom_mode == OFFBOARD
    drv.step(12, thrust=HOVER)
    assert drv.last["ATTITUDE_TARGET"].thrust == pytest.approx(HOVER, abs=1e-6)


def test_px4s_attitude_target_carries_the_rate_loops_setpoint_and_ignores_nothing(sitl_factory):
    """PX4's ATTITUDE_TARGET (streams/ATTITUDE_TARGET.hpp) fills its body rates from the latest
    vehicle_rates_setpoint, what the attitude loop asks of the rate loop, and its type_mask is 0: just after a
    step to 0.2 rad of roll the roll rate asked is large and positive (P 6.5 /s on the error: up to 2.6 rad/s,
    within rate_max 3.8), and it has decayed once the vehicle is there. (The SITL sent type_mask 7 and zeros.)"""
    s = sitl_factory("--speed", LOCKSTEP)
    link = s.link()
    drv = _take_off_in_offboard(link, Lockstep(link))
    drv.step(12, thrust=HOVER)
    q = quat_from_euler(0.2, 0.0, 0.0)
    drv.last.pop("ATTITUDE_TARGET", None)
    first = None
    for _ in range(12):
        drv.step(q=q, thrust=HOVER / math.cos(0.2))
        first = first or drv.last.get("ATTITUDE_TARGET")
    assert first is not None and first.type_mask == 0
    assert 1.0 < first.body_roll_rate < 3.8 and abs(first.body_pitch_rate) < 0.3, first
    drv.step(100, q=q, thrust=HOVER / math.cos(0.2))
    assert abs(drv.last["ATTITUDE_TARGET"].body_roll_rate) < 0.1


def test_px4_echoes_the_setpoint_it_flies_and_nothing_without_a_new_one(sitl_factory):
    """In OFFBOARD the PX4 personality's ATTITUDE_TARGET is the last SET_ATTITUDE_TARGET received, from whichever
    client, to float32 (PX4: mavlink_receiver.cpp publishes it unchanged, streams/ATTITUDE_TARGET.hpp sends it
    on an update): a second client's setpoint shows as that client's. With no setpoint for 0.5 s (the stream
    stopped, the vehicle still in OFFBOARD) none comes, where a stale echo would read as another source's; once
    the offboard-loss failsafe has taken the vehicle, its own loop's setpoints are echoed again."""
    s = sitl_factory("--speed", LOCKSTEP)
    link = s.link()
    drv = _take_off_in_offboard(link, Lockstep(link))
    q = quat_from_euler(0.1, -0.05, 0.3)
    drv.step(12, q=q, thrust=0.4321)  # ATTITUDE_TARGET streams at 10 Hz
    t = drv.last["ATTITUDE_TARGET"]
    assert tuple(t.q) == pytest.approx(q, abs=1e-6) and t.thrust == pytest.approx(0.4321, abs=1e-6)
    other = VehicleLink(f"udpout:127.0.0.1:{s.port}", system=246)
    try:
        other.send(other.mav.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.6))
        seen = link.wait(lambda m: m.get_type() == "ATTITUDE_TARGET" and abs(m.thrust - 0.6) < 1e-6, 5.0)
        assert seen is not None and tuple(seen.q) == (1.0, 0.0, 0.0, 0.0)  # the other client's, flown
    finally:
        other.close()
    drv.step(12, q=q, thrust=HOVER)
    link.drain()
    targets, modes = [], []
    end = time.monotonic() + 0.5  # no setpoint for 0.5 s of wall time: the SITL runs on in real time
    while time.monotonic() < end:
        for m in link.poll(0.05):
            if m.get_type() == "ATTITUDE_TARGET":
                targets.append(m)
            elif m.get_type() == "HEARTBEAT":
                modes.append(m.custom_mode)
    # at most the echo of the last setpoint, due at the next 10 Hz instant; then none
    assert len(targets) <= 1 and all(abs(t.thrust - HOVER) < 1e-6 for t in targets), len(targets)
    assert all(mode == OFFBOARD for mode in modes), modes
    landing = link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LAND, 5.0)
    assert landing is not None  # the offboard-loss failsafe (1 s)
    assert link.wait(lambda m: m.get_type() == "ATTITUDE_TARGET", 2.0) is not None  # the LAND's own


def test_arducopter_echoes_the_thrust_it_flies_once_spooled_and_only_when_asked(sitl_factory):
    """The ArduPilot personality's ATTITUDE_TARGET, as ArduCopter's (GCS_MAVLINK_Copter::send_attitude_target):
    nothing until asked for; asked at 10 Hz, its thrust is get_throttle_in(), 0 while GUIDED_NOGPS zeroes the
    throttle itself (the 2 s arming delay and the 0.5 s spool-up), then the thrust received, to float32 (GUID_OPTIONS
    bit 3: thrust is throttle), a second client's as that client's; its body rates the setpoint's."""
    s = sitl_factory("--personality", "ardupilot", "--imu-warmup", "0", "--speed", LOCKSTEP)
    link = s.link()
    drv = Lockstep(link)
    link.send(link.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8, M.MAV_PARAM_TYPE_INT32))
    assert link.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_OPTIONS", 2) is not None
    drv.step(50)
    assert "ATTITUDE_TARGET" not in drv.last  # not asked for yet
    link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_TARGET, 100_000, on_wait=drv.setpoint)
    link.command(M.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED_NOGPS, on_wait=drv.setpoint)
    link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on_wait=drv.setpoint)
    thrusts: list[float] = []
    link.listeners.append(lambda m: thrusts.append(m.thrust) if m.get_type() == "ATTITUDE_TARGET" else None)
    drv.step(240, thrust=0.4321)  # the arming delay's 2 s and most of the spool-up's 0.5 s (the rotors ramping)
    assert len(thrusts) >= 20 and all(t == 0.0 for t in thrusts), thrusts[-8:]
    drv.step(60, thrust=0.4321)  # the spool-up over, 0.5 s flown
    (sent,) = struct.unpack("<f", struct.pack("<f", 0.4321))
    assert thrusts[-3:] == [sent] * 3, thrusts[-8:]
    # its body rates are get_attitude_target_ang_vel(): the setpoint's rates, fed forward; type_mask 0
    drv.step(12, thrust=0.4321, rates=(0.0, 0.0, 0.3), type_mask=0)
    t = drv.last["ATTITUDE_TARGET"]
    (yaw_rate,) = struct.unpack("<f", struct.pack("<f", 0.3))
    assert t.type_mask == 0 and t.body_yaw_rate == yaw_rate and t.body_roll_rate == 0.0, t
    other = VehicleLink(f"udpout:127.0.0.1:{s.port}", system=246)
    try:
        other.send(other.mav.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.6))
        seen = link.wait(lambda m: m.get_type() == "ATTITUDE_TARGET" and abs(m.thrust - 0.6) < 1e-6, 5.0)
        assert seen is not None  # the other client's thrust, flown
    finally:
        other.close()


def test_a_lockstep_setpoint_sent_twice_steps_once(sitl_factory, tmp_path):
    """A setpoint stamped like the one that made the last step (the companion's resend after 40 ms without
    telemetry) is a repeat: the vehicle does not step on it, and answers it with the present instant again.
    Stepping on it left a second setpoint in flight for the rest of the flight (each TIMESYNC one period long)."""
    s = sitl_factory("--speed", LOCKSTEP, "--truth-summary", str(tmp_path / "truth.json"))
    link = s.link()
    drv = Lockstep(link)
    drv.step(3)  # unstamped (0): a step per setpoint
    t = drv.t_ms

    def position_after(ms):
        m = link.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > ms, 5.0)
        assert m is not None, "lockstep stalled"
        return m.time_boot_ms

    sp = link.mav.set_attitude_target_encode(t, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, HOVER)
    link.send(sp)
    assert position_after(t) == t + 10
    link.send(sp)  # the same stamp again: a repeat
    again = link.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", 5.0)
    assert again is not None and again.time_boot_ms == t + 10  # the present instant, not a step
    link.send(link.mav.set_attitude_target_encode(t + 10, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, HOVER))
    assert position_after(t + 10) == t + 20  # the next instant's setpoint steps, once
    s.stop()
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["lockstep_repeats"] == 1


def test_a_lockstep_client_that_only_repeats_lets_the_vehicle_fly_on_in_real_time(sitl_factory, tmp_path):
    """A client that hears nothing new resends its last setpoint (a repeat, stepping nothing). Once it has done
    only that for the fallback's 0.2 s, its downlink is lost: the vehicle's time runs on in real time, flying
    the setpoint the repeats carry, still in OFFBOARD (they are a stream); a new instant's setpoint steps it
    again, one period a setpoint. Before, the repeats held the vehicle's clock still for as long as they came."""
    s = sitl_factory("--speed", LOCKSTEP, "--truth-summary", str(tmp_path / "truth.json"))
    link = s.link()
    drv = _take_off_in_offboard(link, Lockstep(link), altitude_m=1.0)
    drv.step(20)

    def stamped(t_ms):
        return link.mav.set_attitude_target_encode(t_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, HOVER)

    link.send(stamped(drv.t_ms))  # steps ...
    m = link.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > drv.t_ms, 5.0)
    assert m is not None and m.time_boot_ms == drv.t_ms + 10
    t_stood = m.time_boot_ms
    repeats, moved, deadline = 0, None, time.monotonic() + 5.0
    while moved is None and time.monotonic() < deadline:  # ... and then only repeats, every 40 ms at most
        link.send(stamped(drv.t_ms))
        repeats += 1
        moved = link.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > t_stood + 300, 0.04)
    assert moved is not None, "the vehicle's clock stood through the repeats"
    assert repeats >= 5  # not before the fallback's 0.2 s of wall time
    hb = link.wait("HEARTBEAT", 3.0)
    assert hb is not None and hb.custom_mode == OFFBOARD and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    stamps = []
    latest = moved.time_boot_ms
    for _ in range(20):  # the client hears the vehicle again: each setpoint answers the newest instant
        link.send(stamped(latest))
        m = link.wait(lambda m, t=latest: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > t, 5.0)
        assert m is not None, "lockstep stalled"
        latest = m.time_boot_ms
        stamps.append(latest)
    assert set(np.diff(stamps)) == {10}  # in lockstep again
    s.stop()
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert truth["realtime_fallbacks"] == 1 and truth["realtime_fallback_offboard_s"] > 0.25
    assert truth["lockstep_repeats"] >= 5 and truth["armed"]


def test_stream_loss_fails_safe_lands_and_disarms(sitl_factory, tmp_path):
    s = sitl_factory("--speed", LOCKSTEP, "--truth-summary", str(tmp_path / "truth.json"))
    link = s.link()
    drv = _take_off_in_offboard(link, Lockstep(link), altitude_m=1.0)
    drv.step(30)
    t_stop = drv.t_ms
    # stop streaming: the vehicle falls back to real time, then fails safe within the 1 s timeout
    hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LAND, 5.0)
    assert hb is not None
    fs = [t for t in link.texts if "Failsafe" in t]
    assert fs, link.texts
    ext = link.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == M.MAV_LANDED_STATE_LANDING, 3)
    assert ext is not None
    ext = link.wait(
        lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 15)
    assert ext is not None
    hb = link.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10)
    assert hb is not None
    lpn = link.wait("LOCAL_POSITION_NED", 2)
    assert abs(lpn.z) < 0.05 and lpn.time_boot_ms - t_stop > 1000
    s.stop()
    import json

    truth = json.loads((tmp_path / "truth.json").read_text())
    # once the setpoints stopped the vehicle flew on in real time, in OFFBOARD until the 1 s loss timeout's
    # failsafe: one fallback of about that long (its own LAND afterwards is not counted)
    assert truth["realtime_fallbacks"] == 1
    assert 0.7 < truth["realtime_fallback_offboard_s"] < 1.3


def test_set_message_interval_changes_the_measured_rate(sitl_factory):
    s = sitl_factory("--speed", "4")
    link = s.link()
    for hz in (10.0, 40.0):
        link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1e6 / hz)
        link.drain()
        first = link.wait("ATTITUDE", 2)
        stamps = [first.time_boot_ms]
        while stamps[-1] - stamps[0] < 2000:
            m = link.wait("ATTITUDE", 2)
            assert m is not None
            stamps.append(m.time_boot_ms)
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)
        assert rate == pytest.approx(hz, rel=0.1)
    link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)  # disable
    link.drain()
    assert link.wait("ATTITUDE", 1.0) is None
    with pytest.raises(CommandError) as exc:
        link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5)
    assert exc.value.result == M.MAV_RESULT_UNSUPPORTED


def test_request_message_ping_params_and_unknown_commands(sitl_factory):
    s = sitl_factory("--personality", "ardupilot", "--imu-warmup", "0")
    link = s.link()
    link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert link.wait("AUTOPILOT_VERSION", 2) is not None
    link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, use_int=True)
    home = link.wait("HOME_POSITION", 2)
    assert home is not None and home.latitude == int(47.397742 * 1e7)
    with pytest.raises(CommandError) as exc:
        link.command(31337)
    assert exc.value.result == M.MAV_RESULT_UNSUPPORTED
    link.send(link.mav.ping_encode(123456, 7, 0, 0))
    pong = link.wait("PING", 2)
    assert pong.time_usec == 123456 and pong.seq == 7 and pong.target_system == 245
    link.send(link.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8, M.MAV_PARAM_TYPE_INT32))
    pv = link.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_OPTIONS", 2)
    assert pv is not None and pv.param_value == 8.0
    link.send(link.mav.param_request_read_encode(1, 1, b"GUID_OPTIONS", -1))
    assert link.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_value == 8.0, 2) is not None


def test_commands_for_another_system_are_ignored(sitl_factory):
    s = sitl_factory()
    link = s.link()
    link.target = 42
    with pytest.raises(CommandError) as exc:
        link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=0.2, retries=1)
    assert exc.value.result is None  # no ACK: not for it
    link.target = 1
    link.drain()
    link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)
    st = link.wait("SYS_STATUS", 2)
    assert st.errors_comm >= 2  # the two foreign commands were counted


def test_signing_rejects_unsigned_commands(sitl_factory):
    key = bytes(range(32))
    s = sitl_factory("--signing-key", key.hex())
    signed = s.link(signing_key=key)
    assert signed.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
    plain = s.link(connect=False)
    with pytest.raises(CommandError) as exc:
        plain.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=0.2, retries=1)
    assert exc.value.result is None
    signed.drain()
    signed.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)
    st = signed.wait("SYS_STATUS", 2)
    assert st.errors_comm >= 2  # the unsigned frames were counted as dropped


def test_bad_setpoints_are_dropped_or_clamped(sitl_factory):
    s = sitl_factory("--speed", LOCKSTEP)
    link = s.link()
    drv = Lockstep(link)
    drv.step(20)
    for q, thrust in (((0.0, 0.0, 0.0, 0.0), 0.3), ((math.nan, 0, 0, 0), 0.3), ((1, 0, 0, 0), math.inf)):
        link.send(link.mav.set_attitude_target_encode(0, 1, 1, 7, list(q), 0, 0, 0, thrust))
    drv.step(2)
    link.drain()
    link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)
    assert link.wait("SYS_STATUS", 2).errors_comm >= 3
    before = link.codec.stats.messages
    drv.step(5, thrust=7.0)  # out of [0, 1]: clamped, not dropped (the lockstep advanced on each)
    assert link.codec.stats.messages > before


def test_fuzz_flood_keeps_the_vehicle_hovering(sitl_factory):
    """Random and mutated frames at ~3000/s for 3 s against a vehicle hovering in HOLD."""
    import random
    import time

    s = sitl_factory("--speed", "1", "--start-ned", "0,0,0")
    link = s.link()
    link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan, math.nan)  # to MIS_TAKEOFF_ALT, 2.5 m
    hold = link.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD
                     and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10)
    assert hold is not None
    rng = random.Random(5)
    good = link.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(link.mav)
    sent = 0
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end and sent < 12000:
        kind = rng.random()
        if kind < 0.4:
            data = os.urandom(rng.randint(1, 280))
        elif kind < 0.8:  # mutate one byte of a valid frame (CRC fails)
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            data = bytes(b)
        else:  # a valid header with an unknown message id
            b = bytearray(good)
            b[7:10] = (0xFF, 0xFF, 0x00)
            data = bytes(b)
        link.send_bytes(data)
        sent += 1
        if sent % 300 == 0:
            link.poll(0)
    link.drain()
    link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)
    st = link.wait("SYS_STATUS", 3)
    assert st.errors_comm >= 0.5 * sent  # most of the garbage is accounted for (some mutations stay valid)
    link.drain()
    lpn = link.wait("LOCAL_POSITION_NED", 2)
    assert lpn.z == pytest.approx(-2.5, abs=0.15)  # still hovering where it was
    hb = link.wait("HEARTBEAT", 2)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == HOLD


@pytest.mark.parametrize("args,key,reason", [
    (["--mavlink", "bogus:1"], "--mavlink", "not a connection string"),
    (["--signing-key", "abcd"], "--signing-key", "64 hex digits"),
    (["--sysid", "300"], "--sysid", "must be 1-255"),
    (["--offboard-loss-timeout", "-1"], "--offboard-loss-timeout", "must be > 0"),
    (["--start-ned", "1,2"], "--start-ned", "N,E,D"),
    (["--scenario-start-s", "-13"], "--scenario-start-s", "must be > 0"),
])
def test_bad_sitl_arguments_exit_2_with_the_reason(args, key, reason):
    import subprocess
    import sys

    from tests.sitl.conftest import REPO

    r = subprocess.run([sys.executable, "-m", "sitl.cli", "run", *args, "--duration", "1"], capture_output=True,
                       text=True, cwd=REPO, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert key in r.stderr and reason in r.stderr, r.stderr


def test_heartbeat_cannot_be_switched_off_and_absurd_intervals_are_denied_with_a_reason(sitl_factory):
    s = sitl_factory("--speed", "4")
    link = s.link()
    for mid, interval, why in ((M.MAVLINK_MSG_ID_HEARTBEAT, -1, "HEARTBEAT cannot be switched off"),
                               (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 3e38, "must be -1, 0 or"),
                               (M.MAVLINK_MSG_ID_ATTITUDE, 10.0, "must be -1, 0 or")):
        with pytest.raises(CommandError) as err:
            link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval)
        assert err.value.result == M.MAV_RESULT_DENIED and why in err.value.text
    link.drain()
    assert link.wait("HEARTBEAT", 2.0) is not None  # still beating
    assert link.wait("LOCAL_POSITION_NED", 1.0) is not None  # at its old rate


def test_param_set_out_of_range_is_refused_with_the_reason_and_the_value_kept(sitl_factory):
    s = sitl_factory("--speed", "4")
    link = s.link()
    link.send(link.mav.param_set_encode(1, 1, b"MPC_LAND_SPEED", 21196.0, M.MAV_PARAM_TYPE_REAL32))
    text = link.wait(lambda m: m.get_type() == "STATUSTEXT" and "MPC_LAND_SPEED" in m.text, 3.0)
    value = link.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_LAND_SPEED", 3.0)
    assert text is not None and "within" in text.text
    assert value is not None and value.param_value == pytest.approx(0.7)


def test_signing_from_a_key_file_rejects_a_replay_from_an_earlier_run(sitl_factory, tmp_path):
    from mavlink_bridge.mavlink.signing import Signing

    key = bytes(range(32))
    (tmp_path / "key").write_text(key.hex())
    s = sitl_factory("--signing-key-file", str(tmp_path / "key"))
    client = Signing(key)
    link = s.link(signing=client)
    frames = [link.codec.encode(link.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                              M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))]
    link.send_bytes(frames[0])
    assert link.wait("AUTOPILOT_VERSION", 3) is not None  # accepted, signed
    s.stop()  # its timestamps persist beside the key
    assert (tmp_path / "key.timestamps.json").is_file()
    s2 = sitl_factory("--signing-key-file", str(tmp_path / "key"))
    # another client (sysid 246) says hello: the replayed stream (sysid 245) is known only from the state
    # file; without it, a frame a few seconds old would pass as a new stream (within the rules' minute)
    link2 = s2.link(signing=Signing(key), system=246)
    link2.drain()
    link2.send_bytes(frames[0])  # the recorded frame of the earlier run, replayed
    assert link2.wait("AUTOPILOT_VERSION", 1.5) is None
    link2.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)  # a fresh signed command works
    assert link2.wait("SYS_STATUS", 2).errors_comm >= 1  # the replay was counted as dropped


def test_an_allow_list_lets_other_systems_read_but_not_command(sitl_factory):
    gcs_port = free_udp_port()  # a link of its own: a PX4 link answers its first partner alone
    s = sitl_factory("--trusted-sysids", "245", "--mavlink", f"udpin:127.0.0.1:{gcs_port}")
    trusted = s.link()  # sysid 245, the VehicleLink default
    other = VehicleLink(f"udpout:127.0.0.1:{gcs_port}", system=200)
    assert other.connect(20.0) is not None
    rate = (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYS_STATUS, 500_000)
    for cmd in (rate, (M.MAV_CMD_COMPONENT_ARM_DISARM, 1)):
        with pytest.raises(CommandError) as exc:
            other.command(*cmd, timeout_s=0.5, retries=0)
        assert exc.value.result == M.MAV_RESULT_DENIED
    other.send(other.mav.param_set_encode(1, 1, b"MPC_LAND_SPEED", 2.5, M.MAV_PARAM_TYPE_REAL32))
    other.drain()
    # reading is allowed: a message on request, a parameter
    assert other.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
    other.send(other.mav.param_request_read_encode(1, 1, b"MPC_LAND_SPEED", -1))
    pv = other.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_LAND_SPEED", 2)
    assert pv is not None and pv.param_value != 2.5  # the untrusted PARAM_SET was dropped
    trusted.drain()
    assert trusted.command(*rate).result == 0  # the trusted system may write
    trusted.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)
    assert trusted.wait("SYS_STATUS", 2).errors_comm >= 3  # the untrusted commands and PARAM_SET, counted


def test_the_ardupilot_personality_streams_nothing_but_its_heartbeat_until_asked(sitl_factory):
    s = sitl_factory("--personality", "ardupilot", "--imu-warmup", "0")
    link = s.link()
    import time

    link.drain()
    seen: set[str] = set()
    end = time.monotonic() + 1.5  # what 1.5 s brings, unasked
    while time.monotonic() < end:
        seen |= {m.get_type() for m in link.poll(0.1)}
    link.backlog.clear()
    assert "HEARTBEAT" in seen and not seen & {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "SYS_STATUS"}, seen
    link.send(link.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1))
    assert link.wait("LOCAL_POSITION_NED", 3) is not None
    assert link.wait("ATTITUDE_QUATERNION", 1.0) is None  # another group: still off
    link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20_000)
    assert link.wait("ATTITUDE_QUATERNION", 3) is not None

"""Faults injected into real flights through a relay between the SITL and the companion, each judged by
the SITL's ground truth (``sitl run --truth-summary``), never by what the companion says of itself.

The relay re-encodes what it changes with pymavlink (sender, sequence, CRC): the companion sees
well-formed frames that lie. Each test asserts what really happened to the vehicle (distance, touchdown
speed, armed at the end) and that the companion did not call it a success.
"""
from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import pytest

from tests.flying import Relay, edited
from tests.sitl.conftest import REPO, free_udp_port

pytestmark = pytest.mark.slow  # flights of the companion against the SITL, each a subprocess pair

LAND_SPEED_M_S = 0.7  # the SITL's LAND descent (PX4's MPC_LAND_SPEED default)


class AfterTakeoff:
    """A frame edit that starts ``after_s`` of vehicle time after the vehicle first climbed above
    ``altitude_m`` (seen in the SITL's own LOCAL_POSITION_NED) and lasts ``for_s`` (forever by default)."""

    def __init__(self, fault, after_s: float = 3.0, for_s: float = float("inf"), altitude_m: float = 1.0) -> None:
        self.fault, self.after_s, self.for_s, self.altitude_m = fault, after_s, for_s, altitude_m
        self.t_airborne_ms: int | None = None
        self.t_ms = 0
        self.applied = 0

    def active(self) -> bool:
        if self.t_airborne_ms is None:
            return False
        dt = (self.t_ms - self.t_airborne_ms) / 1000.0
        return self.after_s <= dt < self.after_s + self.for_s

    def watch(self, msg: Any) -> None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            self.t_ms = msg.time_boot_ms
            if self.t_airborne_ms is None and -msg.z > self.altitude_m:
                self.t_airborne_ms = msg.time_boot_ms

    def telemetry(self, msg: Any) -> Any:
        self.watch(msg)
        if self.active():
            out = self.fault(msg)
            self.applied += out is not msg or getattr(msg, "_edited", False)
            return out
        return msg


def _fly_through(flight, relay_setup, *companion: str, mission: str = "hover", sitl=(), timeout: float = 240,
                 scenario: str | None = None):
    """A SITL (under ``scenario``, configs/scenarios/, or none), a relay in front of the companion set up by
    ``relay_setup(relay)``, a flight; returns the companion's result, its metrics and the SITL's truth."""
    f = flight(*sitl, scenario=scenario)
    companion_port = free_udp_port()
    relay = Relay(f.port, companion_port)
    try:
        relay_setup(relay)
        f.port = companion_port
        r, m = f.fly(*companion, "--quiet", mission=mission, timeout=timeout, lockstep="--speed" not in sitl)
    finally:
        relay.close()
    truth = f.truth()
    return r, m, truth, relay


def _assert_safe_end(truth: dict, r) -> None:
    """The vehicle ended on the ground, disarmed, and never hit it faster than LAND's speed + 0.3 m/s."""
    text = r.stdout + r.stderr + json.dumps(truth)
    assert truth["on_ground"] and not truth["armed"], text
    assert truth["max_touchdown_speed_m_s"] <= LAND_SPEED_M_S + 0.3, text


def test_a_persistent_100_m_position_offset_is_handed_to_land_where_the_vehicle_really_is(flight):
    """From 3 s into the hover, every position the companion hears is 100 m further north. It must not
    chase it: the jump is implausible, a run of them a failed sensor, and the vehicle's LAND takes over."""
    fault = AfterTakeoff(lambda m: edited(m, x=m.x + 100.0) if m.get_type() == "LOCAL_POSITION_NED" else m)

    def setup(relay):
        relay.to_companion = fault.telemetry

    r, m, truth, relay = _fly_through(flight, setup, "--controller", "bsnn")
    assert fault.applied > 10
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stdout + r.stderr
    assert "LAND" in r.stdout, r.stdout
    assert truth["max_distance_m"] < 3.0, truth  # it stayed where it was
    _assert_safe_end(truth, r)


def test_position_and_velocity_of_1e30_are_handed_to_land_where_the_vehicle_really_is(flight):
    fault = AfterTakeoff(lambda m: edited(m, x=1e30, vx=1e30) if m.get_type() == "LOCAL_POSITION_NED" else m)

    def setup(relay):
        relay.to_companion = fault.telemetry

    r, m, truth, relay = _fly_through(flight, setup, "--controller", "ladrc")
    assert fault.applied > 10
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stdout + r.stderr
    assert truth["max_distance_m"] < 3.0, truth
    _assert_safe_end(truth, r)


def test_forged_full_thrust_for_one_second_is_never_reported_as_a_success(flight):
    """Someone on the link rewrites the companion's thrust to 1.0 for 1 s of vehicle time, 3 s into a hover in
    a steady wind (so that the companion's attitude leans into it). The vehicle really climbs (truth); the
    companion never reports success; whatever touchdown follows is at a safe speed or reported as an impact.
    The vehicle's ATTITUDE_TARGET shows the companion's attitude at a thrust it never sent: its setpoints
    altered on the way, handed to its LAND on that (exit 6) 1.6 m above the hover, with no HEARTBEAT waited
    for. It was caught by the envelope's speed limit before (7.7 m/s, exit 7, 5.3 m above it in calm air; a
    level attitude, which the vehicle's own loop could ask for too, waits for the HEARTBEAT, and the
    envelope comes first)."""
    fault = AfterTakeoff(lambda m: m, for_s=1.0)

    def setup(relay):
        relay.to_companion = fault.telemetry  # the clock, from the vehicle's telemetry

        def forge(msg):
            if msg.get_type() == "SET_ATTITUDE_TARGET" and fault.active():
                fault.applied += 1
                return edited(msg, thrust=1.0)
            return msg
        relay.to_vehicle = forge

    r, m, truth, relay = _fly_through(flight, setup, "--controller", "pid", scenario="zoo_hover_wind")
    assert fault.applied > 20  # setpoints forged until the companion stopped sending
    assert truth["max_altitude_m"] > 1.5 + 1.0, truth  # the forgery was real: the vehicle climbed
    assert r.returncode == 6 and "the companion's setpoints reach the vehicle altered" in r.stdout, r.stdout
    assert "thrust 1.00" in r.stdout and m["foreign_setpoints"] >= 3, m
    assert truth["max_altitude_m"] < 1.5 + 3.0, truth
    if truth["max_touchdown_speed_m_s"] > LAND_SPEED_M_S + 0.3:
        assert "impact" in r.stdout, (r.stdout, truth)
    assert truth["on_ground"] and not truth["armed"], truth


def test_a_landed_state_forged_in_the_hover_changes_nothing(flight):
    """For 3 s of the hover at 1.5 m every EXTENDED_SYS_STATE says ON_GROUND (a land detector firing in the
    air, or a frame that lies). Believed, it was an unexpected touchdown: the companion asked for the LAND
    and streamed zero thrust in the air until it was taken. Not believed 1 m up or more (counted): the
    mission completes (exit 0), and the vehicle came down once, at its landing."""
    from mavlink_bridge.mavlink.wire import mavlink as M

    fault = AfterTakeoff(lambda m: edited(m, landed_state=M.MAV_LANDED_STATE_ON_GROUND)
                         if m.get_type() == "EXTENDED_SYS_STATE" else m, for_s=3.0)

    def setup(relay):
        relay.to_companion = fault.telemetry

    r, m, truth, relay = _fly_through(flight, setup, "--controller", "ladrc")
    assert fault.applied >= 4
    assert r.returncode == 0 and m["exit_code"] == 0, r.stdout + r.stderr
    assert m["rejected_messages"] >= fault.applied
    assert truth["touchdown_count"] == 1 and truth["max_distance_m"] < 0.5, truth
    _assert_safe_end(truth, r)


def test_one_heartbeat_forged_with_another_mode_in_the_hover_changes_nothing(flight):
    """3 s into the hover one HEARTBEAT of the vehicle's says HOLD. Believed, it ended the flight (exit 3), the
    companion stopped streaming, and the vehicle, still in OFFBOARD, fell to its offboard-loss failsafe. Now
    the next HEARTBEAT says OFFBOARD again: the mission completes (exit 0), the vehicle landed once, softly."""
    hold = 4 << 16 | 3 << 24  # PX4 AUTO.LOITER

    def forge(m):
        if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and fault.applied == 0:
            return edited(m, custom_mode=hold)
        return m

    fault = AfterTakeoff(forge)

    def setup(relay):
        relay.to_companion = fault.telemetry

    r, m, truth, relay = _fly_through(flight, setup, "--controller", "ladrc")
    assert fault.applied == 1
    assert r.returncode == 0 and m["exit_code"] == 0, r.stdout + r.stderr
    assert m["mode_changes"] >= 2, m  # seen: to HOLD and back
    assert truth["touchdown_count"] == 1 and truth["max_distance_m"] < 0.5, truth
    assert truth["realtime_fallback_offboard_s"] == 0.0, truth  # the stream never stopped
    _assert_safe_end(truth, r)


PERSONALITY_ARGS = {"px4": (), "ardupilot": ("--personality", "ardupilot", "--imu-warmup", "0")}


def _wait_disarmed(f) -> Any:
    """The vehicle's own HEARTBEAT saying disarmed, on the SITL's second port (30 s at most), or None."""
    from mavlink_bridge.mavlink.client import VehicleLink
    from mavlink_bridge.mavlink.wire import mavlink as M

    watch = VehicleLink(f"udpout:127.0.0.1:{f.observer_port}")
    try:
        watch.send(watch.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4))
        return watch.wait(lambda msg: msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1
                          and not msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 30.0)
    finally:
        watch.close()


def _hover_through(flight, personality: str, fault: AfterTakeoff):
    """A hover under `ladrc` through a relay whose frames to the companion pass ``fault``: the flight, the
    companion's result and metrics."""
    f = flight(*PERSONALITY_ARGS[personality], scenario=None)
    companion_port = free_udp_port()
    relay = Relay(f.port, companion_port)
    relay.to_companion = fault.telemetry
    f.port = companion_port
    try:
        r, m = f.fly("--controller", "ladrc", "--quiet", mission="hover")
    finally:
        relay.close()
    return f, r, m


def _assert_landed_at_once(f, offboard_s: float) -> None:
    """The vehicle disarmed (its own HEARTBEAT says so), in LAND, out of its offboard mode within
    ``offboard_s`` of the companion's last setpoint (the companion's LAND, not a failsafe's), near where it
    hovered, on the ground, softly."""
    assert _wait_disarmed(f) is not None, "the vehicle was left armed"
    truth = f.truth()
    assert truth["realtime_fallback_offboard_s"] < offboard_s and truth["mode"] == "LAND", truth
    assert truth["max_distance_m"] < 0.5 and truth["max_altitude_m"] < 1.8, truth
    assert truth["on_ground"] and not truth["armed"], truth
    assert truth["max_touchdown_speed_m_s"] <= LAND_SPEED_M_S + 0.3, truth


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_disarm_forged_in_the_hover_is_a_failed_flight_and_the_vehicle_is_landed(flight, personality):
    """From 3 s into the hover every HEARTBEAT of the vehicle's says disarmed. The companion streamed on to a
    vehicle it was told could not fly, and ended a success (exit 0). Then, the HEARTBEATs saying so for 1.5 s, a
    disarm in the air, exit 6, and the vehicle, armed all along, was left to lose its setpoints: PX4's
    offboard-loss failsafe landed it 1 s later, but ArduCopter in GUIDED_NOGPS only levels and holds its
    altitude after GUID_TIMEOUT, and stays there. Now the companion asks its LAND on the way out: on both the
    vehicle leaves its offboard mode at once, lands and disarms (the SITL's real HEARTBEATs, watched on a second
    port)."""
    from mavlink_bridge.mavlink.wire import mavlink as M

    fault = AfterTakeoff(lambda m: edited(m, base_mode=m.base_mode & ~M.MAV_MODE_FLAG_SAFETY_ARMED)
                         if m.get_type() == "HEARTBEAT" else m)
    f, r, _ = _hover_through(flight, personality, fault)
    assert fault.applied >= 2
    assert r.returncode == 6 and "disarmed in flight, 1.5 m up" in r.stdout, r.stdout + r.stderr
    assert "the vehicle was asked to LAND" in r.stdout, r.stdout
    _assert_landed_at_once(f, 0.3)  # PX4's failsafe would have come 1 s after the last setpoint


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_companion_that_fails_in_flight_asks_the_land_before_the_exception_leaves_it(flight, personality):
    """The flight run in this process (:func:`companion.flight.shell.fly`, the SITL in lockstep), its progress
    callback raising once the mission is flown: the exception leaves :func:`fly`, as any bug's would, but
    the vehicle's LAND has gone out first. Before, the stream just stopped: PX4 landed on its offboard-loss
    failsafe, ArduCopter hovered on in GUIDED_NOGPS, armed."""
    from companion.config import load_companion, load_mission
    from companion.flight.shell import fly

    f = flight(*PERSONALITY_ARGS[personality], scenario=None)
    cfg = load_companion(None)
    cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, lockstep=True))
    statuses: list[str] = []

    def progress(message: str) -> None:
        statuses.append(message)
        if message.startswith("mission"):
            raise RuntimeError("a callback that fails in flight")

    with pytest.raises(RuntimeError, match="fails in flight"):
        fly(cfg, load_mission(REPO / "configs" / "missions" / "hover.toml"),
            connection=f"udpin:127.0.0.1:{f.port}", progress=progress, wall_timeout_s=120.0)
    assert statuses and statuses[-1].startswith("mission")
    _assert_landed_at_once(f, 0.5)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_heartbeats_lost_in_the_hover_end_exit_4_and_the_vehicle_is_landed(flight, personality):
    """From 3 s into the hover no HEARTBEAT of the vehicle's reaches the companion (its positions do): link
    lost, a level hold, exit 4 after ``link_lost_exit_s``. It stopped streaming and nothing more: PX4 landed on
    its offboard-loss failsafe, ArduCopter hovered on, level, in GUIDED_NOGPS. Now the LAND goes out with the
    end, blind (the uplink may still carry it): on both the vehicle lands and disarms."""
    fault = AfterTakeoff(lambda m: None if m.get_type() == "HEARTBEAT" else m)
    f, r, m = _hover_through(flight, personality, fault)
    assert r.returncode == 4 and "link lost: no HEARTBEAT" in r.stdout, r.stdout + r.stderr
    assert "the vehicle was asked to LAND" in r.stdout and m["link_losses"] == 1, r.stdout
    _assert_landed_at_once(f, 0.5)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_second_client_streaming_setpoints_on_another_port_is_seen_and_the_vehicle_handed_to_land(flight,
                                                                                                   personality):
    """Real time (a second client would step a lockstep SITL): from 3 s into the hover a client on the SITL's
    second port (a ground station's script) streams its own SET_ATTITUDE_TARGET at 50 Hz, 15° of roll, and the
    vehicle in its offboard mode flies it between the companion's. The companion's telemetry shows only a
    drift; the vehicle's ATTITUDE_TARGET shows setpoints the companion never sent. It hands the vehicle to its
    LAND (exit 6, said so), and the vehicle really lands softly near where it was. PX4 echoes the attitude: the
    other streams the thrust the vehicle flies, so its attitude alone gives it away. ArduCopter echoes the
    thrust alone: the other streams a thrust near the hover's, 0.33 (what 15° of roll needs on the bundled
    vehicle), which the companion never sends to 1e-5."""
    import threading
    import time

    from mavlink_bridge.mavlink.client import VehicleLink
    from mavlink_bridge.mavlink.wire import mavlink as M

    ardupilot = personality == "ardupilot"
    f = flight("--speed", "1", *PERSONALITY_ARGS[personality], scenario=None)
    stop = threading.Event()
    sent: list[float] = []  # wall time of each setpoint the intruder sent
    roll_15 = [math.cos(math.radians(7.5)), math.sin(math.radians(7.5)), 0.0, 0.0]

    def intrude() -> None:
        link = VehicleLink(f"udpout:127.0.0.1:{f.observer_port}")
        airborne_ms: int | None = None
        t_ms, next_hb, next_sp = 0, 0.0, 0.0
        thrust: float | None = 0.33 if ardupilot else None
        end = time.monotonic() + 120.0  # bounded: at most 2 minutes, at most 3000 setpoints
        try:
            while not stop.is_set() and time.monotonic() < end and len(sent) < 3000:
                if time.monotonic() >= next_hb:
                    link.send(link.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4))
                    if ardupilot and not t_ms:  # ArduPilot sends a link nothing but its HEARTBEAT until asked
                        link.send(link.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                               M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000,
                                                               0, 0, 0, 0, 0))
                    next_hb = time.monotonic() + 1.0
                for msg in link.poll(max(0.0, min(next_sp, next_hb) - time.monotonic())):
                    if msg.get_type() == "LOCAL_POSITION_NED":
                        t_ms = msg.time_boot_ms
                        if airborne_ms is None and -msg.z > 1.0:
                            airborne_ms = t_ms
                    elif msg.get_type() == "ATTITUDE_TARGET" and not sent and not ardupilot:
                        thrust = msg.thrust  # what the vehicle flies: the companion's thrust
                due = time.monotonic() >= next_sp
                if due and airborne_ms is not None and t_ms - airborne_ms >= 3000 and thrust is not None:
                    # on its own 50 Hz clock: a script answering the vehicle's telemetry as the companion does
                    # lands just before the companion's setpoint at every instant, and is rarely flown
                    link.send(link.mav.set_attitude_target_encode(t_ms, 1, 1, 7, roll_15, 0.0, 0.0, 0.0, thrust))
                    sent.append(time.monotonic())
                if due:
                    next_sp = time.monotonic() + 0.02
        finally:
            link.close()

    intruder = threading.Thread(target=intrude, daemon=True)
    intruder.start()
    try:
        r, m = f.fly("--controller", "ladrc", "--quiet", mission="hover", lockstep=False)
    finally:
        stop.set()
        intruder.join(5)
    truth = f.truth()
    assert len(sent) >= 20, "the second client streamed"
    assert r.returncode == 6 and "another source commands the vehicle" in r.stdout, r.stdout + r.stderr
    assert m["foreign_setpoints"] >= 3, m
    assert truth["mode"] == "LAND" and truth["max_distance_m"] < 1.5, truth
    _assert_safe_end(truth, r)


def test_200_ms_of_link_delay_in_flight_is_measured_and_handed_to_land(flight):
    """Real time (delay means nothing in lockstep): from 3 s into the hover every datagram, each way, is
    200 ms late. The companion measures the round trip (TIMESYNC), hands the vehicle to its LAND and exits
    non-zero; the vehicle really lands softly where it was."""
    def delay_from_then_on(msg):
        fault.watch(msg)
        if fault.active() and relay_ref[0].delay_s == 0.0:
            relay_ref[0].delay_s = 0.2
            fault.applied += 1
        return msg

    fault = AfterTakeoff(lambda m: m)
    relay_ref: list[Relay] = []

    def setup(relay):
        relay_ref.append(relay)
        relay.to_companion = delay_from_then_on

    r, m, truth, relay = _fly_through(flight, setup, "--controller", "ladrc", sitl=("--speed", "1"))
    assert fault.applied == 1 and relay.delay_s == 0.2
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stdout + r.stderr
    assert "link round trip" in r.stdout and "LAND" in r.stdout, r.stdout
    assert truth["max_distance_m"] < 1.0 and truth["max_altitude_m"] < 2.5, truth
    _assert_safe_end(truth, r)


def test_other_systems_heartbeats_and_a_nan_and_a_zero_quaternion_change_nothing(flight):
    """While the companion flies the hover, a second autopilot (sysid 2, a disarmed quadrotor in HOLD), a
    spoofed HOLD heartbeat (sysid 7) and a fixed wing (sysid 3) send to the companion's own port, and the
    relay turns one attitude into NaNs and one into a zero quaternion. All counted, none changes the
    flight: the mission completes (exit 0) and the vehicle really stayed on its reference."""
    import socket
    import threading

    from mavlink_bridge.mavlink.wire import Codec
    from mavlink_bridge.mavlink.wire import mavlink as M

    broken: list[str] = []

    def break_attitude(msg):
        if msg.get_type() == "ATTITUDE_QUATERNION" and fault.active() and len(broken) < 2:
            broken.append("nan" if not broken else "zero")
            q = (float("nan"),) * 4 if len(broken) == 1 else (0.0,) * 4
            return edited(msg, q1=q[0], q2=q[1], q3=q[2], q4=q[3])
        return msg

    fault = AfterTakeoff(break_attitude, for_s=5.0)
    strangers = []
    for sysid, mav_type, custom_mode in ((2, M.MAV_TYPE_QUADROTOR, 4 << 16 | 3 << 24),
                                         (7, M.MAV_TYPE_QUADROTOR, 4 << 16 | 3 << 24),
                                         (3, M.MAV_TYPE_FIXED_WING, 0)):
        codec = Codec(sysid, 1)
        strangers.append(codec.encode(codec.mav.heartbeat_encode(mav_type, M.MAV_AUTOPILOT_PX4, 1, custom_mode, 3)))
    stop = threading.Event()
    port: list[int] = []

    def send_strangers() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            n = 0
            while not stop.wait(0.05) and n < 2000:  # bounded: 20 Hz for at most 100 s
                if fault.t_airborne_ms is not None:
                    for frame in strangers:
                        s.sendto(frame, ("127.0.0.1", port[0]))
                        n += 1

    def setup(relay):
        relay.to_companion = fault.telemetry
        port.append(relay.forward[1])
        threading.Thread(target=send_strangers, daemon=True).start()

    try:
        r, m, truth, relay = _fly_through(flight, setup, "--controller", "bsnn")
    finally:
        stop.set()
    assert broken == ["nan", "zero"]
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stdout + r.stderr
    assert m["foreign_messages"] >= 30 and m["rejected_messages"] >= 2, m
    assert m["setpoint_echoes"] >= 100 and m["foreign_setpoints"] == 0, m  # the vehicle flew the companion's alone
    assert m["rmse_position_m"] < 0.02
    assert truth["max_distance_m"] < 0.1 and truth["max_altitude_m"] < 1.7, truth
    _assert_safe_end(truth, r)

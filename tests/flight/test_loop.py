"""The flight loop on its own: an in-memory link carrying real pymavlink-encoded frames, a scripted
autopilot on the other end, and a manual clock (no sockets to a vehicle, no sleeps, no subprocess)."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, cast

import pytest

from companion.config import CompanionConfig, load_companion, load_mission
from companion.flight.loop import LOCKSTEP_FALLBACK_S, FlightLoop, FlightResult, LockstepClock, WallClock
from companion.flight.offboard import (
    EXIT_COMMAND_FAILED,
    EXIT_ENVELOPE,
    EXIT_LEFT_OFFBOARD,
    EXIT_MISSION_FAILED,
    MODE_CONFIRM_S,
    Phase,
)
from companion.flight.recorder import FlightRecorder
from mavlink_bridge.common.configfile import builtin_config
from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.endpoints import MemoryEndpoint, memory_pair
from mavlink_bridge.mavlink.modes import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    LandedState,
    MavAutopilot,
    MavCmd,
    MavResult,
    MavType,
    Px4AutoSub,
    Px4Main,
    px4_custom_mode,
)
from mavlink_bridge.mavlink.wire import Codec

HOLD = px4_custom_mode(Px4Main.AUTO, Px4AutoSub.LOITER)
OFFBOARD = px4_custom_mode(Px4Main.OFFBOARD)


class ManualClock:
    """``now`` and ``wall`` advanced by the test."""

    def __init__(self) -> None:
        self.t = 100.0

    def wall(self) -> float:
        return self.t


class ScriptedAutopilot:
    """A PX4-like autopilot reduced to its wire behaviour: answers commands by ``results``, reports its
    mode, armed state and telemetry (the vehicle climbs to wherever the setpoints' thrust takes it is not
    modelled: it stays at ``position_ned_m``)."""

    def __init__(self, end: MemoryEndpoint, sysid: int = 1) -> None:
        self.end = end
        self.codec = Codec(sysid, 1)
        self.mav = self.codec.mav
        self.mode = HOLD
        self.armed = False
        self.results: dict[int, int] = {}
        self.silent: set[int] = set()  # commands never answered (their ACKs lost)
        self.plain_disarm_ignored = False  # ACCEPTED, yet armed: its land detector has not fired
        self.t_ms = 0
        self.position_ned_m = (0.0, 0.0, 0.0)
        self.velocity_ned_m_s = (0.0, 0.0, 0.0)
        self.send_position = True
        self.received: list[Any] = []
        self.mode_changes_ignored = False  # ACCEPTED, yet the mode stays (a vehicle that lies)
        self._next_hb_ms = 0
        self.timesync_delay_ms = 0  # how late TIMESYNCs are answered (the link's round trip)
        self._timesync: list[tuple[int, int]] = []
        self.echo_period_ms = 0  # ATTITUDE_TARGET of the setpoint flown this often (PX4: 100), while armed
        self.second_source: tuple[tuple[float, float, float, float], float] | None = None
        """(q, thrust) of another client, which the vehicle flies every other echo (interleaved)"""
        self.own_setpoint = ((1.0, 0.0, 0.0, 0.0), 0.35)  # what its own loop asks for out of OFFBOARD (echoed)
        self._flown: tuple[tuple[float, float, float, float], float] | None = None
        self._echoes = 0

    def send(self, msg: Any) -> None:
        self.end.send(self.codec.encode(msg))

    def heartbeat(self, mode: int | None = None, sysid: int | None = None, mav_type: int = MavType.QUADROTOR) -> None:
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        msg = self.mav.heartbeat_encode(mav_type, MavAutopilot.PX4, base, self.mode if mode is None else mode, 4)
        if sysid is None:
            self.send(msg)
        else:  # another system on the same link
            other = Codec(sysid, 1)
            self.end.send(other.encode(msg))

    def step(self, dt_ms: int = 10) -> None:
        """Answer what arrived, then advance ``dt_ms`` and send the telemetry of that instant."""
        for data, _ in self.end.recv():
            for m in self.codec.decode(data):
                self.received.append(m)
                if m.get_type() == "COMMAND_LONG" and m.command not in self.silent:
                    result = self.results.get(m.command, MavResult.ACCEPTED)
                    if result == MavResult.ACCEPTED:
                        if m.command == MavCmd.DO_SET_MODE and not self.mode_changes_ignored:
                            self.mode = px4_custom_mode(int(m.param2))
                        elif m.command == MavCmd.COMPONENT_ARM_DISARM:
                            if m.param1 == 1.0 or not self.plain_disarm_ignored or m.param2 == 21196.0:
                                self.armed = m.param1 == 1.0
                    self.send(self.mav.command_ack_encode(m.command, result))
                elif m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    self._timesync.append((self.t_ms + self.timesync_delay_ms, m.ts1))
                elif m.get_type() == "SET_ATTITUDE_TARGET" and self.mode == OFFBOARD:
                    self._flown = (cast(Any, tuple(m.q)), m.thrust)
        self.t_ms += dt_ms
        if self.echo_period_ms and self.t_ms % self.echo_period_ms == 0 and self._flown is not None and self.armed:
            self._echoes += 1
            q, thrust = self.second_source if self.second_source and self._echoes % 2 else self._flown
            if self.mode != OFFBOARD:
                q, thrust = self.own_setpoint
            self.send(self.mav.attitude_target_encode(self.t_ms, 7, list(q), 0.0, 0.0, 0.0, thrust))
        if self.t_ms >= self._next_hb_ms:
            self.heartbeat()
            landed = LandedState.ON_GROUND if self.position_ned_m[2] > -0.05 else LandedState.IN_AIR
            self.send(self.mav.extended_sys_state_encode(0, landed))
            self._next_hb_ms = self.t_ms + 500
        if self.send_position:
            n, e, d = self.position_ned_m
            self.send(self.mav.local_position_ned_encode(self.t_ms, n, e, d, *self.velocity_ned_m_s))
            self.send(self.mav.attitude_quaternion_encode(self.t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        # the TIMESYNC replies due at this instant after its telemetry, as the SITL sends them
        for _due, ts1 in [x for x in self._timesync if x[0] <= self.t_ms]:
            self.send(self.mav.timesync_encode(self.t_ms * 1_000_000, ts1))
        self._timesync = [x for x in self._timesync if x[0] > self.t_ms]

    def setpoints(self) -> list[Any]:
        return [m for m in self.received if m.get_type() == "SET_ATTITUDE_TARGET"]

    def commands(self, command: int) -> list[Any]:
        return [m for m in self.received if m.get_type() == "COMMAND_LONG" and m.command == command]


@pytest.fixture
def config() -> CompanionConfig:
    cfg = load_companion(None)
    off = dataclasses.replace(cfg.offboard, arm_max_wait_s=3.0, stale_hold_s=1.0)
    return dataclasses.replace(cfg, offboard=off, link=dataclasses.replace(cfg.link, profile="auto"))


def make_loop(config: CompanionConfig, clock: Any,
              progress: Any = None) -> tuple[FlightLoop, VehicleLink, ScriptedAutopilot]:
    ours, theirs = memory_pair()
    link = VehicleLink(ours, config.link.system_id, config.link.component_id)
    recorder = FlightRecorder(None, (config.link.system_id, config.link.component_id))
    loop = FlightLoop(config, load_mission(builtin_config("missions/hover.toml")), link, clock, recorder,
                      progress=progress)
    return loop, link, ScriptedAutopilot(theirs)


def run(loop: FlightLoop, link: VehicleLink, ap: ScriptedAutopilot, clock: ManualClock, seconds: float,
        until: Any = None) -> FlightResult | None:
    """Advance vehicle and clock 10 ms at a time; the loop's result, or None when time ran out or
    ``until(loop)`` became true."""
    for _ in range(int(seconds * 100)):
        clock.t += 0.01
        ap.step(10)
        result = loop.tick(link.poll(0.0))
        if result is not None:
            return result
        if until is not None and until(loop):
            return None
    return None


def test_arming_refused_retries_at_its_period_then_ends_with_exit_5(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    ap.results[MavCmd.COMPONENT_ARM_DISARM] = MavResult.DENIED
    result = run(loop, link, ap, clock, 20.0)
    assert result is not None and result.exit_code == EXIT_COMMAND_FAILED
    assert "arming refused" in result.message
    arms = ap.commands(MavCmd.COMPONENT_ARM_DISARM)
    # one try a retry period (1 s) for the 3 s the config allows: bounded, never a flood
    assert 3 <= len(arms) <= 5, len(arms)
    assert not ap.armed
    assert ap.setpoints(), "the setpoint stream ran while the commands were refused"


def test_in_lockstep_a_refused_arm_is_retried_a_period_after_the_vehicle_answered_on_its_clock(config):
    """ArduCopter refuses to arm through its IMU warm-up, and the companion retries every second. In lockstep
    the ACK (which carries no time) was read together with the next instant's telemetry and taken at that
    instant: each retry came a step late, 1.01 s after the last, and whether a tick read the ACK alone or with
    the next instant was the host's scheduling, so two runs of one seed armed up to 80 ms apart and flew
    different flights. Now the answer is taken at the vehicle's time before it: retries exactly 1 s apart on the
    vehicle's clock, and the instant the loop would answer at is the one before the batch's newer frames."""
    cfg = dataclasses.replace(config, link=dataclasses.replace(config.link, lockstep=True))
    wall = ManualClock()
    loop, link, ap = make_loop(cfg, LockstepClock(wall.wall))
    ap.results[MavCmd.COMPONENT_ARM_DISARM] = MavResult.FAILED
    arm_ms: list[int] = []
    for _ in range(600):  # 6 s of the vehicle's time, one instant a tick
        wall.t += 0.01
        before = len(ap.commands(MavCmd.COMPONENT_ARM_DISARM))
        ap.step(10)
        if len(ap.commands(MavCmd.COMPONENT_ARM_DISARM)) > before:
            arm_ms.append(ap.t_ms - 10)  # received at the instant before this step's
        if loop.tick(link.poll(0.0)) is not None:
            break
    gaps = [b - a for a, b in zip(arm_ms, arm_ms[1:], strict=False)]
    assert len(gaps) >= 2 and all(g == round(1000 * cfg.offboard.arm_retry_period_s) for g in gaps), arm_ms
    # the instant an answer is taken at: the vehicle's newest time-stamped frame before it in the batch
    mav = ap.mav
    ack = mav.command_ack_encode(MavCmd.COMPONENT_ARM_DISARM, MavResult.FAILED)
    later = mav.local_position_ned_encode(5010, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    frames = [m for f in (ack, later) for m in ap.codec.decode(ap.codec.encode(f))]
    assert loop._answered_at(5.01, frames, frames[:1], 5000) == pytest.approx(5.000)
    assert loop._answered_at(5.01, frames[::-1], frames[:1], 5000) == pytest.approx(5.010)


def test_offboard_lost_in_flight_stops_commanding_and_exits_3(config):
    """One HEARTBEAT of another mode (forged, or corrupted past its CRC) ends nothing: it ended the flight
    (exit 3) and the stream, and the vehicle, still in OFFBOARD, fell to its offboard-loss failsafe. The mode
    really changed, the HEARTBEATs saying so for MODE_CONFIRM_S: exit 3, the stream stopped."""
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    assert loop.machine.phase is Phase.TAKEOFF and ap.armed and ap.mode == OFFBOARD
    _climb(loop, link, ap, clock, 1.5)
    changes = loop.telemetry.counters.mode_changes
    ap.heartbeat(mode=HOLD)  # one HEARTBEAT that lies, between two true ones (500 ms apart)
    assert run(loop, link, ap, clock, 3.0) is None
    assert loop.machine.phase in (Phase.TAKEOFF, Phase.MISSION)
    assert loop.telemetry.counters.mode_changes == changes + 2  # to HOLD and back: seen, and flown through
    ap.mode = HOLD  # a failsafe or a pilot took the vehicle
    n_before = len(ap.setpoints())
    result = run(loop, link, ap, clock, 3.0)
    assert result is not None and result.exit_code == EXIT_LEFT_OFFBOARD
    # stopped once two HEARTBEATs said so: the period it took to see the first (0.5 s) and MODE_CONFIRM_S
    assert len(ap.setpoints()) - n_before <= (0.5 + MODE_CONFIRM_S) * 100 + 1


def test_a_foreign_heartbeat_does_not_change_the_flight(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    for _ in range(5):  # a second autopilot (sysid 2) in HOLD, on the same link
        ap.heartbeat(mode=HOLD, sysid=2)
        assert run(loop, link, ap, clock, 0.2) is None
    assert loop.machine.phase in (Phase.TAKEOFF, Phase.MISSION)
    assert loop.telemetry.system_id == 1 and loop.telemetry.counters.foreign_messages >= 5


def _climb(loop: FlightLoop, link: VehicleLink, ap: ScriptedAutopilot, clock: ManualClock, to_m: float = 1.0) -> None:
    """The scripted vehicle climbs at 1 m/s to ``to_m`` (it does not fly what it is sent)."""
    ap.velocity_ned_m_s = (0.0, 0.0, -1.0)
    for k in range(int(to_m * 100) + 1):
        ap.position_ned_m = (ap.position_ned_m[0], ap.position_ned_m[1], -0.01 * k)
        assert run(loop, link, ap, clock, 0.01) is None
    ap.velocity_ned_m_s = (0.0, 0.0, 0.0)


def test_a_landed_state_reported_metres_up_is_not_believed_and_no_thrust_is_cut(config):
    """EXTENDED_SYS_STATE saying ON_GROUND with the vehicle 3 m up (a land detector's false positive, or a frame
    that lies), for 2 s with the LAND unanswered: believed, it was an "unexpected touchdown", and the stream
    went to zero thrust in the air while the LAND was pending (199 setpoints of it). Now counted as rejected,
    and the mission flies on. Within 1 m of the ground the same report is a touchdown."""
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    _climb(loop, link, ap, clock, 3.0)
    assert run(loop, link, ap, clock, 4.0, until=lambda lp: lp.machine.phase is Phase.MISSION) is None
    ap.silent.add(MavCmd.NAV_LAND)
    n, rejected = len(ap.setpoints()), loop.telemetry.counters.rejected_messages
    for _ in range(200):
        ap.send(ap.mav.extended_sys_state_encode(0, LandedState.ON_GROUND))
        assert run(loop, link, ap, clock, 0.01) is None
    ap.step(0)
    sent = ap.setpoints()[n:]
    assert loop.machine.phase is Phase.MISSION and not ap.commands(MavCmd.NAV_LAND)
    assert len(sent) >= 195 and min(s.thrust for s in sent) > 0.05  # flown, never cut
    assert loop.telemetry.counters.rejected_messages - rejected >= 200
    ap.velocity_ned_m_s = (0.0, 0.0, 1.0)  # down at 1 m/s to 0.5 m
    for k in range(250):
        ap.position_ned_m = (0.0, 0.0, -3.0 + 0.01 * k)
        assert run(loop, link, ap, clock, 0.01) is None
    ap.velocity_ned_m_s = (0.0, 0.0, 0.0)
    assert loop.machine.phase is Phase.MISSION and -loop.telemetry.position.z == pytest.approx(0.51)
    ap.send(ap.mav.extended_sys_state_encode(0, LandedState.ON_GROUND))
    assert run(loop, link, ap, clock, 0.05, until=lambda lp: lp.machine.phase is Phase.LAND_CONFIRM) is None
    assert loop.machine.phase is Phase.LAND_CONFIRM  # ... and there the same report is a touchdown
    assert loop._message == "unexpected touchdown during the mission"


@pytest.mark.parametrize("attitude", ["nan", "stopped"])
def test_an_attitude_stream_that_goes_bad_or_stops_is_stale_telemetry_and_the_vehicle_is_handed_to_land(config,
                                                                                                       attitude):
    """The positions flow on; every ATTITUDE_QUATERNION is a NaN (rejected), or none comes. The controller flew
    on the last good attitude, frozen, to the end of the mission (3000 rejected in 30 s, never a hold). Now the
    attitude's age counts as the position's: the hold at the hover thrust, then the vehicle's LAND."""
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    _climb(loop, link, ap, clock, 2.0)
    send = ap.send

    def bad_attitude(msg: Any) -> None:
        if msg.get_type() == "ATTITUDE_QUATERNION":
            if attitude == "stopped":
                return
            msg.q1 = math.nan
        send(msg)

    ap.send = bad_attitude  # type: ignore[method-assign]
    n = len(ap.setpoints())
    assert run(loop, link, ap, clock, 2.0, until=lambda lp: bool(ap.commands(MavCmd.NAV_LAND))) is None
    assert ap.commands(MavCmd.NAV_LAND) and loop.machine.phase is Phase.LAND_CONFIRM
    assert "telemetry stale" in (loop._message or "")
    m_kg, g = config.controller.model.mass_kg, config.controller.model.gravity_m_s2
    hover = config.thrust_map.normalise(m_kg * g, m_kg, g)
    held = [sp for sp in ap.setpoints()[n:] if sp.type_mask == 7]
    assert len(held) >= 0.9 * config.offboard.stale_hold_s * 100  # level at the hover thrust meanwhile
    assert all(abs(sp.thrust - hover) < 1e-6 for sp in held)
    if attitude == "nan":
        assert loop.telemetry.counters.rejected_messages >= 100


def test_stale_telemetry_holds_level_at_hover_thrust_then_asks_to_land(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    _climb(loop, link, ap, clock)
    ap.send_position = False  # heartbeats go on, position and attitude stop
    n_before = len(ap.setpoints())
    assert run(loop, link, ap, clock, 2.5, until=lambda lp: lp.machine.phase is Phase.LAND_CONFIRM) is None
    held = ap.setpoints()[n_before:]
    assert held, "setpoints kept coming while telemetry was stale"
    m, g = config.controller.model.mass_kg, config.controller.model.gravity_m_s2
    hover = config.thrust_map.normalise(m * g, m, g)
    levels = [s for s in held if s.type_mask == 7]
    assert levels and all(abs(s.thrust - hover) < 1e-6 for s in levels)
    assert all(abs(s.q[0] - 1.0) < 1e-6 for s in levels)  # level, at the (zero) heading
    assert loop.machine.phase is Phase.LAND_CONFIRM
    run(loop, link, ap, clock, 0.5)
    assert ap.commands(MavCmd.NAV_LAND), "the vehicle was asked to land"
    assert loop.machine.counters.stale_events == 1


def test_stale_telemetry_before_lift_off_never_lifts_the_vehicle_off_blind(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    ap.send_position = False  # on the ground, armed, taking off: the telemetry stops
    n_before = len(ap.setpoints())
    assert run(loop, link, ap, clock, 2.5, until=lambda lp: lp.machine.phase is Phase.LAND_CONFIRM) is None
    sent = ap.setpoints()[n_before:]  # the take-off flies on the last state for stale_telemetry_s, then holds
    held = [s for s in sent if s.type_mask == 7]
    assert loop.machine.phase is Phase.LAND_CONFIRM and len(held) >= 95 and len(sent) - len(held) <= 32
    assert all(s.thrust == 0.0 and abs(s.q[0] - 1.0) < 1e-6 for s in held)  # level, no thrust: it stays down


def test_lockstep_clock_ticks_on_new_positions_with_the_vehicles_dt_and_resends_a_lost_setpoint(config):
    cfg = dataclasses.replace(config, link=dataclasses.replace(config.link, lockstep=True))
    wall = ManualClock()
    clock = LockstepClock(wall.wall)
    loop, link, ap = make_loop(cfg, clock)
    assert run(loop, link, ap, wall, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    # the loop's clock is the vehicle's: ages and phases run on simulated time
    assert clock.now() == pytest.approx(ap.t_ms / 1000.0)
    ap.step(0)  # collect what was sent (the same instant again: no new position for the loop)
    n = len(ap.setpoints())
    for _ in range(20):  # 20 positions 4 ms apart in vehicle time: 20 control steps of dt 4 ms
        wall.t += 0.001
        ap.step(4)
        loop.tick(link.poll(0.0))
    ap.step(0)  # collect what was sent
    assert len(ap.setpoints()) - n == 20
    assert loop._dts[-1] == pytest.approx(0.004)
    # the vehicle goes quiet (a setpoint was lost): after 40 ms of wall time the last one is resent
    ap.send_position = False
    last = ap.setpoints()[-1]
    before = loop._retransmits
    for _ in range(10):
        wall.t += 0.01
        loop.tick(link.poll(0.0))
    ap.step(0)
    assert loop._retransmits > before
    resent = ap.setpoints()[-1]
    assert (resent.q, resent.thrust, resent.time_boot_ms) == (last.q, last.thrust, last.time_boot_ms)


def test_in_lockstep_the_vehicles_land_is_stepped_one_tick_per_instant_and_a_quiet_vehicle_gets_it_again(config):
    """Handed to its LAND, the vehicle is stepped by a level zero-thrust setpoint per new instant of its clock;
    when it goes quiet (the tick lost, or its answer) the last tick is resent every 40 ms, the same instant's,
    until the companion's own fallback (0.5 s of silence); no new tick on a clock that stands."""
    cfg = dataclasses.replace(config, geofence=dataclasses.replace(config.geofence, radius_m=3.0),
                              link=dataclasses.replace(config.link, lockstep=True))
    wall = ManualClock()
    loop, link, ap = make_loop(cfg, LockstepClock(wall.wall))
    assert run(loop, link, ap, wall, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    _climb(loop, link, ap, wall)
    ap.position_ned_m = (0.0, 3.5, -1.0)  # out of the fence (a jump: rejected, then the run of them hands over)
    assert run(loop, link, ap, wall, 2.0, until=lambda lp: bool(ap.commands(MavCmd.NAV_LAND))) is None
    ap.mode = px4_custom_mode(Px4Main.AUTO, Px4AutoSub.LAND)
    assert run(loop, link, ap, wall, 0.1) is None
    ap.step(0)  # collect what was sent (the same instant again: no new instant for the loop)
    n = len(ap.setpoints())
    assert run(loop, link, ap, wall, 1.0) is None  # 100 new instants
    ap.step(0)
    ticks = ap.setpoints()[n:]
    assert len(ticks) == 100 and loop._ticks >= 100
    assert all(t.thrust == 0.0 and t.type_mask == 7 for t in ticks)
    assert len({t.time_boot_ms for t in ticks}) == 100  # one per instant, each a new one
    n, before, ticks_before = len(ap.setpoints()), loop._retransmits, loop._ticks
    ap.send_position = False
    for _ in range(100):  # 1 s of wall time, the vehicle quiet and its clock standing
        wall.t += 0.01
        ap.step(0)
        assert loop.tick(link.poll(0.0)) is None
    ap.step(0)
    resent = ap.setpoints()[n:]
    assert 10 <= len(resent) == loop._retransmits - before <= 0.5 / 0.04 and loop._ticks == ticks_before
    assert {(t.time_boot_ms, t.thrust, t.type_mask) for t in resent} == {(ticks[-1].time_boot_ms, 0.0, 7)}


def test_in_lockstep_one_setpoint_starts_a_vehicle_clock_standing_at_zero(config):
    """Before its first step the SITL's clock stands at 0 and a setpoint answering it is stamped 0, which the
    SITL cannot tell from a new one. A second setpoint while the first step is slow (resent, or ticked on the
    clock) was stepped on too, and left two setpoints in flight for the whole flight: one, then another only
    a lockstep fallback (0.5 s of wall time) later, in case the first was lost."""
    cfg = dataclasses.replace(config, link=dataclasses.replace(config.link, lockstep=True))
    wall = ManualClock()
    loop, link, ap = make_loop(cfg, LockstepClock(wall.wall))
    for _ in range(400):  # 4 s of wall time, the vehicle's clock at 0 throughout (step(0): the same instant)
        wall.t += 0.01
        ap.step(0)
        loop.tick(link.poll(0.0))
    ap.step(0)
    sent_at = [m for m in ap.received if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert sent_at and all(m.time_boot_ms == 0 for m in sent_at)
    walls = loop._send_walls[-len(sent_at):]
    assert all(b - a >= LOCKSTEP_FALLBACK_S - 1e-9 for a, b in zip(walls, walls[1:])), walls
    assert 2 <= len(sent_at) <= 4 / LOCKSTEP_FALLBACK_S  # not one a tick (400) nor one per resend (every 40 ms)


def test_a_nonfinite_or_zero_attitude_is_counted_and_never_reaches_the_wire(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 12.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    for q in ((math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)):
        clock.t += 0.01
        ap.step(10)
        ap.send(ap.mav.attitude_quaternion_encode(ap.t_ms, *q, 0.0, 0.0, 0.0))  # the newest attitude is bad
        assert loop.tick(link.poll(0.0)) is None
    assert run(loop, link, ap, clock, 0.5) is None
    ap.step(0)
    assert loop.telemetry.counters.rejected_messages == 2
    assert all(math.isfinite(v) for s in ap.setpoints() for v in (*s.q, s.thrust, s.body_roll_rate))


def test_the_companion_is_a_component_heartbeat_at_1_hz_from_the_start(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    ap.send_position = False
    for _ in range(300):  # 3 s, before the vehicle has even been heard from
        clock.t += 0.01
        loop.tick(link.poll(0.0))
    ap.step(0)
    hbs = [m for m in ap.received if m.get_type() == "HEARTBEAT"]
    assert 3 <= len(hbs) <= 4
    assert all(m.type == MavType.ONBOARD_CONTROLLER and m.get_srcComponent() == 191 for m in hbs)


def test_an_impact_seen_in_the_telemetry_is_never_a_success(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    z = ap.position_ned_m[2]
    for vz in [-0.1 * k for k in range(21)] + [-2.0] * 80 + [0.1 * k - 2.0 for k in range(51)]:  # up, then down
        z = min(0.0, z + 0.01 * vz)
        ap.position_ned_m, ap.velocity_ned_m_s = (0.0, 0.0, z), (0.0, 0.0, vz)
        assert run(loop, link, ap, clock, 0.01) is None
    while z < 0.0:  # into the ground at 3 m/s
        z = min(0.0, z + 0.03)
        ap.position_ned_m = (0.0, 0.0, z)
        assert run(loop, link, ap, clock, 0.01) is None
    ap.velocity_ned_m_s = (0.0, 0.0, 0.0)  # stopped dead by the ground: far beyond 3 g, still plausible
    assert run(loop, link, ap, clock, 0.2) is None
    assert loop.touchdowns.impacts and loop.touchdowns.impacts[0].speed_m_s == pytest.approx(3.0)
    assert loop.telemetry.counters.rejected_messages == 0
    ap.armed = False  # the vehicle disarmed itself on the ground
    result = run(loop, link, ap, clock, 30.0)
    assert result is not None and result.exit_code == 6 and "impact at 3.0 m/s" in result.message
    assert "implausible" not in result.message
    assert result.stats.impacts == 1


def test_no_exit_leaves_the_vehicle_armed_on_the_ground(config):
    """OFFBOARD "accepted" but never reported, armed: the flight ends (exit 3) and disarms the vehicle first."""
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    ap.mode_changes_ignored = True
    result = run(loop, link, ap, clock, 30.0)
    assert result is not None and result.exit_code == EXIT_LEFT_OFFBOARD
    assert not ap.armed and "disarmed on the ground" in result.message
    disarms = [m for m in ap.commands(MavCmd.COMPONENT_ARM_DISARM) if m.param1 == 0.0]
    assert disarms and all(m.param2 == 0.0 for m in disarms)  # asked, never forced


def test_a_vehicle_that_will_not_disarm_is_reported_armed(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    ap.mode_changes_ignored = True

    def refuse_disarm(lp: FlightLoop) -> bool:
        if ap.armed:  # armed once: from now on every arm/disarm command is refused
            ap.results[MavCmd.COMPONENT_ARM_DISARM] = MavResult.DENIED
        return False

    result = run(loop, link, ap, clock, 30.0, until=refuse_disarm)
    assert result is not None and result.exit_code == EXIT_LEFT_OFFBOARD
    assert ap.armed and "armed on the ground" in result.message


def _land_and_disarm(loop: FlightLoop, link: VehicleLink, ap: ScriptedAutopilot, clock: ManualClock) -> FlightResult:
    """Fly on until the companion asks for LAND, then the vehicle lands and disarms; the flight's result."""
    result = run(loop, link, ap, clock, 10.0, until=lambda lp: bool(ap.commands(MavCmd.NAV_LAND)))
    assert result is None and ap.commands(MavCmd.NAV_LAND), "the vehicle was handed to its own LAND"
    ap.position_ned_m = (ap.position_ned_m[0], ap.position_ned_m[1], 0.0)
    ap.velocity_ned_m_s, ap.armed = (0.0, 0.0, 0.0), False
    result = run(loop, link, ap, clock, 10.0)
    assert result is not None
    return result


def test_a_disarm_half_a_metre_up_in_the_landing_and_the_fall_after_it_is_an_impact_never_a_success(config):
    """The companion's own descent at 0.5 m, and the vehicle disarms (its HEARTBEAT) and falls: the flight waits
    to see where it comes down, and the telemetry's touchdown watch calls the 3 m/s fall an impact (exit 6).
    Ended at the disarm, it was "landed and disarmed", exit 0, the fall never read."""
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    _climb(loop, link, ap, clock, 1.5)
    assert run(loop, link, ap, clock, 15.0, until=lambda lp: lp.machine.phase is Phase.LANDING) is None
    ap.velocity_ned_m_s = (0.0, 0.0, 0.5)
    for k in range(200):  # down at 0.5 m/s to 0.5 m
        ap.position_ned_m = (0.0, 0.0, -1.5 + 0.005 * k)
        assert run(loop, link, ap, clock, 0.01) is None
    ap.armed = False
    ap.heartbeat()
    speed = 0.5
    while ap.position_ned_m[2] < 0.0:  # falls, from 0.5 m/s, at g
        speed += 9.81 * 0.01
        ap.velocity_ned_m_s = (0.0, 0.0, speed)
        ap.position_ned_m = (0.0, 0.0, min(0.0, ap.position_ned_m[2] + speed * 0.01))
        assert run(loop, link, ap, clock, 0.01) is None, "ended in the fall"
    ap.velocity_ned_m_s = (0.0, 0.0, 0.0)
    result = run(loop, link, ap, clock, 3.0)
    assert result is not None and result.exit_code == EXIT_MISSION_FAILED, result
    assert "impact at 3." in result.message and result.stats.impacts == 1


def test_a_persistent_position_offset_is_rejected_and_handed_to_land_never_a_success(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    ap.position_ned_m = (100.0, 0.0, -1.0)  # +100 m north from one sample to the next, and it stays there
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: bool(ap.commands(MavCmd.NAV_LAND))) is None
    # handed over after the configured run of rejections, not after the 2 s stale hold
    assert config.offboard.sensor_failure_run <= loop.telemetry.counters.rejected_messages < 20
    result = _land_and_disarm(loop, link, ap, clock)
    assert result.exit_code == 6 and "implausible" in result.message and "a failed sensor" in result.message
    assert all(abs(s.q[1]) < 1e-6 and abs(s.q[2]) < 1e-6 for s in ap.setpoints()[-20:])  # never chased it: level


def test_a_huge_position_and_velocity_are_rejected(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    before = loop.telemetry.counters.rejected_messages
    ap.position_ned_m, ap.velocity_ned_m_s = (1e30, 0.0, -1.0), (1e30, 0.0, 0.0)
    assert run(loop, link, ap, clock, 0.2) is None
    assert loop.telemetry.counters.rejected_messages - before >= 19
    assert abs(loop.telemetry.position.x) < 1.0


def test_leaving_the_geofence_in_flight_hands_over_to_land_with_exit_7(config):
    cfg = dataclasses.replace(config, geofence=dataclasses.replace(config.geofence, radius_m=3.0))
    clock = ManualClock()
    loop, link, ap = make_loop(cfg, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    ap.velocity_ned_m_s = (0.0, 2.0, 0.0)
    down_m = ap.position_ned_m[2]
    for k in range(200):  # drifts east at 2 m/s, consistently (a real fly-away, not a glitch)
        ap.position_ned_m = (0.0, 0.02 * k, down_m)
        if run(loop, link, ap, clock, 0.01) is not None or loop.machine.phase is Phase.LAND_CONFIRM:
            break
    assert loop.machine.phase is Phase.LAND_CONFIRM and ap.position_ned_m[1] == pytest.approx(3.0, abs=0.1)
    result = _land_and_disarm(loop, link, ap, clock)
    assert result.exit_code == EXIT_ENVELOPE and "geofence" in result.message


def test_an_abort_in_the_air_holds_the_hover_thrust_until_the_land_is_accepted(config):
    """The LAND asked over a link that loses it (no ACK, three retries, then again a second later): the
    vehicle stays in OFFBOARD, in the air, flying what it is sent. Level at the hover thrust, never zero.
    Meanwhile two COMMAND_ACKs ACCEPTED of NAV_LAND every 0.5 s that are not the answer: another system's
    (sysid 2) and the vehicle's own to a ground station (target 255/190). Taken for it, they stopped the
    hold (the LAND "accepted", the stream ended) while the vehicle, still in OFFBOARD, had taken none."""
    cfg = dataclasses.replace(config, geofence=dataclasses.replace(config.geofence, radius_m=3.0))
    clock = ManualClock()
    loop, link, ap = make_loop(cfg, WallClock(clock.wall))
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    ap.silent.add(MavCmd.NAV_LAND)
    _climb(loop, link, ap, clock)
    ap.velocity_ned_m_s = (0.0, 2.0, 0.0)
    for k in range(200):  # then drifts east at 2 m/s, out of the fence
        ap.position_ned_m = (0.0, 0.02 * k, -1.0)
        if run(loop, link, ap, clock, 0.01) is not None or loop.machine.phase is Phase.LAND_CONFIRM:
            break
    assert loop.machine.phase is Phase.LAND_CONFIRM
    n_before = len(ap.setpoints())
    other = Codec(2, 1)
    for _ in range(6):
        ap.end.send(other.encode(other.mav.command_ack_encode(MavCmd.NAV_LAND, MavResult.ACCEPTED)))
        ap.send(ap.mav.command_ack_encode(MavCmd.NAV_LAND, MavResult.ACCEPTED, 0, 0, 255, 190))
        assert run(loop, link, ap, clock, 0.5) is None
    pending = ap.setpoints()[n_before:]
    assert len(ap.commands(MavCmd.NAV_LAND)) >= 4 and len(pending) >= 250, "asked again, streaming meanwhile"
    m, g = cfg.controller.model.mass_kg, cfg.controller.model.gravity_m_s2
    hover = cfg.thrust_map.normalise(m * g, m, g)
    assert all(abs(s.thrust - hover) < 1e-6 and abs(s.q[0] - 1.0) < 1e-6 for s in pending)
    ap.silent.discard(MavCmd.NAV_LAND)
    result = _land_and_disarm(loop, link, ap, clock)
    assert result.exit_code == EXIT_ENVELOPE and "geofence" in result.message


def test_the_accelerometer_input_asks_for_the_imu_and_falls_back_with_a_warning_when_none_comes(config):
    ctl = dataclasses.replace(config.controller, observer_input="accelerometer")
    cfg = dataclasses.replace(config, controller=ctl)
    clock = ManualClock()
    said: list[str] = []
    loop, link, ap = make_loop(cfg, WallClock(clock.wall), said.append)
    assert run(loop, link, ap, clock, 15.0, until=lambda lp: lp.machine.phase is Phase.MISSION) is None
    asked = [m for m in ap.commands(MavCmd.SET_MESSAGE_INTERVAL) if int(m.param1) == 105]  # HIGHRES_IMU
    assert len(asked) == 3 and all(abs(m.param2 - 1e6 / cfg.link.loop_rate_hz) < 1 for m in asked)
    assert any("no accelerometer from the vehicle" in s for s in said)
    assert loop.telemetry.imu_samples == 0 and loop.machine.phase is Phase.MISSION  # the flight goes on


def test_an_imu_reading_reaches_the_controller_only_while_fresh(config):
    from companion.flight.view import VehicleTelemetry

    tel = VehicleTelemetry("px4")
    ap = ScriptedAutopilot(memory_pair()[1])
    c = ap.codec
    msgs = [c.mav.heartbeat_encode(MavType.QUADROTOR, MavAutopilot.PX4, 0, 0, 4),
            c.mav.local_position_ned_encode(10, 0, 0, -1, 0, 0, 0),
            c.mav.attitude_quaternion_encode(10, 1, 0, 0, 0, 0, 0, 0),
            c.mav.highres_imu_encode(10_000, 0.1, 0.0, -9.8, 0, 0, 0, 0, 0, 0, 1013, 0, 0, 25, 7),
            c.mav.scaled_imu_encode(10, 0, 0, 200_00, 0, 0, 0, 0, 0, 0, 0)]  # 20 g: beyond an IMU's range
    decoded = [m for msg in msgs for m in Codec(250, 1).decode(c.encode(msg))]
    tel.ingest(decoded + decoded[3:4], 5.0)  # the reading's instant once more: one reading
    assert tel.imu_samples == 1 and tel.counters.rejected_messages == 1
    fresh, stale = tel.state(5.05), tel.state(5.5)
    assert fresh is not None and fresh.specific_force_frd_m_s2 == pytest.approx((0.1, 0.0, -9.8), abs=1e-5)
    assert stale is not None and stale.specific_force_frd_m_s2 is None


def test_a_command_sent_before_the_vehicles_first_position_still_times_out_in_lockstep(config):
    """The lockstep clock is wall time until the first telemetry, then the vehicle's; nothing runs on it
    before (a command's timeout set on the wall clock never came once the clock read the vehicle's, and
    PREFLIGHT stalled forever when the ACKs were lost)."""
    cfg = dataclasses.replace(config, link=dataclasses.replace(config.link, lockstep=True))
    wall = ManualClock()
    loop, link, ap = make_loop(cfg, LockstepClock(wall.wall))
    ap.silent.add(MavCmd.SET_MESSAGE_INTERVAL)  # never answered: no ACK at all
    ap.send_position = False
    for _ in range(3):  # heartbeats only: the intervals go out before any position
        wall.t += 0.01
        ap.step(10)
        loop.tick(link.poll(0.0))
    ap.send_position = True
    run(loop, link, ap, wall, 5.0)
    assert len(ap.commands(MavCmd.SET_MESSAGE_INTERVAL)) > 3  # the first try timed out and was resent


def test_refused_telemetry_rates_are_retried_a_bounded_number_of_times(config):
    clock = ManualClock()
    said: list[str] = []
    loop, link, ap = make_loop(config, WallClock(clock.wall), said.append)
    ap.results[MavCmd.SET_MESSAGE_INTERVAL] = MavResult.DENIED
    assert run(loop, link, ap, clock, 30.0, until=lambda lp: lp.machine.phase is Phase.MISSION) is None
    tries = {m.param1 for m in ap.commands(MavCmd.SET_MESSAGE_INTERVAL)}
    assert loop.machine.phase is Phase.MISSION  # it flies on the rates the vehicle sends
    # three frames a try (attitude, position, landed state), a bounded number of tries
    assert len(ap.commands(MavCmd.SET_MESSAGE_INTERVAL)) <= 3 * config.offboard.offboard_attempts and tries
    assert any("did not accept the telemetry rates" in s for s in said)


def test_a_link_that_slows_down_in_flight_hands_the_vehicle_to_land(config):
    clock = ManualClock()
    said: list[str] = []
    loop, link, ap = make_loop(config, WallClock(clock.wall), said.append)

    def climbing(lp: FlightLoop) -> bool:  # the scripted vehicle climbs at 0.5 m/s to 1.5 m once armed
        if ap.armed:
            z = max(ap.position_ned_m[2] - 0.005, -1.5)
            ap.position_ned_m, ap.velocity_ned_m_s = (0.0, 0.0, z), (0.0, 0.0, -0.5 if z > -1.5 else 0.0)
        return lp.machine.phase is Phase.MISSION and ap.position_ned_m[2] <= -1.5

    assert run(loop, link, ap, clock, 20.0, until=climbing) is None
    assert loop._rtts and max(loop._rtts) < 0.05  # measured, a step or two
    ap.timesync_delay_ms = 400  # the link degrades mid-mission
    assert run(loop, link, ap, clock, 4.0, until=lambda lp: lp.machine.phase is Phase.LAND_CONFIRM) is None
    assert loop.machine.phase is Phase.LAND_CONFIRM
    assert any("link round trip" in s and "handed to the vehicle's LAND" in s for s in said), said


def test_in_lockstep_the_round_trip_is_read_on_the_vehicles_clock_when_the_reply_arrived(config):
    """TIMESYNC answered 30 ms later on the vehicle's clock: the round trip comes out 30 ms to the µs, also
    when a tick reads two of the vehicle's instants at once. Read on the clock at the tick's end (after the
    frames behind the reply had moved it on) it came out 40 ms; the retune now splits it as the link's
    delays (:meth:`FlightLoop._link_round_trip_s`)."""
    cfg = dataclasses.replace(config, link=dataclasses.replace(config.link, lockstep=True))
    wall = ManualClock()
    loop, link, ap = make_loop(cfg, LockstepClock(wall.wall))
    ap.timesync_delay_ms = 30
    for _ in range(300):  # 6 s of the vehicle's time, two of its 10 ms instants a tick
        wall.t += 0.02
        ap.step(10)
        ap.step(10)
        if loop.tick(link.poll(0.0)) is not None:
            break
    assert len(loop._rtts) >= 5
    assert loop._rtts == pytest.approx([0.030] * len(loop._rtts), abs=1e-6)
    assert loop._link_round_trip_s() == pytest.approx(0.030, abs=1e-6)


def test_the_retunes_round_trip_is_the_floor_of_the_samples_not_their_median(config):
    """Scheduling and a lockstep vehicle that stepped on before a request reached it only add to a sample: the
    retune takes a low percentile (a sample), so 8 samples one lockstep period long among 11 still read a
    link of 0, and a clean record reads its own value; fewer than three samples read nothing."""
    loop, _, _ = make_loop(config, WallClock(ManualClock().wall))
    loop._rtts = [0.0, 0.0]
    assert loop._link_round_trip_s() is None
    loop._rtts = [0.01] * 5 + [0.0] * 3 + [0.01] * 3
    assert loop._link_round_trip_s() == 0.0
    loop._rtts = [0.08] * 20 + [0.09] * 10
    assert loop._link_round_trip_s() == 0.08


def test_a_refused_identification_gives_the_mission_the_configured_learning_rate_back(config):
    """``fly --identify`` hovers on the cautious config with the networks not learning; a refused fit (here
    nothing recorded: the excitation cut short) flies on that config's bandwidths, the networks learning at
    the configured rate again, the running estimates carried over."""
    from companion.control.channel import AdaptivePidChannel
    from companion.flight.identification import IdentificationRun, cautious, without_learning

    flown = without_learning(cautious(config))
    ours, _ = memory_pair()
    link = VehicleLink(ours, config.link.system_id, config.link.component_id)
    loop = FlightLoop(flown, load_mission(builtin_config("missions/hover.toml")), link,
                      WallClock(ManualClock().wall), FlightRecorder(None, (1, 1)),
                      identification=IdentificationRun.in_flight(), retune=True, tune_from=config)
    nets = cast(AdaptivePidChannel, loop.controller.position.x).networks
    assert nets is not None and nets.eta == 0.0
    nets.weights[0, 2] = 1.1  # a running state the rebuilt controller must carry
    loop._retune()
    assert loop._identified is None and "cut short" in (loop._identification_error or "")
    eta = config.controller.bsnn.learning_rate_per_s
    assert eta > 0.0 and loop.config.controller.bsnn.learning_rate_per_s == eta
    after = cast(AdaptivePidChannel, loop.controller.position.x).networks
    assert after is not None and after is not nets and after.eta == eta and after.weights[0, 2] == 1.1
    assert loop.config.controller.position_xy == flown.controller.position_xy  # the cautious bandwidths kept


def test_a_vehicle_left_armed_after_a_confirmed_touchdown_is_force_disarmed(config):
    cfg = dataclasses.replace(config, offboard=dataclasses.replace(config.offboard, land_confirm_timeout_s=2.0))
    clock = ManualClock()
    said: list[str] = []
    loop, link, ap = make_loop(cfg, WallClock(clock.wall), said.append)
    ap.plain_disarm_ignored = True  # it says yes to a disarm, and stays armed (its detector saw no landing)
    result = run(loop, link, ap, clock, 60.0)  # the scripted vehicle never leaves the ground: it ends early
    assert result is not None and not ap.armed
    forced = [m for m in ap.commands(MavCmd.COMPONENT_ARM_DISARM) if m.param1 == 0.0 and m.param2 == 21196.0]
    plain = [m for m in ap.commands(MavCmd.COMPONENT_ARM_DISARM) if m.param1 == 0.0 and m.param2 != 21196.0]
    assert plain and len(forced) == 1  # asked first, forced once the touchdown was confirmed
    assert any("forcing the disarm" in s for s in said)


def test_no_disarm_is_ever_forced_off_the_ground(config):
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    ap.position_ned_m = (0.0, 0.0, -3.0)  # three metres up (a vehicle that reports being in the air)
    assert loop._settled_on_ground() is False  # no mission yet
    run(loop, link, ap, clock, 2.0)
    assert loop.mission is not None and not loop._settled_on_ground()


def _swing(loop: FlightLoop, link: VehicleLink, ap: ScriptedAutopilot, clock: ManualClock, axis: int,
           amplitude_m: float, frequency_hz: float, centre_ned_m: tuple[float, float, float]) -> float | None:
    """The scripted vehicle swinging along NED ``axis`` about ``centre_ned_m`` (the swing growing over its
    first second) for up to 30 s, until the machine waits for the LAND it handed over; returns the time into
    the swing the loop fell back to the cautious bandwidths (None: it did not)."""
    w = 2.0 * math.pi * frequency_hz
    fell_back_after_s = None
    for k in range(3000):
        t = 0.01 * k
        a, da = (amplitude_m * t, amplitude_m) if t < 1.0 else (amplitude_m, 0.0)  # m, m/s
        pos, vel = list(centre_ned_m), [0.0, 0.0, 0.0]
        pos[axis] += a * math.sin(w * t)
        vel[axis] = da * math.sin(w * t) + a * w * math.cos(w * t)
        ap.position_ned_m, ap.velocity_ned_m_s = (pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2])
        assert run(loop, link, ap, clock, 0.01) is None
        if fell_back_after_s is None and loop._limit_cycle_fallback:
            fell_back_after_s = t
        if loop.machine.phase is Phase.LAND_CONFIRM:
            break
    return fell_back_after_s


def test_a_limit_cycle_falls_back_to_the_cautious_loop_and_a_second_hands_the_vehicle_to_land(config):
    """The vehicle swinging 1.5 m east and west at 0.4 Hz from the take-off (what a loop too fast for its
    vehicle does): the position loop asks for its tilt limit both ways, the guard trips once its 3 s window
    holds a tenth of it there (it has watched since the take-off), the flight goes on on the cautious
    bandwidths (said in the progress), and when the swing goes on there too, the second trip hands the
    vehicle to its LAND: exit 7, never a success."""
    lines: list[str] = []
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall), progress=lines.append)
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    omega_c = loop.config.controller.position_xy.omega_c_rad_s
    for k in range(200):  # up to 2 m at 1 m/s, as a take-off climbs
        ap.position_ned_m, ap.velocity_ned_m_s = (0.0, 0.0, -0.01 * k), (0.0, 0.0, -1.0)
        assert run(loop, link, ap, clock, 0.01) is None
    fell_back_after_s = _swing(loop, link, ap, clock, 1, 1.5, 0.4, (0.0, 0.0, -2.0))
    assert fell_back_after_s is not None and 0.5 < fell_back_after_s < 6.0, (fell_back_after_s, lines[-8:])
    assert loop.config.controller.position_xy.omega_c_rad_s < 0.5 * omega_c
    assert any("limit-cycles" in line and "cautious" in line for line in lines), lines
    assert loop.machine.phase is Phase.LAND_CONFIRM
    result = _land_and_disarm(loop, link, ap, clock)
    assert result.exit_code == EXIT_ENVELOPE and "limit-cycles" in result.message, result.message
    assert result.stats.limit_cycle_fallback and result.stats.limit_cycle_s is not None
    assert result.stats.limit_cycle_axis == "tilt"


def test_a_vertical_limit_cycle_falls_back_to_the_cautious_vertical_loop_and_a_second_lands(config):
    """The vehicle bobbing 0.5 m up and down at 0.7 Hz, level, in the hover (a vertical loop too fast for
    its thrust response): the vertical command at its limit both ways, the guard trips on the vertical, the
    flight goes on on the cautious vertical bandwidths (said in the progress, the horizontal ones slowed too),
    and a second trip hands the vehicle to its LAND: exit 7, the message naming the thrust limits. Under `pid`:
    the scripted vehicle answers no thrust, which an observer would read as a disturbance holding it up."""
    lines: list[str] = []
    clock = ManualClock()
    pid = dataclasses.replace(config, controller=config.controller.with_kind("pid"))
    loop, link, ap = make_loop(pid, WallClock(clock.wall), progress=lines.append)
    _to_mission(loop, link, ap, clock)  # up to the hover's 1.5 m
    omega_c_z = loop.config.controller.position_z.omega_c_rad_s
    fell_back_after_s = _swing(loop, link, ap, clock, 2, 0.5, 0.7, (0.0, 0.0, -1.5))
    assert fell_back_after_s is not None and 0.5 < fell_back_after_s < 6.0, (fell_back_after_s, lines[-8:])
    assert loop.config.controller.position_z.omega_c_rad_s < 0.7 * omega_c_z
    assert any("vertical loop limit-cycles between its thrust limits" in line and "cautious" in line
               for line in lines), lines
    assert loop.machine.phase is Phase.LAND_CONFIRM
    result = _land_and_disarm(loop, link, ap, clock)
    assert result.exit_code == EXIT_ENVELOPE and "thrust limits" in result.message, result.message
    assert result.stats.limit_cycle_fallback and result.stats.limit_cycle_axis == "vertical"


def _to_mission(loop: FlightLoop, link: VehicleLink, ap: ScriptedAutopilot, clock: ManualClock) -> None:
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.TAKEOFF) is None
    _climb(loop, link, ap, clock, 1.5)
    assert run(loop, link, ap, clock, 10.0, until=lambda lp: lp.machine.phase is Phase.MISSION) is None


def test_the_vehicles_echo_of_the_companions_own_setpoints_is_never_another_source(config):
    """PX4 streams the setpoint it flies (ATTITUDE_TARGET, 10 Hz, float32): through the take-off and the hover
    every echo is one of the companion's, none is foreign, and the flight goes on."""
    clock = ManualClock()
    said: list[str] = []
    loop, link, ap = make_loop(config, WallClock(clock.wall), said.append)
    ap.echo_period_ms = 100
    _to_mission(loop, link, ap, clock)
    assert run(loop, link, ap, clock, 5.0) is None
    assert loop.machine.phase is Phase.MISSION
    assert loop.echo.echoes >= 60 and loop.echo.foreign_echoes == 0, (loop.echo.echoes, loop.echo.foreign_echoes)
    assert not any("ATTITUDE_TARGET" in line for line in said), said


def test_a_vehicle_that_sends_no_echo_is_said_to_leave_the_check_blind_once(config):
    """No ATTITUDE_TARGET at all (an ArduCopter that refused the interval, a PX4 link that does not stream it):
    the flight goes on, and the companion says once, about 5 s into its watch, that another source of setpoints
    would go unseen."""
    clock = ManualClock()
    said: list[str] = []
    loop, link, ap = make_loop(config, WallClock(clock.wall), said.append)
    _to_mission(loop, link, ap, clock)
    assert run(loop, link, ap, clock, 6.0) is None
    assert loop.machine.phase is Phase.MISSION and loop.echo.echoes == 0
    warned = [line for line in said if "sends no ATTITUDE_TARGET" in line]
    assert len(warned) == 1 and "would go unseen" in warned[0], said


def test_a_second_source_flown_by_the_vehicle_hands_it_to_land_and_is_never_a_success(config):
    """Another client streams its own attitude setpoint (20° of roll at 0.9 thrust) to the vehicle in OFFBOARD,
    which flies it between the companion's: every other echo is the other's. The companion hands the vehicle
    to its LAND once a HEARTBEAT after them still says OFFBOARD, within 2 s (exit 6, said so). Before it, one
    forged echo, and then two 1.5 s apart, are counted and change nothing."""
    clock = ManualClock()
    said: list[str] = []
    loop, link, ap = make_loop(config, WallClock(clock.wall), said.append)
    ap.echo_period_ms = 100
    _to_mission(loop, link, ap, clock)
    roll_20 = (math.cos(math.radians(10.0)), math.sin(math.radians(10.0)), 0.0, 0.0)
    for _ in range(3):
        ap.send(ap.mav.attitude_target_encode(ap.t_ms, 7, list(roll_20), 0.0, 0.0, 0.0, 0.9))
        assert run(loop, link, ap, clock, 1.5) is None
    assert loop.echo.foreign_echoes == 3 and loop.machine.phase is Phase.MISSION
    assert not ap.commands(MavCmd.NAV_LAND)
    assert run(loop, link, ap, clock, 1.0) is None  # the last forged one leaves the window
    ap.second_source = (roll_20, 0.9)
    assert run(loop, link, ap, clock, 2.0, until=lambda lp: lp.machine.phase is Phase.LAND_CONFIRM) is None
    assert loop.machine.phase is Phase.LAND_CONFIRM
    reason = [s for s in said if "another source commands the vehicle" in s]
    assert reason and "roll 20°" in reason[0] and "thrust 0.90" in reason[0], said
    result = _land_and_disarm(loop, link, ap, clock)
    assert result.exit_code == EXIT_MISSION_FAILED and "another source" in result.message, result.message
    assert result.stats.foreign_setpoints >= 6 and result.stats.setpoint_echoes > result.stats.foreign_setpoints


def test_a_pilots_hold_echoes_the_vehicles_own_loop_and_is_a_mode_change_never_another_source(config):
    """The vehicle switched to HOLD (a pilot) just after a HEARTBEAT: for the half second before the next one says
    so it echoes its own loop's setpoints, none of them the companion's. Taken for another source, that was a
    LAND commanded into the pilot's HOLD; it is the mode change: exit 3, no LAND."""
    clock = ManualClock()
    loop, link, ap = make_loop(config, WallClock(clock.wall))
    ap.echo_period_ms = 100
    _to_mission(loop, link, ap, clock)
    assert run(loop, link, ap, clock, 1.0, until=lambda lp: ap._next_hb_ms - ap.t_ms == 490) is None
    ap.mode = HOLD
    result = run(loop, link, ap, clock, 5.0)
    assert result is not None and result.exit_code == EXIT_LEFT_OFFBOARD, result
    assert loop.echo.foreign_echoes >= 3 and not ap.commands(MavCmd.NAV_LAND)

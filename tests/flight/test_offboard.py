"""The offboard state machine on its own: views in, decisions out, every exit path."""
from __future__ import annotations

import dataclasses
import math

import pytest

from companion.flight.offboard import (
    DISARM_CONFIRM_S,
    EXIT_COMMAND_FAILED,
    EXIT_INTERRUPTED,
    EXIT_LEFT_OFFBOARD,
    EXIT_LINK_LOST,
    EXIT_MISSION_FAILED,
    EXIT_OK,
    LAND_DESCENT_FLOOR_M_S,
    MODE_CONFIRM_S,
    NEAR_GROUND_M,
    Decision,
    OffboardConfig,
    OffboardMachine,
    Phase,
    VehicleView,
)

CFG = OffboardConfig()


def view(**kw: object) -> VehicleView:
    base = dict(heartbeat_age_s=0.1, telemetry_age_s=0.01, armed=False, offboard=False, landed=True,
                altitude_m=0.0, mission_phase="takeoff")
    base.update(kw)
    return VehicleView(**base)  # type: ignore[arg-type]


class Driver:
    """Runs the machine at 100 Hz and answers its commands as a cooperative vehicle would."""

    def __init__(self, machine: OffboardMachine, refuse: set[str] = frozenset()) -> None:  # type: ignore[assignment]
        self.m, self.t, self.refuse = machine, 0.0, refuse
        self.commands: list[str] = []

    def step(self, v: VehicleView) -> Decision:
        self.t += 0.01
        d = self.m.update(self.t, v)
        if d.command is not None:
            self.commands.append(d.command)
            self.m.on_result(self.t, d.command, d.command not in self.refuse)
        return d

    def until(self, v: VehicleView, phase: Phase, seconds: float = 10.0) -> Decision:
        d = self.step(v)
        for _ in range(int(seconds * 100)):
            if self.m.phase is phase or d.exit_code is not None:
                return d
            d = self.step(v)
        raise AssertionError(f"stuck in {self.m.phase} waiting for {phase}")


def fly_to_takeoff(drv: Driver) -> None:
    drv.until(view(), Phase.ARMING)
    drv.step(view(offboard=True))
    drv.until(view(offboard=True, armed=True), Phase.TAKEOFF)


def land_by_the_companion(machine: OffboardMachine) -> Driver:
    """A flight to its own touchdown (the companion's descent), handed to the vehicle's LAND, still armed."""
    drv = Driver(machine)
    fly_to_takeoff(drv)
    drv.until(VehicleView(0.1, 0.01, True, True, False, 1.0, "landing"), Phase.LANDING)
    drv.until(VehicleView(0.1, 0.01, True, True, True, 0.0, "landed"), Phase.LAND_CONFIRM)
    return drv


def test_the_nominal_sequence_streams_before_offboard_and_ends_with_exit_0():
    drv = Driver(OffboardMachine(CFG))
    assert drv.step(view(heartbeat_age_s=math.inf)).stream is False  # connecting: nothing sent
    drv.until(view(), Phase.STREAMING)
    assert drv.commands == ["intervals"]
    t_stream = drv.t
    d = drv.until(view(), Phase.OFFBOARD)
    assert drv.t - t_stream >= CFG.stream_before_offboard_s - 0.011 and d.stream
    drv.until(view(), Phase.ARMING)  # OFFBOARD asked for and accepted
    drv.step(view(offboard=True))  # arming asked for
    drv.until(view(offboard=True, armed=True), Phase.TAKEOFF)
    assert drv.commands == ["intervals", "offboard", "arm"]
    d = drv.until(VehicleView(0.1, 0.01, True, True, False, 1.0, "mission"), Phase.MISSION)
    assert d.control == "fly" and d.stream
    drv.until(VehicleView(0.1, 0.01, True, True, False, 1.0, "landing"), Phase.LANDING)
    on_ground = VehicleView(0.1, 0.01, True, True, True, 0.0, "landed")
    drv.until(on_ground, Phase.LAND_CONFIRM)
    for _ in range(150):  # the vehicle's LAND is asked for (after the arm command's retry period at most)
        drv.step(on_ground)
    assert drv.commands[-1] == "land"
    d = drv.until(VehicleView(0.1, 0.01, False, False, True, 0.0, "landed"), Phase.DONE)
    assert d.exit_code == EXIT_OK and d.message == "landed and disarmed"


def test_no_heartbeat_within_the_connect_timeout_is_exit_4():
    drv = Driver(OffboardMachine(OffboardConfig(connect_timeout_s=2.0)))
    d = drv.until(view(heartbeat_age_s=math.inf), Phase.DONE, seconds=5)
    assert d.exit_code == EXIT_LINK_LOST and 2.0 <= drv.t <= 2.1


def test_link_lost_in_flight_holds_level_then_ends_with_exit_4():
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    lost = VehicleView(CFG.heartbeat_timeout_s + 0.1, 0.01, True, True, False, 1.0, "takeoff")
    d = drv.step(lost)
    assert d.stream and d.control == "hold_level" and "link lost" in (d.message or "")
    t0 = drv.t
    d = drv.until(lost, Phase.DONE)
    assert d.exit_code == EXIT_LINK_LOST and drv.t - t0 == pytest.approx(CFG.link_lost_exit_s, abs=0.02)
    assert drv.m.counters.link_losses == 1
    # in flight the LAND goes out with the end, blind: ArduCopter would hover on in GUIDED_NOGPS, level
    assert d.command == "land"
    drv = Driver(OffboardMachine(CFG))  # before the flight, on the ground: nothing to land
    drv.until(view(), Phase.STREAMING)
    d = drv.until(VehicleView(CFG.heartbeat_timeout_s + 0.1, 0.01, False, False, True, 0.0, "idle"), Phase.DONE)
    assert d.exit_code == EXIT_LINK_LOST and d.command is None
    # on the ground after a touchdown in the mission, the LAND asked: no hover thrust to lift it off again
    drv = Driver(OffboardMachine(CFG), refuse={"land"})
    fly_to_takeoff(drv)
    drv.until(VehicleView(0.1, 0.01, True, True, False, 1.0, "mission"), Phase.MISSION)
    drv.until(VehicleView(0.1, 0.01, True, True, True, 0.0, "mission"), Phase.LAND_CONFIRM)
    d = drv.step(VehicleView(CFG.heartbeat_timeout_s + 0.1, 0.01, True, True, True, 0.0, "mission"))
    assert "link lost" in (d.message or "") and d.control == "idle"


def test_offboard_refused_is_retried_with_backoff_a_bounded_number_of_times():
    drv = Driver(OffboardMachine(CFG), refuse={"offboard"})
    d = drv.until(view(), Phase.DONE, seconds=60)
    assert d.exit_code == EXIT_COMMAND_FAILED and "refused OFFBOARD" in (d.message or "")
    assert drv.commands.count("offboard") == CFG.offboard_attempts
    assert "arm" not in drv.commands


def test_arming_refused_for_arm_max_wait_is_exit_5():
    drv = Driver(OffboardMachine(OffboardConfig(arm_max_wait_s=3.0)), refuse={"arm"})
    drv.until(view(), Phase.OFFBOARD)
    d = drv.until(view(offboard=True), Phase.DONE, seconds=10)
    assert d.exit_code == EXIT_COMMAND_FAILED and "arming refused" in (d.message or "")
    assert 3 <= drv.commands.count("arm") <= 5


def test_a_touchdown_in_the_middle_of_the_mission_is_a_failure_after_landing():
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    drv.until(VehicleView(0.1, 0.01, True, True, False, 1.0, "mission"), Phase.MISSION)
    down = VehicleView(0.1, 0.01, True, True, True, 0.0, "mission")  # on the ground, mid-mission
    drv.step(down)
    assert drv.m.phase is Phase.LAND_CONFIRM
    for _ in range(150):
        drv.step(down)
    assert drv.commands[-1] == "land"
    d = drv.until(VehicleView(0.1, 0.01, False, False, True, 0.0, "mission"), Phase.DONE)
    assert d.exit_code == EXIT_MISSION_FAILED and "unexpected touchdown" in (d.message or "")


@pytest.mark.parametrize("why", ["abort", "stale"])
def test_a_hand_over_in_the_air_holds_level_while_the_land_is_refused_and_idles_only_on_the_ground(why):
    drv = Driver(OffboardMachine(OffboardConfig(stale_hold_s=1.0)), refuse={"land"})
    fly_to_takeoff(drv)
    airborne = VehicleView(0.1, 0.01, True, True, False, 1.0, "mission")
    drv.until(airborne, Phase.MISSION)
    if why == "abort":
        drv.m.abort(drv.t, "geofence", 7)
    else:  # the telemetry stops for longer than the stale hold, then comes back
        drv.until(dataclasses.replace(airborne, telemetry_age_s=CFG.stale_telemetry_s + 0.1), Phase.LAND_CONFIRM)
    decisions = [drv.step(airborne) for _ in range(300)]  # 3 s, the LAND refused every time
    assert drv.m.phase is Phase.LAND_CONFIRM and drv.commands.count("land") >= 3
    assert all(d.stream and d.control == "hold_level" for d in decisions)
    on_ground = VehicleView(0.1, 0.01, True, False, True, 0.0, "mission")
    assert all(drv.step(on_ground).control == "idle" for _ in range(10))


@pytest.mark.parametrize("phase", [Phase.TAKEOFF, Phase.MISSION, Phase.LANDING])
def test_a_disarm_while_the_vehicle_is_flown_ends_the_flight_as_failed_but_in_its_landing_on_the_ground(phase):
    """A HEARTBEAT without the armed flag while the companion flies the vehicle: a disarm in the air (a kill
    switch, a failsafe, or a frame that lies) is exit 6 once the HEARTBEATs have said so for DISARM_CONFIRM_S
    (one that lies between two armed ones changes nothing), never a flight that goes on streaming to a vehicle
    that cannot fly it (it did, for as long as the wall-clock limit allowed). In its landing, on the ground,
    it is the land detector's disarm ahead of its landed state: exit 0, once confirmed alike."""
    mission_phase = {Phase.TAKEOFF: "takeoff", Phase.MISSION: "mission", Phase.LANDING: "landing"}[phase]
    for altitude_m in (3.0, 0.05):
        drv = Driver(OffboardMachine(CFG))
        fly_to_takeoff(drv)
        flying = VehicleView(0.1, 0.01, True, True, False, altitude_m, mission_phase)
        if phase is not Phase.TAKEOFF:
            drv.until(flying, phase)
        assert drv.m.phase is phase
        disarmed = dataclasses.replace(flying, armed=False)
        if phase is Phase.LANDING and altitude_m < NEAR_GROUND_M:
            t0 = drv.t
            d = drv.until(disarmed, Phase.DONE)
            assert drv.t - t0 == pytest.approx(DISARM_CONFIRM_S, abs=0.025)
            assert d.exit_code == EXIT_OK and d.message == "landed and disarmed"
            continue
        d = drv.step(disarmed)
        for _ in range(100):  # one HEARTBEAT's second of "disarmed", then armed again: a glitch
            assert drv.step(disarmed).exit_code is None
        drv.step(flying)
        t0 = drv.t
        d = drv.until(disarmed, Phase.DONE)
        assert drv.t - t0 == pytest.approx(DISARM_CONFIRM_S, abs=0.025)  # 10 ms steps
        assert d.exit_code == EXIT_MISSION_FAILED and f"disarmed in flight, {altitude_m:.1f} m up" in (d.message or "")
        assert d.command == "land"  # a HEARTBEAT that lies about the disarm must not leave it flying


def test_a_disarm_reported_metres_up_after_the_hand_over_is_one_in_the_air():
    """Handed to its LAND at 3 m: the vehicle disarmed there, the telemetry fresh, is no landing (exit 6, and
    said so); on the ground it is (the abort's own exit); on stale telemetry its last position says nothing
    of where it disarmed, and the message says that instead of "landed"."""
    for altitude_m, age_s, code, text in ((3.0, 0.01, EXIT_MISSION_FAILED, "disarmed 3.0 m up, in the air"),
                                          (0.0, 0.01, 7, "geofence; landed and disarmed"),
                                          (3.0, 1.0, 7, "geofence; disarmed; its last position, 1.0 s old, "
                                                         "3.0 m up")):
        drv = Driver(OffboardMachine(CFG))
        fly_to_takeoff(drv)
        up = VehicleView(0.1, 0.01, True, True, False, 3.0, "mission")
        drv.until(up, Phase.MISSION)
        drv.m.abort(drv.t, "geofence", 7)
        drv.step(dataclasses.replace(up, offboard=False))
        d = drv.until(VehicleView(0.1, age_s, False, False, altitude_m < NEAR_GROUND_M, altitude_m, "mission"),
                      Phase.DONE)
        assert d.exit_code == code and text in (d.message or ""), d.message
    # landed by the companion, and then a disarm reported from 3 m on stale telemetry: never exit 0
    drv = land_by_the_companion(OffboardMachine(CFG))
    d = drv.until(VehicleView(0.1, 1.0, False, False, False, 3.0, "landed"), Phase.DONE)
    assert d.exit_code == EXIT_MISSION_FAILED and "its last position, 1.0 s old, 3.0 m up" in (d.message or "")


def test_a_disarm_on_or_just_above_the_ground_ends_the_flight_once_confirmed():
    """Landed by the companion (0.05 m), then its HEARTBEAT says disarmed with the vehicle 0.5 m up (a bounce, a
    land detector early): the flight does not end for DISARM_CONFIRM_S, whatever the altitude does meanwhile,
    so that the shell's touchdown watch sees the fall; on the ground it ends then too. It ended at once there,
    so that one HEARTBEAT that lies, the vehicle still armed in its LAND, made the flight a success: now an
    armed one after it and the flight waits on."""
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    drv.until(VehicleView(0.1, 0.01, True, True, False, 1.0, "landing"), Phase.LANDING)
    on_ground = VehicleView(0.1, 0.01, True, True, True, 0.0, "landed")
    drv.until(on_ground, Phase.LAND_CONFIRM)
    for _ in range(100):  # one HEARTBEAT's second of "disarmed", then armed again
        assert drv.step(dataclasses.replace(on_ground, armed=False)).exit_code is None
    assert all(drv.step(on_ground).exit_code is None for _ in range(500)) and drv.m.phase is Phase.LAND_CONFIRM
    for start_m in (0.5, 0.05):
        drv = land_by_the_companion(OffboardMachine(CFG))
        t0 = drv.t + 0.01
        d = drv.step(VehicleView(0.1, 0.01, False, True, True, start_m, "landed"))
        while d.exit_code is None:  # it falls to the ground in 0.3 s
            d = drv.step(VehicleView(0.1, 0.01, False, True, True, max(0.0, start_m - 1.7 * (drv.t - t0)), "landed"))
        assert d.exit_code == EXIT_OK and drv.t - t0 == pytest.approx(DISARM_CONFIRM_S, abs=0.015)


def test_a_land_accepted_and_not_taken_is_flown_and_asked_again():
    """Aborted at 3 m, the LAND acknowledged ACCEPTED, and the vehicle's HEARTBEATs still say OFFBOARD: the
    companion stopped streaming and waited (its hold ended on the word of one ACK). After heartbeat_timeout_s
    it holds level again and asks again; once a HEARTBEAT shows the LAND taken, it streams nothing."""
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    up = VehicleView(0.1, 0.01, True, True, False, 3.0, "mission")
    drv.until(up, Phase.MISSION)
    drv.m.abort(drv.t, "geofence", 7)
    assert drv.step(up).command == "land"
    quiet = [drv.step(up) for _ in range(int(CFG.heartbeat_timeout_s * 100))]
    assert not any(d.stream for d in quiet) and drv.commands.count("land") == 1
    d = drv.step(up)
    assert d.command == "land" and d.stream and d.control == "hold_level"
    assert "still reports OFFBOARD" in (d.message or "")
    assert drv.m.counters.land_not_taken == 1
    taken = dataclasses.replace(up, offboard=False)
    later = [drv.step(taken) for _ in range(1000)]  # 10 s in the vehicle's LAND
    assert not any(d.stream for d in later) and drv.commands.count("land") == 2 and drv.m.counters.land_not_taken == 1


def test_no_arming_without_a_fresh_attitude_and_the_wait_for_it_is_bounded():
    """Positions, and no attitude (or a stale one): the machine never streams towards OFFBOARD, and ends with
    exit 4 once connect_timeout_s has passed since the rates were asked for (it waited for ever)."""
    drv = Driver(OffboardMachine(OffboardConfig(connect_timeout_s=5.0)))
    no_attitude = view(attitude_age_s=math.inf)
    d = drv.until(no_attitude, Phase.DONE, seconds=6.0)
    assert d.exit_code == EXIT_LINK_LOST and "no fresh attitude from the vehicle within 5 s" in (d.message or "")
    assert drv.commands == ["intervals"] and drv.t == pytest.approx(5.0, abs=0.05)
    drv = Driver(OffboardMachine(CFG))
    drv.until(view(attitude_age_s=0.05), Phase.STREAMING)  # fresh: on it goes


def test_an_interrupt_in_flight_lands_first_then_exits_130():
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    drv.m.interrupt()
    d = drv.step(VehicleView(0.1, 0.01, True, True, False, 1.0, "takeoff"))
    assert drv.m.phase is Phase.LANDING and d.control == "fly"
    drv.until(VehicleView(0.1, 0.01, True, True, True, 0.0, "takeoff"), Phase.LAND_CONFIRM)
    d = drv.until(VehicleView(0.1, 0.01, False, False, True, 0.0, "takeoff"), Phase.DONE)
    assert d.exit_code == EXIT_INTERRUPTED


def test_a_vehicle_that_never_disarms_after_landing_is_exit_5():
    drv = land_by_the_companion(OffboardMachine(OffboardConfig(land_confirm_timeout_s=2.0)))
    d = drv.until(VehicleView(0.1, 0.01, True, False, True, 0.0, "landed"), Phase.DONE)
    assert d.exit_code == EXIT_COMMAND_FAILED and "did not disarm" in (d.message or "")


def test_a_land_from_altitude_is_waited_for_and_a_vehicle_that_stays_up_is_exit_5():
    """Handed over at 25 m: PX4's LAND at 0.7 m/s takes 36 s, longer than the 20 s wait for the disarm."""
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    drv.until(VehicleView(0.1, 0.01, True, True, False, 25.0, "mission"), Phase.MISSION)
    drv.m.abort(drv.t, "geofence", 7)
    t0 = drv.t
    d = drv.step(VehicleView(0.1, 0.01, True, True, False, 25.0, "mission"))
    while drv.t - t0 < 36.0:  # comes down at 0.7 m/s in LAND
        d = drv.step(VehicleView(0.1, 0.01, True, False, False, 25.0 - 0.7 * (drv.t - t0), "mission"))
        assert d.exit_code is None, d.message
    for _ in range(300):  # on the ground; the land detector disarms it 3 s later
        d = drv.step(VehicleView(0.1, 0.01, True, False, True, 0.0, "mission"))
    d = drv.until(VehicleView(0.1, 0.01, False, False, True, 0.0, "mission"), Phase.DONE)
    assert d.exit_code == 7 and "geofence" in (d.message or "")
    # the same hand-over, and the vehicle holds 25 m: bounded, and said so
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    up = VehicleView(0.1, 0.01, True, False, False, 25.0, "mission")
    drv.until(dataclasses.replace(up, offboard=True), Phase.MISSION)
    drv.m.abort(drv.t, "geofence", 7)
    t0 = drv.t
    d = drv.until(up, Phase.DONE, seconds=200)
    waited = CFG.land_confirm_timeout_s + (25.0 - CFG.touchdown_altitude_m) / LAND_DESCENT_FLOOR_M_S
    assert d.exit_code == EXIT_COMMAND_FAILED and "did not land: 25.0 m up" in (d.message or "")
    assert drv.t - t0 == pytest.approx(waited, abs=0.05)
    # and handed over on stale telemetry that never comes back: the last position is not where it is
    drv = Driver(OffboardMachine(OffboardConfig(stale_hold_s=1.0)))
    fly_to_takeoff(drv)
    drv.until(dataclasses.replace(up, offboard=True), Phase.MISSION)
    d = drv.until(dataclasses.replace(up, offboard=True, telemetry_age_s=0.5), Phase.DONE, seconds=200)
    assert d.exit_code == EXIT_COMMAND_FAILED and "its last position" in (d.message or "")
    assert "did not land" not in (d.message or "")


def test_stale_telemetry_in_flight_holds_then_asks_the_vehicle_to_land():
    drv = Driver(OffboardMachine(OffboardConfig(stale_hold_s=1.0)))
    fly_to_takeoff(drv)
    stale = VehicleView(0.1, CFG.stale_telemetry_s + 0.1, True, True, False, 1.0, "takeoff")
    d = drv.step(stale)
    assert d.control == "hold_level" and drv.m.counters.stale_events == 1
    drv.until(stale, Phase.LAND_CONFIRM, seconds=2)
    assert drv.commands[-1] == "land"


def test_no_land_is_commanded_into_a_mode_the_vehicle_is_leaving_for():
    """The HEARTBEATs say HOLD (a pilot), not yet for MODE_CONFIRM_S: an abort (the envelope, the echo, a failed
    sensor) commands no LAND into the pilot's mode, and the flight ends exit 3 once the mode is confirmed. Back
    in OFFBOARD after one HEARTBEAT that lied, an abort is taken again."""
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    up = VehicleView(0.1, 0.01, True, True, False, 3.0, "mission")
    drv.until(up, Phase.MISSION)
    hold = dataclasses.replace(up, offboard=False)
    drv.step(hold)
    assert not drv.m.abort(drv.t, "geofence", 7) and drv.m.phase is Phase.MISSION
    broken = dataclasses.replace(hold, implausible_run=CFG.sensor_failure_run)
    decisions = [drv.step(broken) for _ in range(int(MODE_CONFIRM_S * 100) - 2)]
    assert all(d.command is None and d.exit_code is None for d in decisions)
    d = drv.until(hold, Phase.DONE)
    assert d.exit_code == EXIT_LEFT_OFFBOARD and "land" not in drv.commands
    drv = Driver(OffboardMachine(CFG))
    fly_to_takeoff(drv)
    drv.until(up, Phase.MISSION)
    drv.step(hold)
    drv.step(up)  # the next HEARTBEAT: OFFBOARD, the first one lied
    assert drv.m.abort(drv.t, "geofence", 7) and drv.m.phase is Phase.LAND_CONFIRM

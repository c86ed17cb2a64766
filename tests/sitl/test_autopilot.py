"""The autopilot core without sockets: ArduCopter's GUIDED_NOGPS thrust semantics, PX4 mode logic."""
import math

import pytest

from mavlink_bridge.common.frames import euler_from_quat
from mavlink_bridge.mavlink.modes import CopterMode, MavCmd, MavResult
from sitl.autopilot.modes import Autopilot, AutopilotConfig, Mode
from sitl.physics.airframe import VehicleConfig
from sitl.scenario import ScenarioConfig
from sitl.simulation import SimulatedVehicle


def _guided_nogps(guid_options: int, arming_delay_s: float = 0.0) -> SimulatedVehicle:
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(personality="ardupilot", imu_warmup_s=0.0,
                                                            arming_delay_s=arming_delay_s, spool_time_s=0.0),
                           ScenarioConfig(), position_ned_m=(0.0, 0.0, 0.0))
    ap = sim.autopilot
    assert ap.set_param("GUID_OPTIONS", guid_options) is None
    for _ in range(20):
        ap.on_setpoint(sim.t, (1.0, 0.0, 0.0, 0.0), 0.5, (0.0, 0.0, 0.0), 7)
        sim.advance(0.01)
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.GUIDED_NOGPS)).result == MavResult.ACCEPTED
    assert ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,)).result == MavResult.ACCEPTED
    assert ap.mode is Mode.OFFBOARD and ap.custom_mode() == CopterMode.GUIDED_NOGPS
    return sim


def _fly(sim, thrust, seconds):
    for _ in range(int(seconds / 0.01)):
        sim.autopilot.on_setpoint(sim.t, (1.0, 0.0, 0.0, 0.0), thrust, (0.0, 0.0, 0.0), 7)
        sim.advance(0.01)
    return sim.plant.state()


def test_guided_nogps_thrust_is_a_climb_rate_demand():
    sim = _guided_nogps(0)
    s = _fly(sim, 0.8, 3.0)  # (0.8 − 0.5)·2·2.5 m/s = 1.5 m/s up
    assert -s.velocity_ned_m_s[2] == pytest.approx(1.5, abs=0.1)
    alt = -s.position_ned_m[2]
    s = _fly(sim, 0.5, 2.0)  # 0.5 = hold altitude
    assert abs(s.velocity_ned_m_s[2]) < 0.1 and -s.position_ned_m[2] == pytest.approx(alt, abs=0.6)
    s = _fly(sim, 0.2, 2.0)  # below 0.5 the scale is WPNAV_SPEED_DN's: (0.5 − 0.2)·2·1.5 m/s = 0.9 m/s down
    assert s.velocity_ned_m_s[2] == pytest.approx(0.9, abs=0.1)
    assert sim.autopilot.set_param("WPNAV_SPEED_UP", 100.0) is None  # cm/s: flown once stored
    s = _fly(sim, 0.8, 3.0)
    assert -s.velocity_ned_m_s[2] == pytest.approx(0.6, abs=0.1)


def test_guid_options_bit_3_makes_it_raw_throttle():
    sim = _guided_nogps(8)
    s = _fly(sim, 0.2, 1.0)  # raw throttle below hover (0.32): it cannot lift off
    assert s.position_ned_m[2] == pytest.approx(0.0, abs=1e-6)
    s = _fly(sim, 0.45, 1.5)  # above hover: it climbs, accelerating
    assert -s.velocity_ned_m_s[2] > 1.0


def test_arducopter_holds_its_motors_for_the_arming_delay_then_flies():
    sim = _guided_nogps(8, arming_delay_s=2.0)
    s = _fly(sim, 0.45, 1.9)  # above hover throttle, inside the 2 s arming delay: the motors idle
    assert s.position_ned_m[2] == pytest.approx(0.0, abs=1e-6)
    assert max(s.rotor_speed_rad_s) <= sim.vehicle.rotor_speed_min_rad_s * 1.01
    s = _fly(sim, 0.45, 1.0)  # after it: the throttle flies
    assert -s.position_ned_m[2] > 0.05


@pytest.mark.parametrize("guid_options", [8, 0])
def test_arducopter_levels_and_holds_its_altitude_in_guided_nogps_after_guid_timeout(guid_options):
    """ArduCopter's GUIDED_NOGPS has no setpoint-loss failsafe (ModeGuided::angle_control_run): past GUID_TIMEOUT
    (3 s) without a SET_ATTITUDE_TARGET it levels, keeps the heading and holds its altitude, and stays in the
    mode, where PX4 leaves OFFBOARD for LAND after COM_OF_LOSS_T. Before the timeout the last setpoint (a 10°
    roll) is flown; after it the vehicle is level and within 0.3 m of its altitude for 8 s, no failsafe, no
    LAND, whether the setpoints were raw thrust (GUID_OPTIONS bit 3) or climb rates; a new setpoint is flown
    again; a shorter GUID_TIMEOUT set over PARAM_SET is the one flown."""
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(personality="ardupilot", imu_warmup_s=0.0,
                                                            arming_delay_s=0.0, spool_time_s=0.0),
                           ScenarioConfig(), position_ned_m=(0.0, 0.0, -20.0))
    ap = sim.autopilot
    tilted = (math.cos(math.radians(5.0)), math.sin(math.radians(5.0)), 0.0, 0.0)  # 10° of roll

    def stream(q, thrust, seconds):
        for _ in range(int(round(seconds / 0.01))):
            ap.on_setpoint(sim.t, q, thrust, (0.0, 0.0, 0.0), 7)
            sim.advance(0.01)

    stream((1.0, 0.0, 0.0, 0.0), 0.5, 0.2)
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.GUIDED_NOGPS)).result == MavResult.ACCEPTED
    ap.armed = True  # already flying (started in the air)
    stream((1.0, 0.0, 0.0, 0.0), 0.5, 3.0)  # a climb rate of 0: the fall from the start stopped
    assert abs(sim.plant.state().velocity_ned_m_s[2]) < 0.1
    assert ap.set_param("GUID_OPTIONS", guid_options) is None
    hold = ap.hover_thrust if guid_options else 0.5  # raw throttle at hover, or a climb rate of 0
    stream(tilted, hold, 0.5)
    sim.advance(2.8)  # the stream stopped: inside GUID_TIMEOUT the last setpoint is held
    assert math.degrees(sim.plant.state().euler_rad[0]) == pytest.approx(10.0, abs=1.5)
    sim.advance(1.2)
    alt = -sim.plant.state().position_ned_m[2]
    for _ in range(80):
        sim.advance(0.1)
        s = sim.plant.state()
        assert ap.mode is Mode.OFFBOARD and ap.custom_mode() == CopterMode.GUIDED_NOGPS and not ap.failsafe
        assert abs(math.degrees(s.euler_rad[0])) < 1.0 and abs(math.degrees(s.euler_rad[1])) < 1.0
        assert -s.position_ned_m[2] == pytest.approx(alt, abs=0.3)
    assert ap.armed and not ap.landed
    stream(tilted, hold, 0.5)  # setpoints again: flown again
    assert math.degrees(sim.plant.state().euler_rad[0]) > 5.0
    assert ap.set_param("GUID_TIMEOUT", 0.5) is None
    sim.advance(1.5)
    assert abs(math.degrees(sim.plant.state().euler_rad[0])) < 1.0 and ap.mode is Mode.OFFBOARD


def test_arducopter_flies_nothing_streamed_before_guided_nogps_and_enters_it_level_at_a_climb_rate_of_0():
    """ArduCopter drops a SET_ATTITUDE_TARGET outside its guided modes (GCS_MAVLINK_Copter::
    handle_message_set_attitude_target), and GUIDED_NOGPS starts level at the attitude target's heading with a
    climb rate of 0 and GUID_TIMEOUT counted from the entry (ModeGuided::angle_control_start), until the first
    setpoint. So a 20° roll at 0.6 of the hover throttle streamed in ALT_HOLD is not flown there, nor after the
    change to GUIDED_NOGPS: 2.5 s in it (inside GUID_TIMEOUT) the vehicle is level within 1° and within 0.3 m of
    its altitude; the next setpoint is flown. (The SITL buffered it and rolled the vehicle 7° in 0.1 s.)"""
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(personality="ardupilot", imu_warmup_s=0.0,
                                                            arming_delay_s=0.0, spool_time_s=0.0),
                           ScenarioConfig(), position_ned_m=(0.0, 0.0, -20.0))
    ap = sim.autopilot
    assert ap.set_param("GUID_OPTIONS", 8) is None  # raw throttle, as the companion sets it
    ap.armed = True  # already flying (started in the air)
    sim.advance(0.01)
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.ALT_HOLD)).result == MavResult.ACCEPTED
    sim.advance(3.0)
    rolled = (math.cos(math.radians(10.0)), math.sin(math.radians(10.0)), 0.0, 0.0)  # 20° of roll
    for _ in range(100):
        assert ap.on_setpoint(sim.t, rolled, 0.6 * ap.hover_thrust, (0.0, 0.0, 0.0), 7)  # well formed: not refused
        sim.advance(0.01)
    assert ap.setpoints_dropped == 100 and abs(math.degrees(sim.plant.state().euler_rad[0])) < 1.0
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.GUIDED_NOGPS)).result == MavResult.ACCEPTED
    alt = -sim.plant.state().position_ned_m[2]
    for _ in range(25):
        sim.advance(0.1)
        s = sim.plant.state()
        assert abs(math.degrees(s.euler_rad[0])) < 1.0 and abs(math.degrees(s.euler_rad[1])) < 1.0
        assert -s.position_ned_m[2] == pytest.approx(alt, abs=0.3) and ap.mode is Mode.OFFBOARD
    for _ in range(50):
        ap.on_setpoint(sim.t, rolled, ap.hover_thrust, (0.0, 0.0, 0.0), 7)
        sim.advance(0.01)
    assert math.degrees(sim.plant.state().euler_rad[0]) > 10.0 and ap.setpoints_dropped == 100


def _arducopter_on_the_ground() -> SimulatedVehicle:
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(personality="ardupilot", imu_warmup_s=0.0,
                                                            arming_delay_s=0.0, spool_time_s=0.0),
                           ScenarioConfig(), position_ned_m=(0.0, 0.0, 0.0))
    sim.advance(0.5)
    return sim


def test_arducopter_guided_is_guided_takes_off_in_it_and_flies_attitude_setpoints_in_its_angle_submode():
    """ArduCopter's GUIDED (4) is its own mode, not LOITER: entered, it reports 4; a NAV_TAKEOFF there climbs in
    GUIDED's TakeOff submode and holds at the altitude in GUIDED (ModeGuided::takeoff_run); a SET_ATTITUDE_TARGET
    puts it in the angle submode (ModeGuided::set_angle, angle_control_start) and is flown as GUIDED_NOGPS flies
    it, GUID_TIMEOUT included, the HEARTBEAT still GUIDED. The SITL mapped GUIDED to its position hold: the
    HEARTBEAT said LOITER, and the attitude setpoints were dropped."""
    sim = _arducopter_on_the_ground()
    ap = sim.autopilot
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.GUIDED)).result == MavResult.ACCEPTED
    assert ap.custom_mode() == CopterMode.GUIDED
    assert ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,)).result == MavResult.ACCEPTED
    assert ap.command(sim.t, MavCmd.NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 2.0)).result == MavResult.ACCEPTED
    for _ in range(80):
        sim.advance(0.1)
        assert ap.custom_mode() == CopterMode.GUIDED
    s = sim.plant.state()
    assert -s.position_ned_m[2] == pytest.approx(2.0, abs=0.15) and abs(s.velocity_ned_m_s[2]) < 0.1
    assert ap.command(sim.t, MavCmd.NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 4.0)).result == MavResult.FAILED  # flying
    rolled = (math.cos(math.radians(5.0)), math.sin(math.radians(5.0)), 0.0, 0.0)  # 10° of roll
    for _ in range(50):
        assert ap.on_setpoint(sim.t, rolled, 0.5, (0.0, 0.0, 0.0), 7)  # thrust 0.5: a climb rate of 0
        sim.advance(0.01)
    s = sim.plant.state()
    assert math.degrees(s.euler_rad[0]) == pytest.approx(10.0, abs=1.5) and ap.setpoints_dropped == 0
    assert ap.flies_setpoints and ap.custom_mode() == CopterMode.GUIDED
    sim.advance(3.5)  # past GUID_TIMEOUT: level, in GUIDED
    s = sim.plant.state()
    assert abs(math.degrees(s.euler_rad[0])) < 1.0 and ap.custom_mode() == CopterMode.GUIDED
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.LOITER)).result == MavResult.ACCEPTED
    assert ap.custom_mode() == CopterMode.LOITER and not ap.flies_setpoints
    ap.on_setpoint(sim.t, rolled, 0.5, (0.0, 0.0, 0.0), 7)
    assert ap.setpoints_dropped == 1  # LOITER is no guided mode
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.GUIDED)).result == MavResult.ACCEPTED
    assert not ap.flies_setpoints  # back in GUIDED: its position hold until the next setpoint


def test_px4_enters_land_disarmed_refuses_to_arm_in_it_and_answers_a_refused_arming_temporarily_rejected():
    """PX4 changes mode disarmed (UserModeIntention::change: "Always allow mode change while disarmed"), AUTO.LAND
    too, by DO_SET_MODE or NAV_LAND ("Landing at current position"); AUTO.LAND prevents arming
    (mode_req_prevent_arming: "Mode not suitable for arming", also in SYS_STATUS's pre-arm bit), and Commander
    answers a refused arming TEMPORARILY_REJECTED. The SITL DENIED LAND disarmed and a refused arming."""
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(), ScenarioConfig(), position_ned_m=(0.0, 0.0, 0.0))
    ap = sim.autopilot
    sim.advance(0.5)
    assert ap.command(sim.t, MavCmd.NAV_LAND, ()).result == MavResult.ACCEPTED and ap.mode is Mode.LAND
    assert (6, "Landing at current position") in ap.events
    assert ap.prearm_failure(sim.t) == "Mode not suitable for arming"
    res = ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,))
    assert res.result == MavResult.TEMPORARILY_REJECTED and "Mode not suitable for arming" in res.text
    assert not ap.armed
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, 4, 3)).result == MavResult.ACCEPTED  # AUTO.LOITER
    assert ap.prearm_failure(sim.t) is None
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, 4, 6)).result == MavResult.ACCEPTED  # AUTO.LAND, by mode
    assert ap.mode is Mode.LAND and not ap.armed


def test_arducopter_does_not_arm_in_land():
    """ArduCopter enters any mode disarmed (Copter::set_mode), LAND too, and AP_Arming_Copter::arm_checks then
    refuses a mode that does not allow arming (ModeLand::allows_arming is false): "Arm: LAND mode not armable",
    MAV_RESULT_FAILED; armed once another mode is asked. The SITL DENIED LAND disarmed and armed in it."""
    sim = _arducopter_on_the_ground()
    ap = sim.autopilot
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.LAND)).result == MavResult.ACCEPTED
    assert ap.mode is Mode.LAND and ap.custom_mode() == CopterMode.LAND
    assert ap.command(sim.t, MavCmd.NAV_LAND, ()).result == MavResult.ACCEPTED  # set_mode(LAND): where it is
    res = ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,))
    assert res.result == MavResult.FAILED and res.text == "Arm: LAND mode not armable" and not ap.armed
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.LOITER)).result == MavResult.ACCEPTED
    assert ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,)).result == MavResult.ACCEPTED and ap.armed


@pytest.mark.parametrize("mode, param3, altitude_m, result, climbs", [
    (CopterMode.LOITER, 0.0, 2.0, MavResult.ACCEPTED, True),
    (CopterMode.ALT_HOLD, 1.0, 2.0, MavResult.ACCEPTED, True),
    (CopterMode.ALT_HOLD, 0.0, 2.0, MavResult.FAILED, False),  # must navigate: ALT_HOLD cannot
    (CopterMode.STABILIZE, 0.0, 2.0, MavResult.FAILED, False),
    (CopterMode.GUIDED, 0.0, 0.0, MavResult.FAILED, False),  # not above the vehicle
    (CopterMode.GUIDED, 0.0, float("nan"), MavResult.FAILED, False),
    (CopterMode.GUIDED_NOGPS, 0.0, 2.0, MavResult.ACCEPTED, False),  # GUIDED's takeoff, never run
], ids=["loiter", "alt_hold_pilot_may_navigate", "alt_hold_must_navigate", "stabilize", "not_above", "nan_altitude",
        "guided_nogps"])
def test_arducopter_takes_off_only_where_its_modes_have_a_user_takeoff_and_stays_in_the_mode(
        mode, param3, altitude_m, result, climbs):
    """Mode::do_user_takeoff (ArduCopter/takeoff.cpp) and each mode's has_user_takeoff (mode.h): LOITER and
    GUIDED take off, ALT_HOLD only when param3 says the pilot may navigate, STABILIZE never; the altitude must be
    above the vehicle; GUIDED_NOGPS accepts it and flies on its attitude targets. A takeoff accepted climbs to
    within 0.15 m of the altitude in 8 s with the HEARTBEAT in the mode asked in, throughout; the SITL took off
    from any mode, reported GUIDED for it and LOITER once up."""
    sim = _arducopter_on_the_ground()
    ap = sim.autopilot
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, mode)).result == MavResult.ACCEPTED
    assert ap.command(sim.t, MavCmd.NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 2.0)).result == MavResult.FAILED  # disarmed
    assert ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,)).result == MavResult.ACCEPTED
    assert ap.command(sim.t, MavCmd.NAV_TAKEOFF, (0, 0, param3, 0, 0, 0, altitude_m)).result == result
    for _ in range(80):
        sim.advance(0.1)
        assert ap.custom_mode() == mode
    altitude = -sim.plant.state().position_ned_m[2]
    assert altitude == (pytest.approx(2.0, abs=0.15) if climbs else pytest.approx(0.0, abs=0.01))


@pytest.mark.parametrize("age_s, loss_timeout_s, granted", [(0.6, None, True), (1.05, None, False),
                                                              (0.6, 0.3, False), (0.25, 0.3, True)])
def test_px4_grants_offboard_while_the_newest_setpoint_is_younger_than_com_of_loss_t(age_s, loss_timeout_s,
                                                                                    granted):
    """PX4's offboard signal is alive while the newest setpoint is younger than COM_OF_LOSS_T (offboardCheck.cpp,
    ``data_is_recent``): setpoints at 1.5 Hz, the last 0.6 s old, are a stream (the SITL asked for 2 Hz and
    refused them); 1.05 s old, or 0.6 s with COM_OF_LOSS_T set to 0.3 s, are not."""
    ap = Autopilot(VehicleConfig(), AutopilotConfig())
    if loss_timeout_s is not None:
        assert ap.set_param("COM_OF_LOSS_T", loss_timeout_s) is None
    for t in (0.0, 0.67, 1.33):
        assert ap.on_setpoint(t, (1.0, 0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 7)
    result = ap.command(1.33 + age_s, MavCmd.DO_SET_MODE, (1, 6, 0)).result
    assert (result == MavResult.ACCEPTED) is granted and (ap.mode is Mode.OFFBOARD) is granted
    if not granted:
        assert result == MavResult.TEMPORARILY_REJECTED


def test_px4_flies_no_setpoint_received_before_offboard_and_enters_it_on_holds_last_attitude_setpoint():
    """PX4 publishes a SET_ATTITUDE_TARGET's attitude setpoint "only once in OFFBOARD" (mavlink_receiver.cpp);
    before, it only keeps the offboard signal alive. So a 20° roll streamed in HOLD is not flown after the
    switch: until the next setpoint the vehicle flies the attitude setpoint HOLD's loop published last (level,
    within 2° over 0.3 s), and nothing is echoed; the next setpoint is flown. (The SITL flew the one buffered
    in HOLD: 18° of roll in 0.3 s.)"""
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(), ScenarioConfig(), position_ned_m=(0.0, 0.0, -20.0))
    ap = sim.autopilot
    ap.armed = True
    sim.advance(0.01)
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, 4, 3)).result == MavResult.ACCEPTED  # AUTO.LOITER: HOLD
    sim.advance(3.0)
    rolled = (math.cos(math.radians(10.0)), math.sin(math.radians(10.0)), 0.0, 0.0)
    for _ in range(100):
        assert ap.on_setpoint(sim.t, rolled, ap.hover_thrust / math.cos(math.radians(20.0)), (0.0, 0.0, 0.0), 7)
        sim.advance(0.01)
    assert ap.mode is Mode.HOLD and abs(math.degrees(sim.plant.state().euler_rad[0])) < 1.0
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, 6, 0)).result == MavResult.ACCEPTED  # the signal is alive
    assert ap.published_at is None
    for _ in range(30):
        sim.advance(0.01)
        assert abs(math.degrees(sim.plant.state().euler_rad[0])) < 2.0 and ap.mode is Mode.OFFBOARD
    for _ in range(50):
        ap.on_setpoint(sim.t, rolled, ap.hover_thrust / math.cos(math.radians(20.0)), (0.0, 0.0, 0.0), 7)
        sim.advance(0.01)
    assert math.degrees(sim.plant.state().euler_rad[0]) > 15.0 and ap.published_at is not None


def test_px4_offboard_loss_hold_action():
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(offboard_loss_action="hold"), ScenarioConfig(),
                           position_ned_m=(0.0, 0.0, -3.0))
    ap = sim.autopilot
    hover = ap.hover_thrust
    for _ in range(20):
        ap.on_setpoint(sim.t, (1.0, 0.0, 0.0, 0.0), hover, (0.0, 0.0, 0.0), 7)
        sim.advance(0.01)
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, 6, 0)).result == MavResult.ACCEPTED
    ap.armed = True  # already flying (started in the air)
    sim.advance(1.2)  # no setpoints for longer than the 1 s timeout
    assert ap.mode is Mode.HOLD and ap.failsafe


def _px4() -> Autopilot:
    return Autopilot(VehicleConfig(), AutopilotConfig())


def test_an_absurd_quaternion_is_refused_not_normalised():
    ap = _px4()
    assert not ap.on_setpoint(0.0, (3e38, 3e38, 3e38, 3e38), 0.5, (0.0, 0.0, 0.0), 7)
    assert not ap.on_setpoint(0.0, (0.5, 0.0, 0.0, 0.0), 0.5, (0.0, 0.0, 0.0), 7)  # norm 0.5
    assert ap.on_setpoint(0.0, (1.0, 0.005, 0.0, 0.0), 0.5, (0.0, 0.0, 0.0), 7)  # float noise: fine


HOME_ALT_M = AutopilotConfig().home_alt_m


@pytest.mark.parametrize("param7, altitude_m, said", [
    (float("nan"), 2.5, (6, "Using minimum takeoff altitude: 2.50 m")),  # MAVSDK's: MIS_TAKEOFF_ALT
    (HOME_ALT_M + 5.0, 5.0, None),  # QGC's: an altitude AMSL
    (HOME_ALT_M + 1.0, 2.5, (2, "Using minimum takeoff altitude: 2.50 m")),  # raised, and said so
    (1.5, 2.5, (2, "Using minimum takeoff altitude: 2.50 m")),  # 1.5 m AMSL: far below home
], ids=["nan", "amsl_5_m_up", "amsl_1_m_up", "amsl_1.5_m"])
def test_px4_takes_off_disarmed_then_armed_to_param7_amsl_and_mis_takeoff_alt_up_at_least(param7, altitude_m, said):
    """PX4's NAV_TAKEOFF changes the mode alone (Commander.cpp: ACCEPTED disarmed; the arming then takes off, as
    PX4's ``commander takeoff`` does) and climbs to param7, AMSL, raised to MIS_TAKEOFF_ALT (2.5 m) above the
    vehicle with a "Using minimum takeoff altitude" (Navigator's takeoff.cpp). The SITL DENIED it disarmed and read
    param7 as metres above home: QGC's takeoff, 490 m AMSL, was "beyond 100 m"."""
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(), ScenarioConfig(), position_ned_m=(0.0, 0.0, 0.0))
    ap = sim.autopilot
    sim.advance(0.5)
    assert ap.command(sim.t, MavCmd.NAV_TAKEOFF, (0, 0, 0, 0, math.nan, math.nan, param7)).result \
        == MavResult.ACCEPTED
    assert ap.mode is Mode.TAKEOFF and not ap.armed
    assert (said in ap.events) if said else not any("minimum takeoff" in text for _, text in ap.events)
    sim.advance(1.0)  # disarmed in AUTO.TAKEOFF: nothing flies
    assert sim.plant.state().position_ned_m[2] == pytest.approx(0.0, abs=1e-6)
    assert ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,)).result == MavResult.ACCEPTED
    sim.advance(altitude_m / ap.config.takeoff_speed_m_s + 4.0)
    assert -sim.plant.state().position_ned_m[2] == pytest.approx(altitude_m, abs=0.15) and ap.mode is Mode.HOLD


def test_a_takeoff_altitude_beyond_the_maximum_is_denied_with_the_reason():
    ap = _px4()
    ap.command(0.0, MavCmd.COMPONENT_ARM_DISARM, (1.0,))
    res = ap.command(0.0, MavCmd.NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 3e38))
    assert res.result == MavResult.DENIED and "beyond 100 m" in res.text


@pytest.mark.parametrize("name,value,why", [("MPC_LAND_SPEED", 21196.0, "within"), ("NO_SUCH", 1.0, "unknown"),
                                            ("MPC_THR_HOVER", float("nan"), "within")])
def test_param_set_checks_the_declared_table(name, value, why):
    ap = _px4()
    before = dict(ap.params)
    refused = ap.set_param(name, value)
    assert refused is not None and why in refused and ap.params == before


def test_the_parameters_stored_are_the_ones_flown():
    ap = _px4()
    assert ap.set_param("MPC_LAND_SPEED", 0.4) is None and ap.land_speed_m_s == 0.4
    assert ap.set_param("COM_OF_LOSS_T", 2.5) is None and ap.offboard_loss_timeout_s == 2.5


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_armed_on_the_ground_and_never_airborne_disarms_after_the_preflight_delay(personality):
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(personality=personality, imu_warmup_s=0.0),
                           ScenarioConfig(), position_ned_m=(0.0, 0.0, 0.0))
    ap = sim.autopilot
    sim.advance(0.5)
    assert ap.command(sim.t, MavCmd.COMPONENT_ARM_DISARM, (1,)).result == MavResult.ACCEPTED
    sim.advance(9.5)
    assert ap.armed  # 9.5 s: still armed
    sim.advance(1.0)
    assert not ap.armed and any("no takeoff" in text for _, text in ap.events)


def _px4_offboard_in_the_air(scenario: ScenarioConfig | None = None, altitude_m: float = 3.0,
                             vehicle: VehicleConfig | None = None,
                             config: AutopilotConfig | None = None) -> SimulatedVehicle:
    sim = SimulatedVehicle(vehicle or VehicleConfig(), config or AutopilotConfig(), scenario or ScenarioConfig(),
                           position_ned_m=(0.0, 0.0, -altitude_m))
    ap = sim.autopilot
    for _ in range(20):
        ap.on_setpoint(sim.t, (1.0, 0.0, 0.0, 0.0), ap.hover_thrust, (0.0, 0.0, 0.0), 7)
        sim.advance(0.01)
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, 6, 0)).result == MavResult.ACCEPTED
    ap.armed = True
    return sim


def test_a_stale_setpoints_rate_feed_forward_is_dropped_at_once():
    sim = _px4_offboard_in_the_air()
    ap = sim.autopilot
    for _ in range(30):  # a yaw-rate feed-forward of 1 rad/s (type_mask 0: rates used)
        ap.on_setpoint(sim.t, (1.0, 0.0, 0.0, 0.0), ap.hover_thrust, (0.0, 0.0, 1.0), 0)
        sim.advance(0.01)
    assert sim.plant.state().angular_velocity_frd_rad_s[2] > 0.3
    sim.advance(0.9)  # the stream stopped: inside the 1 s loss timeout
    assert ap.mode is Mode.OFFBOARD and not ap.failsafe
    s = sim.plant.state()
    # it holds the last setpoint's attitude (yaw 0), not its rate: a held 1 rad/s would have turned it ~1 rad
    assert abs(s.euler_rad[2]) < 0.1 and abs(s.angular_velocity_frd_rad_s[2]) < 0.2, s.euler_rad


ZERO_Q = (0.0, 0.0, 0.0, 0.0)  # what MAVSDK's set_attitude_rate sends beside type_mask bit 7


def _rates(sim, rates, thrust, seconds, type_mask=128, q=ZERO_Q):
    for _ in range(int(round(seconds / 0.01))):
        assert sim.autopilot.on_setpoint(sim.t, q, thrust, rates, type_mask)
        sim.advance(0.01)
    return sim.plant.state()


def test_px4_flies_a_rates_only_setpoint_and_ignores_its_quaternion():
    """type_mask bit 7 (MAVSDK's set_attitude_rate: q = 0): PX4 publishes the body rates as its rate setpoint
    (mavlink_receiver.cpp, the handler's second branch) and it keeps OFFBOARD's stream alive. 0.5 rad/s of yaw
    for 1 s turns the vehicle 0.5 rad (within 0.1), level; 0.4 rad/s of roll for 0.5 s rolls it by 0.2 rad
    (within 0.05); the echo it does not make is tested over MAVLink. (The SITL refused the zero quaternion: no stream,
    the failsafe's LAND 1 s later.)"""
    sim = _px4_offboard_in_the_air(altitude_m=20.0)  # it falls from the start until armed: room to fall
    ap = sim.autopilot
    s = _rates(sim, (0.0, 0.0, 0.5), ap.hover_thrust, 1.0)
    assert s.euler_rad[2] == pytest.approx(0.5, abs=0.1)
    assert abs(s.euler_rad[0]) < 0.02 and abs(s.euler_rad[1]) < 0.02
    s = _rates(sim, (0.4, 0.0, 0.0), ap.hover_thrust, 0.5)
    assert s.euler_rad[0] == pytest.approx(0.2, abs=0.05)
    _rates(sim, (0.0, 0.0, 0.0), ap.hover_thrust, 1.5)  # 1.5 s more: longer than COM_OF_LOSS_T, a live stream
    assert ap.mode is Mode.OFFBOARD and not ap.failsafe and ap.setpoints_dropped == 0


def test_px4_drops_a_setpoint_that_ignores_the_attitude_and_the_roll_rate_and_zeroes_an_ignored_thrust():
    """Bit 7 with roll's or pitch's rate ignored falls through both of PX4's branches: nothing is published, no
    stream is kept alive, so the offboard-loss failsafe lands the vehicle 1 s later. THROTTLE_IGNORE (bit 6)
    beside an attitude leaves the published thrust at 0 (fill_thrust skipped)."""
    sim = _px4_offboard_in_the_air(altitude_m=10.0)
    ap = sim.autopilot
    _rates(sim, (0.0, 0.0, 0.5), ap.hover_thrust, 1.5, type_mask=128 | 0b001)
    assert ap.setpoints_dropped == 150 and ap.mode is Mode.LAND and ap.failsafe
    sim = _px4_offboard_in_the_air(altitude_m=10.0)
    ap = sim.autopilot
    _rates(sim, (0.0, 0.0, 0.0), ap.hover_thrust, 0.3, type_mask=7 | 64, q=(1.0, 0.0, 0.0, 0.0))
    assert ap.attitude_target[1] == 0.0 and sim.plant.state().velocity_ned_m_s[2] > 1.0  # falling
    assert ap.mode is Mode.OFFBOARD and ap.setpoints_dropped == 0


def test_arducopter_flies_rates_only_and_drops_ill_defined_setpoints():
    """ArduCopter takes bit 7 as the three body rates (attitude_quat zero: input_rate_bf_roll_pitch_yaw) and
    drops, leaving the vehicle on what it had and GUID_TIMEOUT counting, a setpoint whose throttle is ignored
    or whose body rates are given for some axes only (GCS_MAVLink_Copter.cpp: ``mode_guided.init(true)``)."""
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(personality="ardupilot", imu_warmup_s=0.0,
                                                            arming_delay_s=0.0, spool_time_s=0.0),
                           ScenarioConfig(), position_ned_m=(0.0, 0.0, -20.0))
    ap = sim.autopilot
    assert ap.set_param("GUID_OPTIONS", 8) is None
    ap.armed = True
    sim.advance(0.01)
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, (1, CopterMode.GUIDED_NOGPS)).result == MavResult.ACCEPTED
    s = _rates(sim, (0.0, 0.0, 0.5), ap.hover_thrust, 1.0)
    assert s.euler_rad[2] == pytest.approx(0.5, abs=0.1) and ap.setpoints_dropped == 0
    s = _rates(sim, (9.0, 9.0, 9.0), ap.hover_thrust, 0.3, type_mask=128 | 7)  # all three ignored: rates of 0
    assert abs(s.angular_velocity_frd_rad_s[2]) < 0.05 and ap.setpoints_dropped == 0
    level = (1.0, 0.0, 0.0, 0.0)
    rolled = (math.cos(math.radians(10.0)), math.sin(math.radians(10.0)), 0.0, 0.0)  # 20° of roll
    _rates(sim, (0.0, 0.0, 0.0), ap.hover_thrust, 1.0, type_mask=7, q=level)
    yaw = sim.plant.state().euler_rad[2]
    s = _rates(sim, (0.0, 0.0, 0.0), ap.hover_thrust, 0.5, type_mask=0b100, q=rolled)  # yaw's rate alone ignored
    assert abs(math.degrees(s.euler_rad[0])) < 1.0 and ap.setpoints_dropped == 50
    s = _rates(sim, (0.0, 0.0, 0.0), 0.0, 0.5, type_mask=7 | 64, q=rolled)  # the throttle ignored
    assert abs(math.degrees(s.euler_rad[0])) < 1.0 and ap.setpoints_dropped == 100
    assert abs(s.velocity_ned_m_s[2]) < 0.5 and s.euler_rad[2] == pytest.approx(yaw, abs=0.02)  # 0 thrust: 4.9 m/s
    sim.advance(2.2)  # 3.2 s since the last setpoint flown: GUID_TIMEOUT, level at the heading it had
    assert ap.mode is Mode.OFFBOARD and abs(sim.plant.state().euler_rad[2] - yaw) < 0.02


def test_land_descends_at_its_speed_with_a_payload_and_a_vertical_wind():
    from sitl.physics.disturbance import DisturbanceConfig, PayloadConfig

    heavy = ScenarioConfig(payload=PayloadConfig(mass_kg=0.15, t0_s=0.0),
                           disturbance=(DisturbanceConfig(kind="constant", axis="down", value=0.8),))
    sim = _px4_offboard_in_the_air(heavy, altitude_m=12.0)
    ap = sim.autopilot
    sim.advance(1.5)  # the companion went silent: the failsafe lands it
    assert ap.mode is Mode.LAND
    speeds = []
    while not ap.landed and sim.t < 30.0:
        sim.advance(0.02)
        s = sim.plant.state()
        if -s.position_ned_m[2] < 2.0:
            speeds.append(s.velocity_ned_m_s[2])
    assert ap.landed and speeds
    land = ap.land_speed_m_s
    assert max(speeds) <= land + 0.3, (max(speeds), land)  # 23 % heavier than expected, pushed down by 1/8 g


@pytest.mark.parametrize("personality, configured, expected_m_s", [("px4", None, 0.7), ("ardupilot", None, 0.5),
                                                                     ("ardupilot", 0.9, 0.9)])
def test_land_descends_at_each_autopilots_default_speed_unless_configured(personality, configured, expected_m_s):
    """LAND's descent, 5 m up: PX4's MPC_LAND_SPEED 0.7 m/s, ArduCopter's LAND_SPEED 50 cm/s (config.h) by default,
    the autopilot TOML's ``land_speed_m_s`` when given; the parameter reads the same (m/s, cm/s). The
    ArduPilot personality descended at PX4's 0.7 m/s."""
    sim = SimulatedVehicle(VehicleConfig(), AutopilotConfig(personality=personality, imu_warmup_s=0.0,
                                                            land_speed_m_s=configured),
                           ScenarioConfig(), position_ned_m=(0.0, 0.0, -5.0))
    ap = sim.autopilot
    ap.armed = True  # already flying (started in the air)
    sim.advance(0.01)
    mode = (1, 4, 6) if personality == "px4" else (1, CopterMode.LAND)  # AUTO.LAND, LAND
    assert ap.command(sim.t, MavCmd.DO_SET_MODE, mode).result == MavResult.ACCEPTED and ap.mode is Mode.LAND
    sim.advance(3.0)  # settled on its descent, still 1 m up or more
    assert -sim.plant.state().position_ned_m[2] > 1.0
    assert sim.plant.state().velocity_ned_m_s[2] == pytest.approx(expected_m_s, abs=0.05)
    stored = ap.params["MPC_LAND_SPEED"] if personality == "px4" else ap.params["LAND_SPEED"] / 100.0
    assert stored == pytest.approx(expected_m_s)


def test_arducopters_land_detector_needs_low_throttle_for_a_second():
    sim = _guided_nogps(8)
    ap = sim.autopilot
    hover = ap.hover_thrust
    _fly(sim, 0.9 * hover, 2.0)  # on the ground, still, level, but at 90 % of the hover throttle
    assert sim.plant.state().position_ned_m[2] == pytest.approx(0.0, abs=1e-6) and not ap.landed
    _fly(sim, 0.05, 0.8)  # throttle at its lower limit: not yet a second of it
    assert not ap.landed
    _fly(sim, 0.05, 0.4)
    assert ap.landed


def test_px4_drops_the_roll_and_pitch_rate_feed_forward_and_arducopter_uses_it():
    """PX4's mavlink_receiver keeps only the yaw rate beside an attitude; ArduCopter's set_angle takes all
    three as a feed-forward. A level setpoint with 1 rad/s of roll rate: PX4 stays level, ArduCopter rolls
    to where its P loop balances the feed-forward, 1/P rad."""
    px4 = _px4_offboard_in_the_air()
    ardu = _guided_nogps(8)
    ardu.plant.x[2] = -5.0  # in the air, as the PX4 one (only the attitude is compared)
    rolls = {}
    for name, sim in (("px4", px4), ("ardupilot", ardu)):
        ap = sim.autopilot
        for _ in range(150):
            ap.on_setpoint(sim.t, (1.0, 0.0, 0.0, 0.0), ap.hover_thrust, (1.0, 0.0, 0.0), 0)
            sim.advance(0.01)
        rolls[name] = sim.plant.state().euler_rad[0]
    assert abs(rolls["px4"]) < 0.01
    assert rolls["ardupilot"] == pytest.approx(1.0 / ardu.autopilot.config.attitude_p[0], rel=0.2)


@pytest.mark.parametrize("limit, level", [(0.3, True), (0.03, False)])
def test_the_rate_integrator_takes_up_a_weak_motor_within_pxs_integrator_limit(limit, level):
    """heavy_550 hovers on a level attitude setpoint when rotor 1 loses 20 % of its thrust. PX4's rate
    integrator may give up to MC_PR_INT_LIM (0.3) of the axis's full torque (RateControl::updateIntegral):
    that takes the lost torque up and the vehicle comes back level. Held to a tenth of that (about where the
    SITL's old ±0.5 rad bound on the integrated error held it, 0.04) it stays pitched away from its setpoint,
    as the old bound left heavy_550 13° off its own in the weak-motor hover."""
    import dataclasses

    from sitl.autopilot.control import rate_integral_bounds
    from sitl.physics.disturbance import MotorFaultConfig
    from sitl.physics.mixer import Mixer
    from sitl.zoo import load_zoo

    zoo = load_zoo("heavy_550")
    cfg = dataclasses.replace(zoo.autopilot, rate_integrator_limit=(limit, limit, 0.3))
    bound = rate_integral_bounds(zoo.vehicle, cfg)
    assert bound[1] * zoo.vehicle.inertia_kg_m2[1] * cfg.rate_i[1] == pytest.approx(
        limit * Mixer(zoo.vehicle).full_torques_n_m()[1], rel=1e-12)
    fault = ScenarioConfig(motor_fault=MotorFaultConfig(rotor=1, thrust_factor=0.8, t0_s=0.0))
    sim = _px4_offboard_in_the_air(fault, 30.0, zoo.vehicle, cfg)
    s = _fly(sim, sim.autopilot.hover_thrust, 6.0)
    pitch_deg = abs(math.degrees(euler_from_quat(s.q_nb)[1]))
    if level:
        assert pitch_deg < 1.0
    else:
        assert pitch_deg > 5.0


def test_each_personality_bounds_its_rate_integrator_as_its_autopilot_does():
    """Unset, the rate integrator's limit is the personality's: PX4's MC_*_INT_LIM (0.3 of the axis's full
    torque), ArduCopter's ATC_RAT_*_IMAX (0.5 of the motors' normalised output); a limit the file sets
    overrides either."""
    import dataclasses

    from sitl.autopilot.control import RATE_INTEGRATOR_LIMIT, rate_integral_bounds
    from sitl.physics.mixer import Mixer
    from sitl.zoo import load_zoo

    zoo = load_zoo("iris_450")
    assert zoo.autopilot.rate_integrator_limit is None
    full = Mixer(zoo.vehicle).full_torques_n_m()
    for personality, share in (("px4", 0.3), ("ardupilot", 0.5)):
        assert RATE_INTEGRATOR_LIMIT[personality] == (share, share, share)
        cfg = dataclasses.replace(zoo.autopilot, personality=personality)
        for i, bound in enumerate(rate_integral_bounds(zoo.vehicle, cfg)):
            assert bound * zoo.vehicle.inertia_kg_m2[i] * cfg.rate_i[i] == pytest.approx(share * full[i], rel=1e-12)
    own = dataclasses.replace(zoo.autopilot, personality="ardupilot", rate_integrator_limit=(0.1, 0.2, 0.3))
    torques = [b * j * k for b, j, k in zip(rate_integral_bounds(zoo.vehicle, own), zoo.vehicle.inertia_kg_m2,
                                            own.rate_i)]
    assert torques == pytest.approx([0.1 * full[0], 0.2 * full[1], 0.3 * full[2]], rel=1e-12)

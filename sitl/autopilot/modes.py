"""The autopilot core of the SITL vehicle: modes, arming, the offboard protocol, failsafe, landing (its
controllers are :mod:`sitl.autopilot.control`). Pure: state and time in, commands and events out (no
sockets, no clocks).

Behaviour follows PX4 as a standard client (MAVSDK) expects it (px4-offboard-wire.md):

- setpoints (SET_ATTITUDE_TARGET) are accepted in every mode, as the offboard signal, and flown only in
  OFFBOARD: OFFBOARD starts on the last attitude setpoint of the mode before (the ArduCopter personality
  drops them outside its guided modes, and GUIDED_NOGPS starts level at a climb rate of 0: below), and their
  type_mask read as each autopilot reads it (:meth:`Autopilot.on_setpoint`): an attitude with a yaw-rate
  feed-forward (PX4) or all three rates (ArduCopter), or with bit 7 the body rates alone (MAVSDK's
  ``set_attitude_rate``);
- OFFBOARD is granted (and armed in) only while the offboard signal is alive: the newest setpoint
  younger than COM_OF_LOSS_T (PX4's offboardCheck.cpp; MAVSDK asks ≈5 ms after its first setpoint);
- in OFFBOARD, a setpoint older than ``offboard_loss_timeout_s`` (1 s) fails safe to LAND (or HOLD); the
  ArduCopter personality has no such failsafe in GUIDED_NOGPS: a setpoint older than GUID_TIMEOUT
  (``guided_timeout_s``, 3 s) levels the vehicle and holds its altitude, and it stays in the mode;
- LAND descends at ``land_speed_m_s``, detects touchdown, and disarms ``disarm_after_land_s`` later;
- arming is refused with a reason: not on the ground, not level, in failsafe, OFFBOARD with no
  setpoint stream, or (ArduCopter personality) during the IMU warm-up after boot.

Inner loop in PX4's style (Brescianini et al. 2013 as in PX4's AttitudeControl): attitude error
quaternion → body-rate setpoint (P) → rate PID → angular acceleration × J → torques; collective thrust
from the normalised thrust. HOLD, TAKEOFF and LAND use a position P → velocity PI → acceleration →
tilt and thrust cascade (PX4's PositionControl in miniature).

The ArduCopter personality (``personality = "ardupilot"``) holds the motors at idle for ``arming_delay_s``
after arming (ArduCopter's ARMING_DELAY_SEC, 2 s, ``ArduCopter/config.h``; ``ap.in_arming_delay`` in
``motors.cpp``), then ramps to the demanded thrust over ``spool_time_s`` (MOT_SPOOL_TIME, 0.5 s by default).
Otherwise it changes the wire only: mode numbers, the
PARAM set (GUID_OPTIONS), GUIDED_NOGPS where the setpoint's thrust is a climb-rate demand (0.5 = hold)
unless GUID_OPTIONS bit 3 makes it raw throttle, and a pre-arm IMU warm-up. Its GUIDED_NOGPS is ArduCopter's
(ArduCopter/mode_guided_nogps.cpp, mode_guided.cpp, GCS_MAVLink_Copter.cpp), not PX4's OFFBOARD: entered
with no setpoint stream (``ModeGuidedNoGPS::init`` only calls ``angle_control_start`` and returns true) and
armed in it without one (``ModeGuided::allows_arming`` lets a ground station arm); a SET_ATTITUDE_TARGET outside
the guided modes (GUIDED_NOGPS, GUIDED) is dropped (``handle_message_set_attitude_target`` returns unless
``copter.flightmode->in_guided_mode()``), so nothing streamed before the mode change is flown; on entry the
targets start level at the attitude target's heading, body rates 0, climb rate 0, and GUID_TIMEOUT's clock
from the entry (``angle_control_start``), until the first setpoint. Its GUIDED (4) is a mode of its own
(``Mode.GUIDED``): a position hold (``ModeGuided::init`` stops and holds), a NAV_TAKEOFF there climbs and holds
at the altitude in GUIDED, and a SET_ATTITUDE_TARGET puts it in the angle submode, flown as GUIDED_NOGPS flies
it (``ModeGuided::set_angle``); a NAV_TAKEOFF is taken only where ArduCopter takes it, and runs inside the mode
asked in (:meth:`Autopilot._copter_takeoff`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from mavlink_bridge.common.frames import euler_from_quat, is_unit_quaternion, quat_from_euler, quat_normalize
from mavlink_bridge.common.schema import param
from mavlink_bridge.mavlink.modes import (
    CopterMode,
    LandedState,
    MavCmd,
    MavResult,
    Px4AutoSub,
    Px4Main,
    px4_custom_mode,
)
from sitl.autopilot.control import Estimate, InnerLoops
from sitl.physics.airframe import VehicleConfig

__all__ = ["AutopilotConfig", "Autopilot", "Mode", "LandedState", "Estimate", "CommandResult", "MavResult",
           "MavCmd"]


class Mode(Enum):
    HOLD = "HOLD"
    POSCTL = "POSCTL"
    OFFBOARD = "OFFBOARD"
    LAND = "LAND"
    TAKEOFF = "TAKEOFF"
    STABILIZE = "STABILIZE"
    ALT_HOLD = "ALT_HOLD"
    GUIDED = "GUIDED"  # ArduCopter only: its GUIDED (4), a position hold until a SET_ATTITUDE_TARGET (Autopilot)


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """The autopilot's parameters (the SITL's own; PX4 names in the docs where one exists)."""

    personality: str = param("px4", choices=("px4", "ardupilot"))
    offboard_loss_timeout_s: float = param(1.0, unit="s", gt=0.0, max=60.0, doc="COM_OF_LOSS_T")
    offboard_loss_action: str = param("land", choices=("land", "hold"), doc="COM_OBL_RC_ACT")
    land_speed_m_s: float | None = param(
        None, unit="m/s", gt=0.0, max=5.0,
        doc="LAND's descent speed (MPC_LAND_SPEED, LAND_SPEED); unset: the personality's (LAND_SPEED_M_S: PX4's 0.7 "
            "m/s, ArduCopter's 50 cm/s)")
    takeoff_speed_m_s: float = param(1.0, unit="m/s", gt=0.0, max=5.0, doc="MPC_TKO_SPEED")
    takeoff_altitude_m: float = param(2.5, unit="m", gt=0.0, max=100.0, doc="MIS_TAKEOFF_ALT")
    disarm_after_land_s: float = param(2.0, unit="s", min=0.0, max=60.0, doc="COM_DISARM_LAND")
    preflight_disarm_s: float = param(10.0, unit="s", min=0.0, max=600.0,
                                      doc="armed but never airborne this long: disarm (PX4's COM_DISARM_PRFLT, "
                                          "ArduCopter's DISARM_DELAY, both 10 s by default); 0: never")
    arm_tilt_max_deg: float = param(15.0, unit="deg", gt=0.0, max=90.0)
    imu_warmup_s: float = param(20.0, unit="s", min=0.0, max=600.0, doc="ArduCopter: pre-arm IMU warm-up")
    arming_delay_s: float = param(2.0, unit="s", min=0.0, max=10.0,
                                  doc="ArduCopter: motors held at idle after arming (ARMING_DELAY_SEC in config.h)")
    spool_time_s: float = param(0.5, unit="s", min=0.0, max=2.0,
                                doc="ArduCopter: ramp from idle to the thrust demanded (MOT_SPOOL_TIME default)")
    climb_rate_max_m_s: float = param(2.5, unit="m/s", gt=0.0, max=10.0,
                                      doc="ArduCopter GUIDED_NOGPS thrust 1.0: WPNAV_SPEED_UP (AC_WPNav.h, 250 cm/s)")
    descent_rate_max_m_s: float = param(1.5, unit="m/s", gt=0.0, max=5.0,
                                        doc="ArduCopter GUIDED_NOGPS thrust 0.0: WPNAV_SPEED_DN (AC_WPNav.h, 150 cm/s)")
    guided_timeout_s: float = param(3.0, unit="s", min=0.1, max=5.0,
                                    doc="ArduCopter GUID_TIMEOUT: no setpoint for this long in GUIDED_NOGPS levels "
                                        "the vehicle and holds its altitude (Parameters.cpp: default 3, range 0.1-5)")
    attitude_p: tuple[float, float, float] = param((6.5, 6.5, 2.8), unit="1/s", gt=0.0, doc="MC_*_P")
    rate_p: tuple[float, float, float] = param((25.0, 25.0, 10.0), unit="1/s", gt=0.0)
    rate_i: tuple[float, float, float] = param((15.0, 15.0, 5.0), unit="1/s^2", min=0.0)
    rate_integrator_limit: tuple[float, float, float] | None = param(
        None, min=0.0, max=1.0,
        doc="the rate integrator's torque as a share of the axis's full torque (roll, pitch, yaw); unset: the "
            "personality's (sitl.autopilot.control.RATE_INTEGRATOR_LIMIT: PX4's MC_*_INT_LIM 0.3, ArduCopter's "
            "ATC_RAT_*_IMAX 0.5)")
    rate_max_rad_s: tuple[float, float, float] = param((3.8, 3.8, 1.6), unit="rad/s", gt=0.0)
    position_p: float = param(1.0, unit="1/s", gt=0.0, doc="MPC_XY_P / MPC_Z_P")
    velocity_p: float = param(3.0, unit="1/s", gt=0.0)
    velocity_i: float = param(1.0, unit="1/s^2", min=0.0)
    velocity_z_p: float = param(4.0, unit="1/s", gt=0.0, max=50.0,
                                doc="vertical velocity P: PX4's MPC_Z_VEL_P_ACC default (mc_pos_control_params.c)")
    velocity_z_i: float = param(2.0, unit="1/s^2", min=0.0, max=50.0,
                                doc="vertical velocity I (it carries the hover thrust): PX4 MPC_Z_VEL_I_ACC")
    speed_max_m_s: float = param(3.0, unit="m/s", gt=0.0)
    tilt_max_deg: float = param(35.0, unit="deg", gt=0.0, max=80.0)
    home_lat_deg: float = param(47.397742, unit="deg", min=-90.0, max=90.0, doc="PX4 SITL's default home")
    home_lon_deg: float = param(8.545594, unit="deg", min=-180.0, max=180.0)
    home_alt_m: float = param(488.0, unit="m AMSL", min=-500.0, max=9000.0)


PARAMETERS: dict[str, dict[str, tuple[float, float, bool]]] = {
    # personality -> name -> (min, max, integer): what PARAM_SET may store (ArduPilot's @Range, PX4's min/max)
    "px4": {"COM_OF_LOSS_T": (0.0, 60.0, False), "MPC_LAND_SPEED": (0.1, 5.0, False),
            "MIS_TAKEOFF_ALT": (0.5, 100.0, False), "MPC_THR_HOVER": (0.1, 0.9, False)},
    "ardupilot": {"GUID_OPTIONS": (0.0, 65535.0, True), "MOT_THST_HOVER": (0.125, 0.6875, False),
                  "WPNAV_SPEED_UP": (10.0, 1000.0, False), "WPNAV_SPEED_DN": (10.0, 500.0, False),
                  "LAND_SPEED": (30.0, 200.0, False),
                  "GUID_TIMEOUT": (0.1, 5.0, False)},
}
"""The SITL's parameters with their ranges; the autopilot flies with their values (land speed, the
offboard-loss timeout or GUID_TIMEOUT, the takeoff altitude, GUID_OPTIONS)."""
LAND_SPEED_M_S = {"px4": 0.7, "ardupilot": 0.5}
"""Each personality's LAND descent speed, m/s, when :attr:`AutopilotConfig.land_speed_m_s` leaves it unset: PX4's
MPC_LAND_SPEED (0.7, mc_pos_control_params.c), ArduCopter's LAND_SPEED (50 cm/s, LAND_SPEED in ArduCopter/config.h;
below LAND_ALT_LOW, 10 m, where the SITL's vehicles land)."""
ARDUCOPTER_LAND_DETECTOR_S = 1.0
"""ArduCopter's LAND_DETECTOR_TRIGGER_SEC (ArduCopter/config.h)."""
FEEDFORWARD_STALE_S = 0.1
"""A setpoint older than this (ten periods of the companion's 100 Hz) keeps its attitude until the
offboard-loss failsafe, but not its body-rate feed-forward: a held rate would keep turning the vehicle."""
MAX_TAKEOFF_ALTITUDE_M = 100.0  # MIS_TAKEOFF_ALT's maximum


@dataclass(frozen=True, slots=True)
class CommandResult:
    """The answer to a command: a MAV_RESULT and, where useful, a STATUSTEXT."""

    result: int
    text: str = ""


@dataclass
class _Setpoint:
    q_nb: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    thrust: float = 0.0
    rates_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the body rates, 0 where type_mask ignores them
    times: list[float] = field(default_factory=list)  # arrival times (s) of the last few
    climb_hold: bool = False  # ArduCopter: GUIDED_NOGPS's entry targets (climb rate 0) until the first setpoint
    rates_only: bool = False  # type_mask bit 7: the body rates are the setpoint, the attitude is ignored


TYPE_MASK_ROLL_PITCH_RATE_IGNORE = 0b011
TYPE_MASK_RATES_IGNORE = 0b111
TYPE_MASK_THROTTLE_IGNORE = 1 << 6
TYPE_MASK_ATTITUDE_IGNORE = 1 << 7


def setpoint_is_well_formed(q_nb: tuple[float, float, float, float], thrust: float,
                            rates: tuple[float, float, float], type_mask: int) -> bool:
    """Whether a SET_ATTITUDE_TARGET can be flown at all: its thrust and body rates finite and, unless
    type_mask bit 7 ignores the attitude (a rates-only setpoint: MAVSDK's ``set_attitude_rate`` sends
    ``q = 0``), a finite quaternion of unit norm within ``UNIT_QUATERNION_TOLERANCE`` (refused, never
    normalised). Either personality's type_mask rules come after it (:meth:`Autopilot.on_setpoint`)."""
    if not all(math.isfinite(x) for x in (thrust, *rates)):
        return False
    return bool(type_mask & TYPE_MASK_ATTITUDE_IGNORE) or is_unit_quaternion(q_nb)


class Autopilot:
    """The mode logic and controllers of the SITL vehicle (module docstring).

    Parameters
    ----------
    vehicle : VehicleConfig
        The vehicle's truth (its own autopilot is tuned for it: mass, inertia, thrust limits).
    config : AutopilotConfig
    """

    def __init__(self, vehicle: VehicleConfig, config: AutopilotConfig) -> None:
        self.vehicle = vehicle
        self.config = config
        self.px4 = config.personality == "px4"
        self.armed = False
        self.mode = Mode.HOLD if self.px4 else Mode.STABILIZE
        self.failsafe = False
        self.landed = True
        self.landed_state = LandedState.ON_GROUND
        self.setpoint = _Setpoint()
        self.events: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) to be sent as STATUSTEXT
        land_speed = config.land_speed_m_s or LAND_SPEED_M_S[config.personality]
        self.params: dict[str, float] = ({"COM_OF_LOSS_T": config.offboard_loss_timeout_s,
                                          "MPC_LAND_SPEED": land_speed,
                                          "MIS_TAKEOFF_ALT": config.takeoff_altitude_m,
                                          "MPC_THR_HOVER": self.hover_thrust} if self.px4 else
                                         {"GUID_OPTIONS": 0.0, "MOT_THST_HOVER": self.hover_thrust,
                                          "WPNAV_SPEED_UP": config.climb_rate_max_m_s * 100.0,
                                          "WPNAV_SPEED_DN": config.descent_rate_max_m_s * 100.0,
                                          "LAND_SPEED": land_speed * 100.0,
                                          "GUID_TIMEOUT": config.guided_timeout_s})
        # ArduCopter's guided_angle_state.use_thrust: the last setpoint's thrust is throttle (GUID_OPTIONS bit 3 when
        # it arrived); cleared by GUID_TIMEOUT, kept over a mode change (a static of ArduCopter/mode_guided.cpp)
        self._guided_use_thrust = False
        self.setpoints_dropped = 0  # well-formed SET_ATTITUDE_TARGETs that the autopilot does not fly
        # ArduCopter's GUIDED in its angle submode (``guided_mode == SubMode::Angle``): a SET_ATTITUDE_TARGET
        # there starts it (``ModeGuided::set_angle``), and the mode then flies setpoints as GUIDED_NOGPS does
        self._guided_angle = False
        # the mode a takeoff reports and holds in once at its altitude: PX4's AUTO.TAKEOFF hands over to
        # AUTO.LOITER; ArduCopter's takeoff runs inside the mode it was asked in (GUIDED, LOITER, ALT_HOLD)
        self._takeoff_in = Mode.HOLD
        self.published_at: float | None = None  # arrival time of the last setpoint flown (PX4's ATTITUDE_TARGET)
        self._hold = (0.0, 0.0, 0.0)
        self._hold_yaw = 0.0
        self._takeoff_altitude_m = config.takeoff_altitude_m
        self.loops = InnerLoops(vehicle, config)
        self._touchdown_since: float | None = None
        self._armed_at = -math.inf
        self._flown_since_arm = False
        self._last_estimate: Estimate | None = None
        self._ground_since: float | None = -math.inf  # on the ground since boot
        self.attitude_target: tuple[tuple[float, float, float, float], float] = ((1.0, 0.0, 0.0, 0.0), 0.0)
        # the attitude target's angular velocity, FRD rad/s: ArduCopter's get_attitude_target_ang_vel() (the
        # setpoint's rates, its feed-forward or in rate mode its command; 0 held level), for ATTITUDE_TARGET
        self.target_rates_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
        # what ArduCopter's ATTITUDE_TARGET reports as its thrust, AC_AttitudeControl::get_throttle_in(): in
        # GUIDED_NOGPS with GUID_OPTIONS bit 3 the thrust received (ModeGuided::angle_control_run,
        # set_throttle_out(thrust_norm, ...) stores it before the angle boost), 0 while the mode zeroes the
        # throttle itself (disarmed, the arming delay, the spool-up: make_safe_ground_handling and
        # zero_throttle_and_relax_ac, ArduCopter/mode_guided.cpp)
        self.throttle_in = 0.0

    # -- facts ------------------------------------------------------------------------------------

    @property
    def hover_thrust(self) -> float:
        """Normalised thrust that holds the vehicle's weight (PX4's MPC_THR_HOVER)."""
        v = self.vehicle
        return v.mass_kg * v.gravity_m_s2 / v.max_thrust_n

    def custom_mode(self) -> int:
        """The HEARTBEAT ``custom_mode`` of the current mode in this personality."""
        if self.px4:
            return {Mode.HOLD: px4_custom_mode(Px4Main.AUTO, Px4AutoSub.LOITER),
                    Mode.POSCTL: px4_custom_mode(Px4Main.POSCTL),
                    Mode.OFFBOARD: px4_custom_mode(Px4Main.OFFBOARD),
                    Mode.LAND: px4_custom_mode(Px4Main.AUTO, Px4AutoSub.LAND),
                    Mode.TAKEOFF: px4_custom_mode(Px4Main.AUTO, Px4AutoSub.TAKEOFF),
                    Mode.STABILIZE: px4_custom_mode(Px4Main.STABILIZED),
                    Mode.ALT_HOLD: px4_custom_mode(Px4Main.ALTCTL)}[self.mode]
        return {Mode.HOLD: CopterMode.LOITER, Mode.POSCTL: CopterMode.LOITER, Mode.OFFBOARD: CopterMode.GUIDED_NOGPS,
                Mode.LAND: CopterMode.LAND, Mode.GUIDED: CopterMode.GUIDED, Mode.STABILIZE: CopterMode.STABILIZE,
                Mode.ALT_HOLD: CopterMode.ALT_HOLD}[self._copter_mode].value

    @property
    def _copter_mode(self) -> Mode:
        """The ArduCopter personality's mode as its HEARTBEAT names it: a takeoff's is the mode it runs in."""
        return self._takeoff_in if self.mode is Mode.TAKEOFF else self.mode

    @property
    def flies_setpoints(self) -> bool:
        """Whether SET_ATTITUDE_TARGET is what the vehicle flies now: PX4's OFFBOARD; ArduCopter's GUIDED_NOGPS
        (``Mode.OFFBOARD``), or its GUIDED once a setpoint has put it in the angle submode."""
        return self.mode is Mode.OFFBOARD or (self.mode is Mode.GUIDED and self._guided_angle)

    def _say(self, severity: int, text: str) -> None:
        self.events.append((severity, text))

    def offboard_stream_ok(self, now: float) -> bool:
        """PX4's offboard signal: alive while the newest setpoint is younger than COM_OF_LOSS_T
        (``OffboardChecks::checkAndReport``, src/modules/commander/HealthAndArmingChecks/checks/offboardCheck.cpp:
        ``data_is_recent = now < offboard_control_mode.timestamp + COM_OF_LOSS_T``; each SET_ATTITUDE_TARGET that
        is flown publishes an offboard_control_mode). OFFBOARD and arming in it need it, and the failsafe comes
        when it lapses; the docs' "faster than 2 Hz" is a rule of thumb against the 1 s default, not a check."""
        return self.setpoint_age(now) < self.offboard_loss_timeout_s

    def setpoint_age(self, now: float) -> float:
        times = self.setpoint.times
        return now - times[-1] if times else math.inf

    # -- inputs -----------------------------------------------------------------------------------

    def on_setpoint(self, now: float, q_nb: tuple[float, float, float, float], thrust: float,
                    rates: tuple[float, float, float], type_mask: int) -> bool:
        """Take a SET_ATTITUDE_TARGET as the personality's autopilot reads it. Returns False when it was refused
        as malformed (:func:`setpoint_is_well_formed`); a well-formed one that the autopilot does not fly is
        dropped and counted in :attr:`setpoints_dropped` (True). A thrust outside [0, 1] is clamped.
        :attr:`published_at` is the arrival time of the last one flown.

        PX4 (``MavlinkReceiver::handle_message_set_attitude_target``, src/modules/mavlink/mavlink_receiver.cpp):
        in any mode it keeps the offboard signal alive (an ``offboard_control_mode`` is published), but the
        setpoint itself is published "only once in OFFBOARD": one received before is not flown, and OFFBOARD
        starts on the attitude setpoint the previous mode's controller published last, until the next one. The
        attitude unless bit 7 ignores it (its yaw rate a feed-forward), else the body
        rates if roll's and pitch's are given (bits 0 and 1 clear; an ignored yaw rate, NaN there, is flown as
        0), else nothing: neither an ``offboard_control_mode`` nor a setpoint is published, so it does not keep
        the offboard stream alive (dropped). With bit 6 (THROTTLE_IGNORE) ``fill_thrust`` is skipped and the
        setpoint's thrust stays 0.

        ArduCopter (``GCS_MAVLINK_Copter::handle_message_set_attitude_target``, ArduCopter/GCS_MAVLink_Copter.cpp):
        only in a guided mode (``in_guided_mode()``: GUIDED_NOGPS, and GUIDED, its takeoff included, which the
        first one puts in the angle submode: ``ModeGuided::set_angle`` calls ``angle_control_start`` unless
        ``guided_mode == SubMode::Angle``, and GUIDED then flies as GUIDED_NOGPS does). Dropped, the
        vehicle flying on what it had and GUID_TIMEOUT still counting, when the throttle is ignored, or the
        body rates are given for some axes and ignored for others ("ill-defined": ``mode_guided.init(true)``,
        which GUIDED_NOGPS's ``run``, calling ``angle_control_run`` alone, never reads); with bit 7 the three
        body rates are the setpoint (``attitude_quat.zero()``: ``input_rate_bf_roll_pitch_yaw``), zero where all
        three are ignored."""
        if not setpoint_is_well_formed(q_nb, thrust, rates, type_mask):
            return False
        rates_only = bool(type_mask & TYPE_MASK_ATTITUDE_IGNORE)
        rates_given = type_mask & TYPE_MASK_RATES_IGNORE
        sp = self.setpoint
        if self.px4:
            if rates_only and type_mask & TYPE_MASK_ROLL_PITCH_RATE_IGNORE:
                self.setpoints_dropped += 1  # neither branch of the handler: nothing published
                return True
            if self.mode is not Mode.OFFBOARD:  # offboard_control_mode published: the signal alone
                self._stamp(now)
                return True
            if type_mask & TYPE_MASK_THROTTLE_IGNORE:
                thrust = 0.0
        else:
            if (self._copter_mode not in (Mode.OFFBOARD, Mode.GUIDED) or type_mask & TYPE_MASK_THROTTLE_IGNORE
                    or rates_given not in (0, TYPE_MASK_RATES_IGNORE)):
                self.setpoints_dropped += 1
                return True
            if self.mode is not Mode.OFFBOARD and not self._guided_angle:
                # GUIDED: set_angle starts the angle submode (angle_control_start), its position hold or its
                # takeoff given up, in the same mode (no mode change is reported)
                self.mode, self._guided_angle = Mode.GUIDED, True
                self._angle_control_start(now)
                sp = self.setpoint
            self._guided_use_thrust = self.thrust_is_throttle  # set_angle(..., use_thrust)
        sp.climb_hold, sp.rates_only = False, rates_only
        if not rates_only:
            sp.q_nb = quat_normalize(q_nb)
        sp.thrust = min(max(thrust, 0.0), 1.0)
        sp.rates_frd_rad_s = (0.0 if rates_given & 1 else rates[0], 0.0 if rates_given & 2 else rates[1],
                              0.0 if rates_given & 4 else rates[2])
        self._stamp(now)
        self.published_at = now
        return True

    def _stamp(self, now: float) -> None:
        times = self.setpoint.times
        times.append(now)
        if len(times) > 8:
            del times[0]

    def command(self, now: float, command: int, params: tuple[float, ...]) -> CommandResult:
        """Handle a COMMAND_LONG/COMMAND_INT of the flight (the shell answers the message requests)."""
        p = list(params) + [math.nan] * (7 - len(params))
        if command == MavCmd.COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return self._arm(now, force=p[1] == 21196.0)
            if p[0] == 0.0:
                return self._disarm(force=p[1] == 21196.0)
            return CommandResult(MavResult.DENIED, "arm: param1 must be 0 or 1")
        if command == MavCmd.DO_SET_MODE:
            return self._set_mode_cmd(now, p)
        if command == MavCmd.NAV_LAND:  # a mode change, disarmed too (as in _set_mode_cmd)
            if self.px4:  # Commander.cpp, on the mode intention taken
                self._say(6, "Landing at current position")
            self._enter(Mode.LAND, now)
            return CommandResult(MavResult.ACCEPTED)
        if command == MavCmd.NAV_TAKEOFF:
            return self._px4_takeoff(now, p) if self.px4 else self._copter_takeoff(p)
        return CommandResult(MavResult.UNSUPPORTED)

    @staticmethod
    def _beyond_the_takeoff_bound(altitude_m: float) -> CommandResult | None:
        """The SITL's own bound on a takeoff's altitude above home (neither autopilot has one): DENIED beyond it."""
        if altitude_m <= MAX_TAKEOFF_ALTITUDE_M:
            return None
        return CommandResult(MavResult.DENIED,
                             f"Takeoff denied: {altitude_m:.3g} m above home is beyond {MAX_TAKEOFF_ALTITUDE_M:.0f} m")

    def _altitude_m(self) -> float:
        """The vehicle's altitude above home (the NED origin), m; 0 before the first estimate."""
        est = self._last_estimate
        return -est.position_ned_m[2] if est else 0.0

    def _px4_takeoff(self, now: float, p: list[float]) -> CommandResult:
        """PX4's MAV_CMD_NAV_TAKEOFF. Commander only changes the mode (``_user_mode_intention.change(
        NAVIGATION_STATE_AUTO_TAKEOFF)``, src/modules/commander/Commander.cpp): ACCEPTED disarmed too, and arming in
        AUTO.TAKEOFF then takes off (PX4's own ``commander takeoff`` sends NAV_TAKEOFF, then the arming). Navigator
        (``Takeoff::set_takeoff_position``, src/modules/navigator/takeoff.cpp) climbs to param7, an altitude AMSL,
        but to MIS_TAKEOFF_ALT above the vehicle at least: "Using minimum takeoff altitude", critical when param7
        asked lower (by more than 0.1 m), info when it asked none (NaN). QGroundControl's takeoff
        (``PX4FirmwarePlugin::guidedModeTakeoff``) sends param7 AMSL and arms once it is accepted: the SITL read
        param7 as metres above home ("beyond 100 m") and refused a disarmed takeoff."""
        minimum_m = self._altitude_m() + self.takeoff_altitude_m
        asked_m = p[6] - self.config.home_alt_m if math.isfinite(p[6]) else -math.inf
        target_m = max(asked_m, minimum_m)
        denied = self._beyond_the_takeoff_bound(target_m)
        if denied is not None:
            return denied
        if not math.isfinite(asked_m):
            self._say(6, f"Using minimum takeoff altitude: {self.takeoff_altitude_m:.2f} m")
        elif asked_m < minimum_m - 0.1:
            self._say(2, f"Using minimum takeoff altitude: {self.takeoff_altitude_m:.2f} m")
        self._takeoff_altitude_m = target_m
        self._enter(Mode.TAKEOFF, now)
        return CommandResult(MavResult.ACCEPTED)

    def _copter_takeoff(self, p: list[float]) -> CommandResult:
        """ArduCopter's MAV_CMD_NAV_TAKEOFF (``GCS_MAVLINK_Copter::handle_MAV_CMD_NAV_TAKEOFF``, then
        ``Mode::do_user_takeoff``, ArduCopter/takeoff.cpp): MAV_RESULT_FAILED unless armed, landed
        (``land_complete``: "can't takeoff again"), in a mode with a user takeoff (``has_user_takeoff``,
        ArduCopter/mode.h: GUIDED's and LOITER's true, ALT_HOLD's only when param3, "horizontal navigation by pilot
        acceptable", is not zero, the base Mode's (STABILIZE, LAND) false) and with param7, metres above home, above
        the vehicle ("can't takeoff downwards"). The takeoff runs inside the mode asked in (GUIDED's TakeOff
        submode, LOITER's and ALT_HOLD's ``takeoff``): the HEARTBEAT keeps the mode, and the vehicle holds at the
        altitude in it. GUIDED_NOGPS inherits GUIDED's takeoff, but its ``run`` calls ``angle_control_run``
        alone: accepted, and nothing climbs."""
        if not self.armed:
            return CommandResult(MavResult.FAILED, "Takeoff denied: disarmed")
        if not self.landed:
            return CommandResult(MavResult.FAILED, "Takeoff denied: already flying")
        must_navigate = p[2] == 0.0  # is_zero(param3)
        mode = self._copter_mode  # a takeoff not off the ground yet: its mode's
        if not (mode in (Mode.GUIDED, Mode.HOLD, Mode.OFFBOARD) or (mode is Mode.ALT_HOLD and not must_navigate)):
            return CommandResult(MavResult.FAILED, f"Takeoff denied: no takeoff in {mode.value}")
        if not (math.isfinite(p[6]) and p[6] > self._altitude_m()):
            return CommandResult(MavResult.FAILED, f"Takeoff denied: {p[6]!r} m is not above the vehicle")
        denied = self._beyond_the_takeoff_bound(p[6])
        if denied is not None:
            return denied
        if mode is not Mode.OFFBOARD:
            self._takeoff_altitude_m, self._takeoff_in, self._guided_angle = p[6], mode, False
            self.mode = Mode.TAKEOFF  # no mode change is reported: the takeoff is the mode's own
        return CommandResult(MavResult.ACCEPTED)

    def _set_mode_cmd(self, now: float, p: list[float]) -> CommandResult:
        if not (math.isfinite(p[0]) and int(p[0]) & 1):
            return CommandResult(MavResult.UNSUPPORTED, "only custom modes are supported")
        main = int(p[1]) if math.isfinite(p[1]) else -1
        if self.px4:
            sub = int(p[2]) if math.isfinite(p[2]) else 0
            table: dict[tuple[int, int | None], Mode] = {
                (Px4Main.OFFBOARD, None): Mode.OFFBOARD,
                (Px4Main.POSCTL, None): Mode.POSCTL,
                (Px4Main.AUTO, Px4AutoSub.LOITER): Mode.HOLD,
                (Px4Main.AUTO, Px4AutoSub.LAND): Mode.LAND,
                (Px4Main.AUTO, Px4AutoSub.TAKEOFF): Mode.TAKEOFF,
                (Px4Main.STABILIZED, None): Mode.STABILIZE,
                (Px4Main.ALTCTL, None): Mode.ALT_HOLD,
            }
            mode = table.get((main, None)) or table.get((main, sub))
        else:
            copter: dict[int, Mode] = {CopterMode.STABILIZE: Mode.STABILIZE, CopterMode.ALT_HOLD: Mode.ALT_HOLD,
                    CopterMode.GUIDED: Mode.GUIDED, CopterMode.LOITER: Mode.HOLD, CopterMode.LAND: Mode.LAND,
                    CopterMode.GUIDED_NOGPS: Mode.OFFBOARD}
            mode = copter.get(main)
        if mode is None:
            return CommandResult(MavResult.UNSUPPORTED, f"mode {main}/{p[2]} not supported")
        if mode is Mode.OFFBOARD and self.px4 and not self.offboard_stream_ok(now):
            return CommandResult(MavResult.TEMPORARILY_REJECTED,
                                 "Switching to Offboard rejected: no setpoint stream")
        # LAND disarmed is a mode like any: ArduCopter enters any mode disarmed (Copter::set_mode: "allow switching
        # to any mode if disarmed. We rely on the arming check to perform"), as PX4 does (UserModeIntention::change:
        # "Always allow mode change while disarmed"), and both then refuse to arm in it (_arm, prearm_failure).
        # PX4's OFFBOARD, which that rule lets in disarmed too, is still refused above without a stream: what
        # PX4's failsafe state machine then shows disarmed, with no offboard signal, is not modelled
        if mode is Mode.TAKEOFF and self.mode is not Mode.TAKEOFF:  # PX4's AUTO.TAKEOFF asked as a mode:
            return self._px4_takeoff(now, [math.nan] * 7)  # NAV_TAKEOFF's with no altitude (takeoff.cpp)
        if not self.px4 and mode is self._copter_mode:
            return CommandResult(MavResult.ACCEPTED)  # the mode it is in (set_mode to the same mode does nothing)
        self._enter(mode, now)
        if mode is Mode.OFFBOARD:
            self.failsafe = False
        return CommandResult(MavResult.ACCEPTED)

    def _arm(self, now: float, force: bool) -> CommandResult:
        if self.armed:
            return CommandResult(MavResult.ACCEPTED)
        if not (self.px4 or force) and self.mode is Mode.LAND:
            # AP_Arming_Copter::arm_checks: "%s mode not armable" unless flightmode->allows_arming (ModeLand's
            # false): a vehicle a LAND put down stays in it, and is not armed until another mode is asked
            return CommandResult(MavResult.FAILED, "Arm: LAND mode not armable")
        reason = None if force else self.prearm_failure(now)
        if reason is not None:
            prefix = "Arming denied: " if self.px4 else "PreArm: "
            # PX4's Commander answers a refused arming (arming_res == TRANSITION_DENIED) TEMPORARILY_REJECTED
            result = MavResult.TEMPORARILY_REJECTED if self.px4 else MavResult.FAILED
            return CommandResult(result, prefix + reason)
        self.armed = True
        self._armed_at, self._flown_since_arm = now, False
        self.loops.reset()
        if self._last_estimate is not None:
            self._set_hold(self._last_estimate)
        self._say(6, "Armed")
        return CommandResult(MavResult.ACCEPTED)

    def prearm_failure(self, now: float) -> str | None:
        """Why arming would be refused now (None: armable); also feeds SYS_STATUS's PREARM_CHECK bit."""
        c = self.config
        if not self.px4 and now < c.imu_warmup_s:
            return f"waiting for IMU warm-up ({c.imu_warmup_s - now:.0f} s)"
        if not self.landed:
            return "not landed"
        if self.failsafe:
            return "in failsafe"
        est = self._last_estimate
        if est is not None:
            roll, pitch, _ = euler_from_quat(est.q_nb)
            if max(abs(roll), abs(pitch)) > math.radians(c.arm_tilt_max_deg):
                return "vehicle not level"
        if self.px4 and self.mode is Mode.OFFBOARD and not self.offboard_stream_ok(now):
            return "no offboard setpoint stream"
        if self.px4 and self.mode is Mode.LAND:  # mode_req_prevent_arming (ModeUtil/mode_requirements.cpp)
            return "Mode not suitable for arming"  # ModeChecks::checkArmingRequirement (modeCheck.cpp)
        return None

    def _disarm(self, force: bool) -> CommandResult:
        if not self.armed:
            return CommandResult(MavResult.ACCEPTED)
        if not self.landed and not force:  # PX4: TEMPORARILY_REJECTED, as a refused arming (Commander.cpp)
            result = MavResult.TEMPORARILY_REJECTED if self.px4 else MavResult.DENIED
            return CommandResult(result, "Disarming denied: not landed")
        self.armed = False
        self.failsafe = False
        self._say(6, "Disarmed")
        return CommandResult(MavResult.ACCEPTED)

    def _enter(self, mode: Mode, now: float) -> None:
        if mode is self.mode:
            return
        if self._last_estimate is not None and mode in (Mode.HOLD, Mode.POSCTL, Mode.LAND, Mode.ALT_HOLD,
                                                        Mode.GUIDED):
            self._set_hold(self._last_estimate)  # ArduCopter's GUIDED: velaccel_control_start, stop and hold
        if self.flies_setpoints:
            q_sp, thrust_norm = self.attitude_target
            roll, pitch, _ = euler_from_quat(q_sp)
            self.loops.reset_velocity(thrust_norm * self.vehicle.max_thrust_n, math.cos(roll) * math.cos(pitch))
        if mode is Mode.OFFBOARD and not self.px4:
            self._angle_control_start(now)
        elif mode is Mode.OFFBOARD:  # PX4: the last attitude setpoint published (by HOLD's loop), until a new one
            sp = self.setpoint
            sp.q_nb, sp.thrust = self.attitude_target
            sp.rates_frd_rad_s, sp.rates_only = (0.0, 0.0, 0.0), False
            self.published_at = None
        self.mode, self._guided_angle = mode, False
        self._say(6, f"Mode {mode.value}")

    def _angle_control_start(self, now: float) -> None:
        """ArduCopter's ``ModeGuided::angle_control_start`` (ArduCopter/mode_guided.cpp), all that
        ``ModeGuidedNoGPS::init`` does: the attitude target level at the attitude controller's heading (the
        vehicle's own while disarmed, where ArduCopter relaxes its targets to the attitude), body rates zero, the
        climb rate 0 and ``update_time_ms`` now (GUID_TIMEOUT counts from the entry). ``use_thrust`` is not reset:
        a vehicle that flew raw thrust before keeps its last thrust, level, until a setpoint comes."""
        q_ref = self.attitude_target[0] if self.armed or self._last_estimate is None else self._last_estimate.q_nb
        old = self.setpoint
        self.setpoint = _Setpoint(q_nb=quat_from_euler(0.0, 0.0, euler_from_quat(q_ref)[2]), thrust=old.thrust,
                                  times=[now],
                                  climb_hold=not self._guided_use_thrust)

    def _set_hold(self, est: Estimate) -> None:
        self._hold = est.position_ned_m
        self._hold_yaw = euler_from_quat(est.q_nb)[2]

    def set_param(self, name: str, value: float) -> str | None:
        """PARAM_SET against the declared table (:data:`PARAMETERS`): None when stored, else why not."""
        spec = PARAMETERS["px4" if self.px4 else "ardupilot"].get(name)
        if spec is None:
            return f"unknown parameter {name!r}"
        lo, hi, integer = spec
        if not math.isfinite(value) or not lo <= value <= hi:
            return f"{name} must be within [{lo:g}, {hi:g}], got {value!r}"
        if integer and value != int(value):
            return f"{name} is an integer, got {value!r}"
        self.params[name] = float(value)
        return None

    @property
    def land_speed_m_s(self) -> float:
        """LAND's descent speed, m/s (MPC_LAND_SPEED, or ArduCopter's LAND_SPEED in cm/s)."""
        return self.params["MPC_LAND_SPEED"] if self.px4 else self.params["LAND_SPEED"] / 100.0

    @property
    def offboard_loss_timeout_s(self) -> float:
        return self.params.get("COM_OF_LOSS_T", self.config.offboard_loss_timeout_s)

    def _climb_rate_demand_m_s(self, thrust: float) -> float:
        """ArduCopter's climb rate for a GUIDED_NOGPS thrust in [0, 1] without GUID_OPTIONS bit 3, m/s up
        (GCS_MAVLINK_Copter::handle_message_set_attitude_target): 0 at 0.5; above it up to WPNAV_SPEED_UP at 1,
        below it down to WPNAV_SPEED_DN at 0 (both cm/s, as PARAM_SET stores them)."""
        if thrust >= 0.5:
            return (thrust - 0.5) * 2.0 * self.params["WPNAV_SPEED_UP"] / 100.0
        return (thrust - 0.5) * 2.0 * self.params["WPNAV_SPEED_DN"] / 100.0

    @property
    def guided_timeout_s(self) -> float:
        """ArduCopter's GUID_TIMEOUT, s (:meth:`_guided_timeout`)."""
        return self.params.get("GUID_TIMEOUT", self.config.guided_timeout_s)

    @property
    def thrust_is_throttle(self) -> bool:
        """ArduCopter's GUID_OPTIONS bit 3: a setpoint's thrust is raw throttle, not a climb-rate demand."""
        return bool(int(self.params.get("GUID_OPTIONS", 0)) & 8)

    @property
    def takeoff_altitude_m(self) -> float:
        return self.params.get("MIS_TAKEOFF_ALT", self.config.takeoff_altitude_m)

    # -- the loop ---------------------------------------------------------------------------------

    def step(self, now: float, dt: float, est: Estimate) -> tuple[float, tuple[float, float, float]]:
        """One control step: returns collective thrust (N) and FRD torques (N·m); (0, 0) when disarmed."""
        self._last_estimate = est
        self._update_landed(now, est)
        self._failsafes(now)
        if not self.armed:
            self.throttle_in = 0.0
            return 0.0, (0.0, 0.0, 0.0)
        q_sp, thrust_norm, rates_ff = self._attitude_thrust_setpoint(now, dt, est)
        self.throttle_in = thrust_norm
        # a rates-only setpoint has no attitude: the target is where the rates have turned the vehicle (ArduCopter
        # integrates its attitude target by them; PX4 publishes no attitude setpoint at all)
        q_target = est.q_nb if q_sp is None else q_sp
        if not self.px4:  # ArduCopter's arming delay, then the spool-up ramp
            since = now - self._armed_at - self.config.arming_delay_s
            if since < 0.0:
                self.attitude_target, self.throttle_in = (q_target, 0.0), 0.0
                return 0.0, (0.0, 0.0, 0.0)  # armed: the mixer keeps the rotors at idle
            spool = self.config.spool_time_s
            if since < spool:
                thrust_norm *= since / spool
                self.throttle_in = 0.0
        self.attitude_target = (q_target, thrust_norm)
        self.target_rates_frd_rad_s = (rates_ff[0], rates_ff[1], rates_ff[2])
        return thrust_norm * self.vehicle.max_thrust_n, self.loops.attitude(est, q_sp, rates_ff, dt, self.landed)

    def _update_landed(self, now: float, est: Estimate) -> None:
        """The land detector. PX4 personality: at the ground and still for 0.3 s. ArduCopter's is stricter
        (``land_detector.cpp``: motors at their lower limit, no acceleration, a low descent rate, held for
        LAND_DETECTOR_TRIGGER_SEC = 1 s, ``ArduCopter/config.h``): here at the ground, still, level (tilt
        under 15°) and at a low throttle (under half the hover thrust), for 1 s, so a landing that swings is
        not taken for one."""
        alt = -est.position_ned_m[2]
        speed = math.sqrt(sum(v * v for v in est.velocity_ned_m_s))
        on_ground = alt <= 0.03 and speed < 0.15
        hold_s = 0.3
        if not self.px4:
            w, x, y, z = est.q_nb
            level = 1.0 - 2.0 * (x * x + y * y) > math.cos(math.radians(15.0))
            low_throttle = not self.armed or self.attitude_target[1] < 0.5 * self.hover_thrust
            on_ground = on_ground and level and low_throttle
            hold_s = ARDUCOPTER_LAND_DETECTOR_S
        if on_ground:
            if self._ground_since is None:
                self._ground_since = now
        else:
            self._ground_since = None
        was = self.landed
        self.landed = self._ground_since is not None and now - self._ground_since >= hold_s
        if self.landed and not was:
            self._touchdown_since = now
            self._say(6, "Landing detected")
        if not self.landed:
            self._touchdown_since = None
        if self.landed:
            self.landed_state = LandedState.ON_GROUND
        elif self.mode is Mode.LAND:
            self.landed_state = LandedState.LANDING
        elif self.mode is Mode.TAKEOFF:
            self.landed_state = LandedState.TAKEOFF
        else:
            self.landed_state = LandedState.IN_AIR
        if (self.armed and self.landed and self._touchdown_since is not None
                and self.mode in (Mode.LAND, Mode.HOLD, Mode.TAKEOFF, Mode.GUIDED)
                and now - self._touchdown_since >= self.config.disarm_after_land_s):
            self.armed = False
            self.failsafe = False
            self._say(6, "Disarmed after landing")
        if self.armed and not self.landed:
            self._flown_since_arm = True
        preflight = self.config.preflight_disarm_s
        if (self.armed and self.landed and not self._flown_since_arm and preflight > 0.0
                and now - self._armed_at >= preflight):
            # PX4 COM_DISARM_PRFLT / ArduCopter DISARM_DELAY: armed on the ground and never took off
            self.armed = False
            self._say(6, f"Disarmed: no takeoff within {preflight:.0f} s of arming")

    def _failsafes(self, now: float) -> None:
        # PX4 only: ArduCopter's GUIDED_NOGPS has no setpoint-loss failsafe (its GUID_TIMEOUT, in
        # _attitude_thrust_setpoint, levels the vehicle in the mode), and its GCS failsafe (FS_GCS_ENABLE) is off
        # by default and watches the ground station's HEARTBEAT, not the setpoints
        if self.px4 and self.mode is Mode.OFFBOARD and self.setpoint_age(now) > self.offboard_loss_timeout_s:
            self.failsafe = True
            action = Mode.LAND if self.config.offboard_loss_action == "land" and not self.landed else Mode.HOLD
            self._say(4, f"Failsafe: offboard setpoints lost, switching to {action.value}")
            self._enter(action, now)

    def _attitude_thrust_setpoint(self, now: float, dt: float, est: Estimate):
        mode = self.mode
        if self.flies_setpoints:
            sp = self.setpoint
            # a rates-only setpoint is held as the rate controller holds its last one, until a failsafe or timeout
            rates = sp.rates_frd_rad_s
            if not sp.rates_only:
                if self.setpoint_age(now) > FEEDFORWARD_STALE_S:  # the stream stopped: hold the attitude, no rates
                    rates = (0.0, 0.0, 0.0)
                elif self.px4:
                    # PX4 (src/modules/mavlink/mavlink_receiver.cpp, handle_message_set_attitude_target): with the
                    # attitude not ignored it publishes a vehicle_attitude_setpoint of q_d and thrust and, of the
                    # rates, only body_yaw_rate, as yaw_sp_move_rate (the yaw feed-forward); roll and pitch rates
                    # are dropped (a rates-only setpoint is its other branch). ArduCopter (GCS_Mavlink.cpp, the
                    # same handler) passes all three to mode_guided.set_angle(attitude_quat, ang_vel_body, ...),
                    # which its attitude controller takes as a feed-forward (input_quaternion): all three kept.
                    rates = (0.0, 0.0, rates[2])
            thrust = sp.thrust
            if not self.px4 and self.setpoint_age(now) > self.guided_timeout_s:
                return self._guided_timeout(est, dt)
            q_sp = None if sp.rates_only else sp.q_nb
            if not self.px4 and not self._guided_use_thrust:
                # ArduCopter GUIDED_NOGPS: thrust is a climb-rate demand, 0.5 = hold altitude (0 from the entry)
                if sp.climb_hold and self.landed:  # land_complete and no positive climb: the motors at idle
                    return sp.q_nb, 0.0, (0.0, 0.0, 0.0)
                climb = 0.0 if sp.climb_hold else self._climb_rate_demand_m_s(thrust)
                _, thrust = self.loops.velocity((0.0, 0.0, -climb), est, dt, vertical_only=True,
                                                q_sp=est.q_nb if q_sp is None else q_sp)
            return q_sp, thrust, rates
        if mode is Mode.TAKEOFF:
            alt = -est.position_ned_m[2]
            target = (self._hold[0], self._hold[1], -self._takeoff_altitude_m)
            if alt >= self._takeoff_altitude_m - 0.1:
                if self.px4:
                    self._enter(Mode.HOLD, now)  # AUTO.TAKEOFF, then AUTO.LOITER
                else:
                    self.mode = self._takeoff_in  # ArduCopter: its mode holds there (GUIDED's takeoff_run)
                self._hold = target
            vz = -min(self.config.takeoff_speed_m_s, max(0.2, 1.5 * (self._takeoff_altitude_m - alt)))
            vel = self.loops.position(target, est)
            q, thr = self.loops.velocity((vel[0], vel[1], vz), est, dt, yaw=self._hold_yaw)
            return q, thr, (0.0, 0.0, 0.0)
        if mode is Mode.LAND:
            vel = self.loops.position(self._hold, est)
            q, thr = self.loops.velocity((vel[0], vel[1], self.land_speed_m_s), est, dt, yaw=self._hold_yaw)
            if self.landed:
                thr = 0.0
            return q, thr, (0.0, 0.0, 0.0)
        if self.landed and self._hold[2] >= -0.05:  # sitting on the ground in a hold mode: idle
            return quat_from_euler(0.0, 0.0, self._hold_yaw), 0.0, (0.0, 0.0, 0.0)
        q, thr = self.loops.velocity(self.loops.position(self._hold, est), est, dt, yaw=self._hold_yaw)
        return q, thr, (0.0, 0.0, 0.0)

    def _guided_timeout(self, est: Estimate, dt: float):
        """ArduCopter's GUIDED_NOGPS with no setpoint for GUID_TIMEOUT: level, zero rates, climb rate 0, in the
        mode. ModeGuided::angle_control_run (ArduCopter/mode_guided.cpp): past ``get_timeout_ms()``
        (``MAX(GUID_TIMEOUT, 0.1) * 1000``) the attitude target is ``from_euler(0, 0, the target's yaw)``, the
        body rates zero and the climb rate 0, and a thrust setpoint (GUID_OPTIONS bit 3) gives way to the
        vertical velocity controller, initialised from where it is (``D_init_controller``) — no mode change,
        no failsafe: the vehicle hovers level, its horizontal drift unchecked (GUIDED_NOGPS holds no position),
        until a setpoint comes again or another mode is asked. On the ground (``land_complete``, climb 0 is not
        positive) the motors stay at idle."""
        _, _, yaw = euler_from_quat(self.attitude_target[0])
        level = quat_from_euler(0.0, 0.0, yaw)
        self.setpoint.rates_only = False  # the timeout's level attitude replaces a rates-only setpoint
        if self._guided_use_thrust:  # use_thrust = false: from raw thrust to the climb-rate loop, bumpless
            self._guided_use_thrust = False
            if not self.landed:
                q_last, thrust_last = self.attitude_target
                roll, pitch, _ = euler_from_quat(q_last)
                self.loops.reset_velocity(thrust_last * self.vehicle.max_thrust_n, math.cos(roll) * math.cos(pitch))
        if self.landed:
            return level, 0.0, (0.0, 0.0, 0.0)
        _, thrust = self.loops.velocity((0.0, 0.0, 0.0), est, dt, vertical_only=True, q_sp=level)
        return level, thrust, (0.0, 0.0, 0.0)

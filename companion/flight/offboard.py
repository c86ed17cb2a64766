"""The companion's offboard state machine: a pure core (time and a view of the vehicle in, a decision out).

    CONNECTING → PREFLIGHT (SET_MESSAGE_INTERVAL; fresh telemetry; ArduCopter: GUID_OPTIONS)
    → STREAMING (≥ stream_before_offboard_s) → OFFBOARD → ARMING → TAKEOFF
    → MISSION → LANDING (own descent to touchdown) → LAND_CONFIRM (vehicle LAND, disarm seen) → DONE

- It never fights the vehicle: once in OFFBOARD, if the vehicle reports another mode that the companion
  did not ask for (a failsafe, a pilot, another client) for :data:`MODE_CONFIRM_S`, it stops commanding and
  ends with :data:`EXIT_LEFT_OFFBOARD`; one HEARTBEAT that says so, corrupted or forged, ends nothing.
- No autopilot HEARTBEAT within ``connect_timeout_s``: :data:`EXIT_LINK_LOST` (an unreachable vehicle).
- HEARTBEAT older than ``heartbeat_timeout_s`` = link lost: reported; after ``link_lost_exit_s`` more
  it ends with :data:`EXIT_LINK_LOST`, in flight with a LAND asked blind on the way out (the uplink may still
  carry it). The same LAND goes out after a disarm reported in flight. Neither may be left to the vehicle:
  PX4 leaves OFFBOARD for its LAND once the setpoints stop (COM_OF_LOSS_T), but ArduCopter in GUIDED_NOGPS
  only levels and holds its altitude after GUID_TIMEOUT, in the mode, for as long as the battery lasts
  (ModeGuided::angle_control_run; :mod:`sitl.autopilot.modes`).
- Telemetry (the position or the attitude) older than ``stale_telemetry_s`` in flight: hold level at the
  hover thrust estimate for at most ``stale_hold_s``, then ask the vehicle to LAND. Every such hold (a
  lost link, stale or implausible telemetry, a LAND not yet taken) is at no thrust where the last altitude
  is on the ground: never a lift-off blind.
- ``sensor_failure_run`` positions in a row rejected as impossible (a jump, a value no quadrotor has): a
  failed sensor or a lying link. No hold on it: ask the vehicle to LAND at once, on its own estimator.
- Offboard refused (DENIED, TEMPORARILY_REJECTED) or no ACK: retry with backoff, bounded; arming
  refused: retry every ``arm_retry_period_s`` up to ``arm_max_wait_s`` (ArduCopter refuses for ~20 s
  after boot), then :data:`EXIT_COMMAND_FAILED`.
- An interrupt (Ctrl-C) lands first when flying, then ends with :data:`EXIT_INTERRUPTED`.
- Handed to the vehicle's LAND in the air (an abort): until the LAND is accepted the stream holds level at
  the hover thrust estimate (a lost or refused command is retried, bounded); zero thrust only on the ground.
- A touchdown in the middle of the mission (it could not hold altitude) is not a success: LAND, wait
  for the disarm, end with :data:`EXIT_MISSION_FAILED`.
- A disarm counts once reported for :data:`DISARM_CONFIRM_S`, on the ground too (one forged HEARTBEAT there
  ended the flight exit 0, the vehicle armed). While it flies the vehicle (TAKEOFF, MISSION, LANDING) it
  ends the flight :data:`EXIT_MISSION_FAILED`, but in its landing within :data:`NEAR_GROUND_M` of the
  ground (its land detector came first: then it is the landing's end); a disarm reported that high up after
  a hand-over to LAND is one in the air too, never "landed and disarmed".
- A LAND acknowledged ACCEPTED is taken once a HEARTBEAT shows the vehicle out of OFFBOARD; one that still says
  OFFBOARD ``heartbeat_timeout_s`` after the ACK has not taken it: the hold streams again and the LAND is
  asked again.
- The wait for the disarm after a hand-over (``land_confirm_timeout_s``) begins once a LAND at 0.3 m/s
  (:data:`LAND_DESCENT_FLOOR_M_S`) would have come down from where it began: a LAND from altitude is
  waited for, a vehicle that does not come down is :data:`EXIT_COMMAND_FAILED` ("did not land").

Exit codes: 0 mission complete, landed, disarmed; 2 refused before arming (bad config, mission,
vehicle); 3 the vehicle left OFFBOARD; 4 link lost; 5 a command failed (OFFBOARD, arming); 6 mission
failed (unexpected touchdown, impact, a disarm in flight, another source's setpoints flown
(:mod:`companion.flight.echo`), stale or implausible telemetry handed to LAND); 7 the in-flight
envelope was left (geofence, ceiling, speed, tilt, or the position loop limit-cycling on its slowest
bandwidths) and the vehicle's LAND took over; 130 interrupted (after landing
when it was flying).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from mavlink_bridge.common.schema import param

__all__ = ["Phase", "OffboardConfig", "VehicleView", "Decision", "OffboardMachine", "EXIT_OK", "EXIT_CONFIG",
           "EXIT_LEFT_OFFBOARD", "EXIT_LINK_LOST", "EXIT_COMMAND_FAILED", "EXIT_MISSION_FAILED",
           "EXIT_ENVELOPE", "EXIT_INTERRUPTED", "LAND_DESCENT_FLOOR_M_S", "NEAR_GROUND_M",
           "DISARM_CONFIRM_S", "MODE_CONFIRM_S", "FLOWN"]

EXIT_OK = 0
EXIT_CONFIG = 2
EXIT_LEFT_OFFBOARD = 3
EXIT_LINK_LOST = 4
EXIT_COMMAND_FAILED = 5
EXIT_MISSION_FAILED = 6
EXIT_ENVELOPE = 7
EXIT_INTERRUPTED = 130

LAND_DESCENT_FLOOR_M_S = 0.3
"""The slowest LAND descent an autopilot allows, m/s: ArduCopter's LAND_SPD_MS ranges 0.3–2 m/s
(ArduCopter/mode_land.cpp), PX4's MPC_LAND_SPEED from 0.6 and its MPC_LAND_CRWL, 0.3 by default, below
MPC_LAND_ALT3 over a distance sensor (src/modules/mc_pos_control/multicopter_takeoff_land_params.c). The
wait for a disarm after a hand-over adds the time a LAND from its altitude takes at this speed."""


NEAR_GROUND_M = 1.0
"""How far above the start (m, the altitude the telemetry gives) the vehicle may be when it says it is on the
ground or has disarmed there. PX4's own land detector enters ground contact only below 1 m when it knows
the distance to the ground (``DIST_FROM_GROUND_THRESHOLD``, src/modules/land_detector/
MulticopterLandDetector.h), and its documentation warns that a wrong hover thrust gives ground contact
or maybe-landed "while still in air", descending (docs/en/advanced_config/land_detector.md). Higher up, a
landed state (EXTENDED_SYS_STATE ON_GROUND) is not believed (:class:`~companion.flight.view.VehicleTelemetry`:
a detector's false positive, a corrupted or forged frame; believed, it cut the thrust in the air while the
LAND it asked for was pending), and a disarm is a disarm in the air: never a landing."""


DISARM_CONFIRM_S = 1.5
"""A disarm counts once its HEARTBEATs (1 Hz from PX4 and ArduCopter) have said so for this long, s: two in a
row, so that one corrupted or forged HEARTBEAT neither ends a healthy flight nor, on the ground, makes a
vehicle still armed a success."""


MODE_CONFIRM_S = 1.5
"""The vehicle out of OFFBOARD while it is flown counts once its HEARTBEATs have said so for this long, s (two
in a row, as :data:`DISARM_CONFIRM_S`): one forged HEARTBEAT of another mode ended the flight (exit 3), the
companion's stream stopped, and the vehicle, still in OFFBOARD, fell to its offboard-loss failsafe. The
setpoints streamed meanwhile into a mode that really changed are flown by no one: PX4 publishes
SET_ATTITUDE_TARGET's attitude only while its nav_state is OFFBOARD (MavlinkReceiver::
handle_message_set_attitude_target), and ArduCopter drops it outside its guided modes (GCS_MAVLINK_Copter,
ArduCopter/GCS_Mavlink.cpp)."""


class Phase(Enum):
    CONNECTING = "connecting"
    PREFLIGHT = "preflight"
    STREAMING = "streaming"
    OFFBOARD = "offboard"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    LANDING = "landing"
    LAND_CONFIRM = "land-confirm"
    DONE = "done"


FLOWN = frozenset({Phase.TAKEOFF, Phase.MISSION, Phase.LANDING})
"""The phases in which the companion flies the vehicle (its own setpoints, from the take-off to its landing)."""


@dataclass(frozen=True, slots=True)
class OffboardConfig:
    """Timing of the offboard protocol, as the companion runs it."""

    connect_timeout_s: float = param(30.0, max=600, unit="s", gt=0.0, doc="no autopilot HEARTBEAT by then: give up")
    stream_before_offboard_s: float = param(1.0, max=60, unit="s", min=0.0)
    heartbeat_timeout_s: float = param(3.0, max=60, unit="s", gt=0.0)
    link_lost_exit_s: float = param(5.0, max=600, unit="s", min=0.0)
    telemetry_fresh_s: float = param(0.5, max=10, unit="s", gt=0.0, doc="preflight needs telemetry younger than this")
    stale_telemetry_s: float = param(0.3, max=10, unit="s", gt=0.0)
    stale_hold_s: float = param(2.0, max=60, unit="s", min=0.0)
    sensor_failure_run: int = param(5, min=1, max=1000, doc="positions rejected in a row that make a failed "
                                    "sensor (5 = 50 ms at 100 Hz): handed to the vehicle's LAND at once")
    offboard_attempts: int = param(5, min=1, max=100)
    offboard_backoff_s: float = param(1.0, max=60, unit="s", min=0.0)
    arm_retry_period_s: float = param(1.0, max=60, unit="s", gt=0.0)
    arm_max_wait_s: float = param(30.0, max=600, unit="s", gt=0.0)
    touchdown_altitude_m: float = param(0.1, max=10, unit="m", gt=0.0)
    land_confirm_timeout_s: float = param(20.0, max=600, unit="s", gt=0.0, doc="the wait for the disarm once "
                                          "handed to the vehicle's LAND, after its descent at 0.3 m/s")


@dataclass(frozen=True, slots=True)
class VehicleView:
    """What the shell knows of the vehicle at a tick (ages in the shell's clock, s)."""

    heartbeat_age_s: float
    telemetry_age_s: float  # of the newest accepted position
    armed: bool
    offboard: bool
    landed: bool
    altitude_m: float
    mission_phase: str  # the mission reference's phase at the current flight time
    implausible_run: int = 0  # positions rejected in a row as impossible
    attitude_age_s: float = 0.0  # of the newest accepted attitude

    @property
    def state_age_s(self) -> float:
        """The age of the older half of what the controller flies on, the position and the attitude, s: an
        attitude stream that stops, or whose every frame is rejected, goes stale as a position stream does
        (it was flown on, frozen, to the end of the mission)."""
        return max(self.telemetry_age_s, self.attitude_age_s)


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do now: stream setpoints?, with which control, which command to send, whether to end."""

    stream: bool
    control: str  # "idle" (level, zero thrust), "fly" (controller on the mission), "hold_level"
    command: str | None = None  # "intervals", "params", "offboard", "arm", "land"
    exit_code: int | None = None
    message: str | None = None


@dataclass
class _Counters:
    offboard_requests: int = 0
    arm_requests: int = 0
    stale_events: int = 0
    mode_changes: int = 0
    link_losses: int = 0
    land_not_taken: int = 0  # a LAND ACCEPTED whose HEARTBEATs went on saying OFFBOARD (asked again)
    phase_times: dict = field(default_factory=dict)


class OffboardMachine:
    """The state machine (module docstring). ``needs_params``: the ArduCopter profile sets GUID_OPTIONS first."""

    def __init__(self, config: OffboardConfig, needs_params: bool = False) -> None:
        self.c = config
        self.needs_params = needs_params
        self.phase = Phase.CONNECTING
        self.since = 0.0
        self.counters = _Counters()
        self._pending: str | None = None  # a command in flight (the shell answers with on_result)
        self._next_try = 0.0
        self._first_arm_try: float | None = None
        self._stale_since: float | None = None
        self._link_lost_since: float | None = None
        self._interrupted = False
        self._land_requested = False
        self._land_accepted_at: float | None = None  # the LAND's ACCEPTED, until a HEARTBEAT shows it taken
        self._aborted = False  # handed to the vehicle's LAND in flight (abort), not after a touchdown
        self._confirm_altitude_m = 0.0
        self._intervals_done = False
        self._interval_tries = 0
        self._refusal: str | None = None
        self._offboard_seen = False  # a HEARTBEAT has shown OFFBOARD since we asked for it
        self._left_since: float | None = None  # flown, and its HEARTBEATs show another mode: since when (s)
        self._failure: str | None = None  # why the flight failed although the vehicle is safe
        self._failure_code = EXIT_MISSION_FAILED
        self._connect_since: float | None = None
        self._disarmed_since: float | None = None  # the HEARTBEATs say disarmed while it is flown, since
        self.exit_code: int | None = None

    def _go(self, now: float, phase: Phase) -> None:
        self.phase, self.since = phase, now
        self._confirm_altitude_m = 0.0  # the highest altitude seen in LAND_CONFIRM (where the LAND began)
        self.counters.phase_times[phase.value] = now

    def abort(self, now: float, reason: str, code: int = EXIT_MISSION_FAILED) -> bool:
        """Hand the vehicle to its own LAND now (an envelope breach, a failed sensor): the flight then ends
        with ``code`` once it has landed and disarmed. Only while flying; the first reason is kept. Not while
        the vehicle's HEARTBEATs say it has left OFFBOARD and :data:`MODE_CONFIRM_S` is not over: a LAND
        commanded into a pilot's or a failsafe's mode fights it; confirmed, the flight ends exit 3, and back
        in OFFBOARD (one HEARTBEAT that lied) the watch that asked asks again. True when taken."""
        if self.phase not in FLOWN or self._left_since is not None:
            return False
        if self._failure is None:
            self._failure, self._failure_code = reason, code
        self._go(now, Phase.LAND_CONFIRM)
        self._aborted = True
        self._land_requested = False
        self._pending = None  # the land command goes out at the next tick
        self._next_try = now
        return True

    def refuse(self, reason: str) -> None:
        """Refuse to fly (a link too slow for the loop, seen before take-off): the next update ends the flight
        with EXIT_CONFIG before it starts; once flying, use :meth:`abort`."""
        if self._refusal is None:
            self._refusal = reason

    def interrupt(self) -> None:
        """Ctrl-C / SIGTERM: land if flying, then end with EXIT_INTERRUPTED."""
        self._interrupted = True

    def on_result(self, now: float, command: str, accepted: bool) -> None:
        """The outcome of the command the last decision asked for (ACK ACCEPTED or not / no ACK)."""
        self._pending = None
        if command == "intervals":
            self._intervals_done = accepted
            if not accepted:
                self._interval_tries += 1
                self._next_try = now + self.c.offboard_backoff_s
        elif command == "params":
            if accepted:
                self._go(now, Phase.STREAMING)
            else:
                self._next_try = now + self.c.offboard_backoff_s
        elif command == "offboard":
            if accepted:
                self._go(now, Phase.ARMING)
            else:
                self._next_try = now + self.c.offboard_backoff_s * min(4, self.counters.offboard_requests)
        elif command == "arm":
            # accepted or not, wait a retry period: TAKEOFF starts once a HEARTBEAT (1 Hz) shows it armed
            self._next_try = now + self.c.arm_retry_period_s
        elif command == "land":
            self._land_requested = accepted
            self._land_accepted_at = now if accepted else None
            if not accepted:
                self._next_try = now + 1.0

    def _end(self, now: float, code: int, message: str, land: bool = False) -> Decision:
        """The end; ``land``: with the LAND asked on the way out (:data:`Decision.command`), for a vehicle that may
        still fly in the companion's mode and whose autopilot need not land it (module docstring)."""
        self.exit_code = code
        self._go(now, Phase.DONE)
        return Decision(False, "idle", command="land" if land else None, exit_code=code, message=message)

    def update(self, now: float, v: VehicleView) -> Decision:
        """One tick at ``now`` (the shell's monotonic clock, s)."""
        c, ph = self.c, self.phase
        if ph is Phase.DONE:
            return Decision(False, "idle", exit_code=self.exit_code)
        if self._refusal is not None and ph in (Phase.CONNECTING, Phase.PREFLIGHT, Phase.STREAMING, Phase.OFFBOARD,
                                                Phase.ARMING):
            return self._end(now, EXIT_CONFIG, self._refusal)
        flying = ph in FLOWN or ph is Phase.LAND_CONFIRM
        # -- link ----------------------------------------------------------------------------------
        if ph is not Phase.CONNECTING and v.heartbeat_age_s > c.heartbeat_timeout_s:
            if self._link_lost_since is None:
                self._link_lost_since = now
                self.counters.link_losses += 1
            if now - self._link_lost_since > c.link_lost_exit_s:
                return self._end(now, 4, f"link lost: no HEARTBEAT for {v.heartbeat_age_s:.1f} s", land=flying)
            return Decision(flying, self._hold(v) if flying else "idle", message="link lost: waiting")
        self._link_lost_since = None
        # -- interrupt -----------------------------------------------------------------------------
        if self._interrupted:
            if not v.armed and ph not in (Phase.LAND_CONFIRM,):
                return self._end(now, EXIT_INTERRUPTED, "interrupted (vehicle disarmed)")
            if ph in (Phase.TAKEOFF, Phase.MISSION):
                self._go(now, Phase.LANDING)
                return Decision(True, "fly", message="interrupted: landing")
        # -- the vehicle left offboard on its own ---------------------------------------------------
        if ph in (Phase.ARMING, Phase.TAKEOFF, Phase.MISSION, Phase.LANDING) and v.offboard:
            self._offboard_seen = True
        if ph in FLOWN and self._offboard_seen and not v.offboard:
            if self._left_since is None:
                self._left_since = now
            if now - self._left_since >= MODE_CONFIRM_S:
                self.counters.mode_changes += 1
                return self._end(now, EXIT_LEFT_OFFBOARD, "the vehicle left OFFBOARD: stopped commanding")
        else:
            self._left_since = None
        # -- the vehicle disarmed while it was flown ------------------------------------------------
        if flying and not v.armed:
            if self._disarmed_since is None:
                self._disarmed_since = now
        else:
            self._disarmed_since = None
        if ph in FLOWN and self._disarmed_since is not None:
            if ph is Phase.LANDING and v.altitude_m < NEAR_GROUND_M:
                ph = Phase.LAND_CONFIRM  # down, and disarmed by its land detector before its landed state came
                self._go(now, ph)
            elif now - self._disarmed_since >= DISARM_CONFIRM_S:
                self._failure = self._failure or f"the vehicle disarmed in flight, {v.altitude_m:.1f} m up"
                return self._end(now, EXIT_MISSION_FAILED, self._failure, land=True)  # its HEARTBEAT may lie
        # -- a failed position sensor (or a link that lies): no hold on it ---------------------------
        if flying and ph is not Phase.LAND_CONFIRM and v.implausible_run >= c.sensor_failure_run:
            if not self.abort(now, f"position telemetry implausible ({v.implausible_run} in a row: a failed sensor "
                              f"or a lying link): handed to the vehicle's LAND", EXIT_MISSION_FAILED):
                return Decision(True, self._hold(v))  # it is leaving OFFBOARD: its new mode decides (abort)
            self.counters.stale_events += 1
            return self._command(now, "land", True, self._hold(v), "position telemetry implausible: asking the "
                                 "vehicle to land")
        # -- stale telemetry -----------------------------------------------------------------------
        if flying and ph is not Phase.LAND_CONFIRM and v.state_age_s > c.stale_telemetry_s:
            if self._stale_since is None:
                self._stale_since = now
                self.counters.stale_events += 1
            if now - self._stale_since > c.stale_hold_s and self._left_since is None:  # no LAND into a new mode
                self._go(now, Phase.LAND_CONFIRM)
                self._aborted = True
                self._failure = self._failure or "telemetry stale (lost or implausible): handed to the vehicle's LAND"
                return self._command(now, "land", True, self._hold(v), "telemetry stale: asking the vehicle to land")
            return Decision(True, self._hold(v), message="telemetry stale: holding level")
        self._stale_since = None
        # -- the sequence --------------------------------------------------------------------------
        if ph is Phase.CONNECTING:
            if v.heartbeat_age_s <= c.heartbeat_timeout_s:
                self._go(now, Phase.PREFLIGHT)
            elif self._connect_since is None:
                self._connect_since = now
            elif now - self._connect_since > c.connect_timeout_s:
                return self._end(
                    now, EXIT_LINK_LOST, f"no HEARTBEAT from an autopilot within {c.connect_timeout_s:.0f} s"
                )
            return Decision(False, "idle")
        if ph is Phase.PREFLIGHT:
            if not self._intervals_done and self._interval_tries >= c.offboard_attempts:
                if v.state_age_s > c.telemetry_fresh_s:  # bounded: never retried forever
                    return self._end(now, EXIT_COMMAND_FAILED, "the vehicle did not accept the telemetry rates "
                                     "(SET_MESSAGE_INTERVAL) and sends no fresh telemetry")
                self._intervals_done = True  # it streams on its own rates: fly on them, and say so
                return Decision(True, "idle", message="the vehicle did not accept the telemetry rates "
                                "(SET_MESSAGE_INTERVAL): flying on the rates it sends")
            if not self._intervals_done:  # the telemetry it needs, at the rate it needs
                return self._command(now, "intervals", True, "idle")
            if v.state_age_s <= c.telemetry_fresh_s:  # a position and an attitude, both fresh
                if self.needs_params:
                    return self._command(now, "params", True, "idle")
                self._go(now, Phase.STREAMING)
            elif now - self.since > c.connect_timeout_s:  # its rates accepted, and still not both: bounded
                what = "position" if v.telemetry_age_s > c.telemetry_fresh_s else "attitude"
                return self._end(now, EXIT_LINK_LOST, f"no fresh {what} from the vehicle within "
                                 f"{c.connect_timeout_s:.0f} s of asking for it")
            return Decision(True, "idle")
        if ph is Phase.STREAMING:
            if now - self.since >= c.stream_before_offboard_s:
                self._go(now, Phase.OFFBOARD)
            return Decision(True, "idle")
        if ph is Phase.OFFBOARD:
            if v.offboard:
                self._go(now, Phase.ARMING)
                return Decision(True, "idle")
            out_of_tries = self.counters.offboard_requests >= c.offboard_attempts
            if out_of_tries and self._pending is None and now >= self._next_try:
                return self._end(now, EXIT_COMMAND_FAILED, "the vehicle refused OFFBOARD")
            return self._command(now, "offboard", True, "idle")
        if ph is Phase.ARMING:
            if v.armed and self._offboard_seen:
                self._go(now, Phase.TAKEOFF)
                return Decision(True, "fly")
            if v.armed:  # armed, waiting for a HEARTBEAT to confirm OFFBOARD
                if now - self.since > c.heartbeat_timeout_s:
                    return self._end(now, EXIT_LEFT_OFFBOARD, "armed but the vehicle never reported OFFBOARD")
                return Decision(True, "idle")
            if self._first_arm_try is None:
                self._first_arm_try = now
            if now - self._first_arm_try > c.arm_max_wait_s and self._pending is None:
                return self._end(now, EXIT_COMMAND_FAILED, f"arming refused for {c.arm_max_wait_s:.0f} s")
            return self._command(now, "arm", True, "idle")
        if ph is Phase.TAKEOFF:
            if v.mission_phase != "takeoff":
                self._go(now, Phase.MISSION)
            return Decision(True, "fly")
        if ph is Phase.MISSION:
            if v.landed:  # on the ground in the middle of the mission: it could not hold altitude
                self._failure = "unexpected touchdown during the mission"
                self._go(now, Phase.LAND_CONFIRM)
                return self._command(now, "land", False, "idle", self._failure)
            if v.mission_phase in ("landing", "landed"):
                self._go(now, Phase.LANDING)
            return Decision(True, "fly")
        if ph is Phase.LANDING:
            if v.landed or (v.mission_phase == "landed" and v.altitude_m < c.touchdown_altitude_m):
                self._go(now, Phase.LAND_CONFIRM)
                return self._command(now, "land", True, "idle")
            return Decision(True, "fly")
        # LAND_CONFIRM: the vehicle's LAND mode finishes and disarms
        if self._disarmed_since is not None:
            if now - self._disarmed_since < DISARM_CONFIRM_S:
                # a disarm counts once two HEARTBEATs have said so, here too: one that lies, on the ground,
                # ended the flight "landed and disarmed", exit 0, with the vehicle armed. And what a vehicle
                # disarmed above the ground comes down to is watched meanwhile (the shell judges an impact
                # from the telemetry, once the descent has stopped): ended at once, a disarm at 0.5 m, a fall
                # at 3 m/s the telemetry was never read for, was "landed and disarmed", exit 0. Not the landed
                # state: PX4's land detector reports a disarmed vehicle landed wherever it is
                # (MulticopterLandDetector::_get_landed_state, src/modules/land_detector/)
                return Decision(False, "idle")
            code = self._failure_code if self._failure is not None else (
                EXIT_INTERRUPTED if self._interrupted else EXIT_OK)
            outcome = "landed and disarmed"
            if v.altitude_m >= NEAR_GROUND_M:
                if v.telemetry_age_s <= c.stale_telemetry_s:  # it is up there: a disarm in the air
                    code, outcome = EXIT_MISSION_FAILED, f"the vehicle disarmed {v.altitude_m:.1f} m up, in the air"
                else:  # where it disarmed is not known, and never a success
                    code = code if code != EXIT_OK else EXIT_MISSION_FAILED
                    outcome = f"disarmed; its last position, {v.telemetry_age_s:.1f} s old, {v.altitude_m:.1f} m up"
            return self._end(now, code, f"{self._failure}; {outcome}" if self._failure is not None else outcome)
        # the LAND's time to come down from where it was handed over, at the slowest descent an autopilot
        # allows, before the wait for the disarm: a LAND from 25 m takes 36 s at PX4's default 0.7 m/s
        self._confirm_altitude_m = max(self._confirm_altitude_m, v.altitude_m)
        descent_s = max(0.0, self._confirm_altitude_m - c.touchdown_altitude_m) / LAND_DESCENT_FLOOR_M_S
        if now - self.since > c.land_confirm_timeout_s + descent_s:
            if v.telemetry_age_s > c.stale_telemetry_s:  # where it is is not known: say what is
                return self._end(now, EXIT_COMMAND_FAILED, f"the vehicle did not disarm {now - self.since:.0f} s "
                                 f"after it was handed to its LAND; its last position, {v.telemetry_age_s:.1f} s "
                                 f"old, {v.altitude_m:.1f} m up")
            if not v.landed and v.altitude_m >= c.touchdown_altitude_m:
                return self._end(now, EXIT_COMMAND_FAILED, f"the vehicle did not land: {v.altitude_m:.1f} m up "
                                 f"{now - self.since:.0f} s after it was handed to its LAND")
            return self._end(now, EXIT_COMMAND_FAILED, "the vehicle did not disarm after landing")
        again = None
        if self._land_accepted_at is not None:
            if not v.offboard:
                self._land_accepted_at = None  # taken: its HEARTBEAT shows another mode
            elif now - self._land_accepted_at > c.heartbeat_timeout_s:
                # ACCEPTED, and its HEARTBEATs still say OFFBOARD: a LAND not taken (an ACK that lies, or a
                # mode switched back): it is flown again, and asked again
                self._land_requested, self._land_accepted_at = False, None
                self.counters.land_not_taken += 1
                again = "the vehicle accepted its LAND but still reports OFFBOARD: asking again"
        if not self._land_requested:
            # until the vehicle has taken the LAND it flies what it is sent: after an abort in the air (the
            # command lost, refused or not yet answered) level at the hover thrust, never zero thrust
            return self._command(now, "land", True, self._hold(v) if self._aborted else "idle", again)
        return Decision(False, "idle")

    def _hold(self, v: VehicleView) -> str:
        """What to hold while the companion cannot fly (a lost link, stale or implausible telemetry, a LAND not
        yet taken): level at the hover thrust estimate in the air, no thrust on the ground (before lift-off,
        after a touchdown), where the hover thrust could lift the vehicle off blind. The altitude, the last
        accepted, says where it is: the landed state lags by its stream's period (a vehicle that leaves the
        fence at take-off is still "on the ground" for up to 0.5 s)."""
        return "hold_level" if v.altitude_m >= self.c.touchdown_altitude_m else "idle"

    def _command(self, now: float, name: str, stream: bool, control: str, message: str | None = None) -> Decision:
        if self._pending is not None or now < self._next_try:
            return Decision(stream, control, message=message)
        self._pending = name
        if name == "offboard":
            self.counters.offboard_requests += 1
        elif name == "arm":
            self.counters.arm_requests += 1
        return Decision(stream, control, command=name, message=message)

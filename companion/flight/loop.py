"""The companion's flight loop, one :meth:`FlightLoop.tick` at a time, on an injected clock.

Each tick takes the messages that arrived since the last one and

1. updates the :class:`~companion.flight.view.VehicleTelemetry` (only the locked vehicle's messages
   count) and the :class:`~mavlink_bridge.mavlink.commands.CommandTracker` (ACKs, retries);
2. paces itself: in real time every ``1/loop_rate_hz`` on its clock; in lockstep on each new
   LOCAL_POSITION_NED (the vehicle's time drives the loop and dt), resending the last setpoint when the
   vehicle has been quiet for 40 ms while streaming (a lost setpoint stalls a lockstep vehicle), and
   through the vehicle's own LAND sending a level zero-thrust setpoint a step, which only steps its time
   (:meth:`FlightLoop._clock_tick`: the landing is then as deterministic as the flight), resent alike;
3. asks the :class:`~companion.flight.offboard.OffboardMachine` what to do (stream, command, end);
4. computes thrust and attitude with the :class:`~companion.control.ThrustAttitudeController` on the
   mission reference (measured NED position and velocity, ``q_nb``, FRD rates in; dt from the
   vehicle's timestamps, clamped by the controller), or a level setpoint (hold, idle), and sends
   SET_ATTITUDE_TARGET through the :class:`~companion.flight.profiles.Profile`;
5. records everything through the :class:`~companion.flight.recorder.FlightRecorder`.

Besides: it sends its own HEARTBEAT at 1 Hz from the start, routes to the locked vehicle's address, watches
the telemetry for an impact or an unplanned touchdown (:mod:`companion.flight.safety`: never a success),
watches its own position loop for a limit cycle (the same module: the first falls back to the cautious
bandwidths, :func:`~companion.flight.identification.limit_cycle_fallback`, the next hands the vehicle to its
LAND, exit 7), watches the setpoint the vehicle says it flies for another source's (:mod:`companion.flight.echo`:
its LAND, exit 6), and before it ends, disarms a vehicle left armed on the ground.

The loop never blocks and never reads a clock of its own: :class:`WallClock` (real time) and
:class:`LockstepClock` (the vehicle's time, running on with the wall clock once the vehicle stops
answering) are injected, and so is the link (any
:class:`~mavlink_bridge.mavlink.endpoints.Endpoint`, an in-memory one in the unit tests). The shell
(:mod:`companion.flight.shell`) waits on the socket for :meth:`FlightLoop.wait_s` between ticks.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from companion.config import CompanionConfig
from companion.control import Reference, ThrustAttitudeController
from companion.control.identify import IdentificationError, Identified, ThrustNotIdentified
from companion.flight.echo import ECHO_SILENT_S, FOREIGN_ECHOES, FOREIGN_WINDOW_S, SetpointEcho
from companion.flight.identification import IdentificationRun, limit_cycle_fallback, tuned, tuned_on_attitude
from companion.flight.offboard import (
    EXIT_COMMAND_FAILED,
    EXIT_CONFIG,
    EXIT_ENVELOPE,
    EXIT_INTERRUPTED,
    EXIT_LINK_LOST,
    EXIT_MISSION_FAILED,
    EXIT_OK,
    FLOWN,
    Decision,
    OffboardMachine,
    Phase,
)
from companion.flight.profiles import COMMAND_MESSAGES, TYPE_MASK_IGNORE_RATES, Profile, Px4Profile
from companion.flight.recorder import FlightRecorder
from companion.flight.safety import LimitCycleDetector, TouchdownMonitor
from companion.flight.view import AUTOPILOT_COMPONENT, MAX_CLOCK_STEP_MS, VehicleTelemetry
from companion.guidance.mission import Mission, MissionConfig
from mavlink_bridge.common.frames import euler_from_quat, quat_from_euler, tilt_rad
from mavlink_bridge.common.records import FlightLog
from mavlink_bridge.mavlink.commands import CommandTracker, answers_for
from mavlink_bridge.mavlink.modes import MavAutopilot, MavCmd, MavType, mode_name

__all__ = ["FlightLoop", "FlightResult", "FlightStats", "Clock", "WallClock", "LockstepClock",
           "LOCKSTEP_RESEND_AFTER_S", "LOCKSTEP_FALLBACK_S"]

LOCKSTEP_RESEND_AFTER_S = 0.04
"""Lockstep: resend the last setpoint (or LAND tick) after this much wall time without new telemetry."""
LOCKSTEP_FALLBACK_S = 0.5
"""Lockstep: a vehicle quiet for this long (wall s) no longer paces the loop; it ticks on the clock."""
LOCKSTEP_CLOCK_GRACE_S = 0.2
"""Lockstep: the clock runs on with the wall clock this long after the vehicle's last telemetry."""
LOCKSTEP_POLL_S = 0.01
HEARTBEAT_PERIOD_S = 1.0
IMU_REQUEST_PERIOD_S = 1.0
IMU_REQUESTS = 3
PARAM_READ_WAIT_S = 1.0
LATENCY_PHASE_BUDGET_RAD = 0.5  # the phase a link's round trip may cost the position loop at ω_c (≈ 30°)
LATENCY_SAMPLES = 3
TIMESYNC_PERIOD_S = 0.5
LINK_RTT_PERCENTILE = 10.0
MAX_LINK_ROUND_TRIP_S = 1.0
"""The longest round trip (s) a retune takes from TIMESYNC (``ResponseConfig`` holds 0.5 s each way); the
latency guard refuses or ends a flight long before it."""
SPOOL_CLIMB_M = 0.05  # a climb this high says the motors fly, whatever the spool-up time left
ENVELOPE_SPEED_FACTOR = 1.5
ENVELOPE_TILT_MARGIN_DEG = 25.0
DISARM_WAIT_S = 6.0
"""How long an ending flight asks a vehicle left armed on the ground to disarm before it gives up (and says so)."""
MAV_STATE_ACTIVE = 4


class Clock(Protocol):
    """The loop's clock: ``now()`` is the time the machine and the ages run on (s); ``wall()`` is real
    monotonic time (loop periods, the wall-clock limit, lockstep resend timing)."""

    def now(self) -> float: ...

    def wall(self) -> float: ...

    def observe(self, vehicle_time_s: float) -> None: ...

    def quiet_s(self) -> float: ...


class WallClock:
    """Real time: ``now`` is the monotonic clock."""

    def __init__(self, wall: Callable[[], float] = time.monotonic) -> None:
        self.wall = wall
        self._last_wall = -math.inf

    def now(self) -> float:
        return self.wall()

    def observe(self, vehicle_time_s: float) -> None:
        self._last_wall = self.wall()

    def quiet_s(self) -> float:
        return self.wall() - self._last_wall


class LockstepClock:
    """The vehicle's time (so that a lockstep flight is deterministic), running on with the wall clock
    ``LOCKSTEP_CLOCK_GRACE_S`` after the vehicle's newest telemetry; wall time before any. The vehicle's
    time comes from any of its time-stamped frames (positions too, accepted or not:
    :meth:`~companion.flight.view.VehicleTelemetry._tick_clock`). The flight loop runs its machine on it
    only once that time is known (:meth:`FlightLoop.tick`), so no deadline is ever set on the wall clock
    and then compared with the vehicle's."""

    def __init__(self, wall: Callable[[], float] = time.monotonic) -> None:
        self.wall = wall
        self._vehicle_s = 0.0
        self._at_wall = -math.inf

    @property
    def started(self) -> bool:
        """Whether the vehicle's time has been observed (before: wall time)."""
        return self._at_wall != -math.inf

    def observe(self, vehicle_time_s: float) -> None:
        self._vehicle_s, self._at_wall = vehicle_time_s, self.wall()

    def quiet_s(self) -> float:
        """Wall time since the vehicle's newest telemetry, s."""
        return self.wall() - self._at_wall

    def now(self) -> float:
        if self._at_wall == -math.inf:
            return self.wall()
        return self._vehicle_s + max(0.0, self.wall() - self._at_wall - LOCKSTEP_CLOCK_GRACE_S)


@dataclass
class FlightStats:
    """How the flight went, beside the log (``metrics.json`` of a flight merges these)."""

    setpoints_sent: int = 0
    setpoint_retransmits: int = 0
    lockstep_ticks: int = 0  # lockstep: setpoints sent only to step the vehicle's time through its LAND
    achieved_loop_rate_hz: float | None = None
    dt_p50_s: float = 0.0
    dt_p99_s: float = 0.0
    telemetry_gap_max_s: float = 0.0
    loop_period_wall_p50_s: float | None = None
    loop_period_wall_p99_s: float | None = None
    command_retries: int = 0
    offboard_requests: int = 0
    arm_requests: int = 0
    mode_changes: int = 0
    stale_telemetry_events: int = 0
    link_losses: int = 0
    foreign_messages: int = 0
    rejected_messages: int = 0  # the vehicle's own, but non-finite, not a rotation, or not reachable
    touchdowns: int = 0
    impacts: int = 0
    touchdown_speed_max_m_s: float | None = None
    nan_events: int = 0
    imu_samples: int = 0  # accelerometer readings received, one per instant of the vehicle
    setpoint_echoes: int = 0  # the vehicle's ATTITUDE_TARGETs compared with what the companion sent (PX4)
    foreign_setpoints: int = 0  # ... that were none of them: another source's (companion/flight/echo.py)
    link_rtt_p50_s: float | None = None  # TIMESYNC round trips, on the loop's clock
    link_rtt_max_s: float | None = None
    link_compensated_s: float | None = None  # the round trip the controller took from TIMESYNC before take-off
    limit_cycle_s: float | None = None  # flight time (s) the position loop was first seen limit-cycling
    limit_cycle_fallback: bool = False  # and fell back to the cautious bandwidths (else: the vehicle's LAND)
    limit_cycle_axis: str | None = None  # what swung then: "tilt", "vertical" or "tilt and vertical"
    imu_fallback: bool = False  # the accelerometer was asked for and never came: the attitude input flew
    wall_time_s: float = 0.0
    flight_time_s: float = 0.0
    sim_speed_x: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class FlightResult:
    """The exit code (see :mod:`companion.flight.offboard`), why, the log and the stats."""

    exit_code: int
    message: str
    log: FlightLog | None
    stats: FlightStats = field(default_factory=FlightStats)
    identified: Identified | None = None  # an identification flight's result
    identification_error: str | None = None


class FlightLoop:
    """The flight, one tick at a time (module docstring).

    Parameters
    ----------
    config : CompanionConfig
    mission_config : MissionConfig
    link : VehicleLink-like
        ``codec`` (encodes our frames), ``mav``, ``target`` (set to the locked vehicle), ``send_bytes``.
    clock : Clock
    recorder : FlightRecorder
    stop : callable
        True once the user asked to stop (Ctrl-C): the machine lands first when flying.
    progress : callable or None
        Receives a line of text on each new message and once a second of flight.
    wall_timeout_s : float
        Wall-clock limit of the whole flight: the machine is interrupted (lands) when it is reached.
    identification : IdentificationRun or None
        An identification flight (:mod:`companion.flight.identification`): its doublets shape the setpoints
        of the mission's first segment (a hover, flight phase ``identify``: outside the mission's metrics), and
        the result comes with the flight's.
    retune : bool
        With ``identification``: fly the rest of the mission on what it found (``companion fly --identify``).
        Once the excitation is over the fit is made, published and logged, and the controller is replaced by
        one on ``tune_from`` tuned by it (:func:`~companion.flight.identification.tuned`) that takes over the
        running one's estimates (:meth:`~companion.control.ThrustAttitudeController.carry_from`: bumpless, the
        new thrust map's change of model moved into ξ̂). A fit of the attitude alone (the thrust refused:
        :class:`~companion.control.identify.ThrustNotIdentified`) retunes on it, the vertical loop and the
        thrust map kept; a fit refused keeps ``config`` with ``tune_from``'s gain networks (the hover flies
        them not learning); both with a warning.
    tune_from : CompanionConfig or None
        The config a retune tunes (default ``config``; ``fly --identify`` flies a cautious ``config``, the
        networks not learning, until then: :func:`~companion.flight.identification.cautious`,
        :func:`~companion.flight.identification.without_learning`).
    """

    def __init__(self, config: CompanionConfig, mission_config: MissionConfig, link: Any, clock: Clock,
                 recorder: FlightRecorder, *, stop: Callable[[], bool] = lambda: False,
                 progress: Callable[[str], None] | None = None, wall_timeout_s: float = 600.0,
                 identification: IdentificationRun | None = None, retune: bool = False,
                 tune_from: CompanionConfig | None = None) -> None:
        self.identification = identification
        self.retune = retune and identification is not None
        self.tune_from = tune_from or config
        self._identified_published = False
        self._identified: Identified | None = None
        self._identification_error: str | None = None
        self.config = config
        self.mission_config = mission_config
        self.link = link
        self.clock = clock
        self.recorder = recorder
        self.stop = stop
        self.progress = progress
        self.wall_timeout_s = wall_timeout_s
        lc = config.link
        self.lockstep = lc.lockstep
        self.rate_hz = lc.loop_rate_hz
        self.dt_nominal = 1.0 / lc.loop_rate_hz
        self.telemetry = VehicleTelemetry(lc.profile)
        self.commands = CommandTracker(self._send, lc.command_timeout_s, lc.command_retries)
        self.machine = OffboardMachine(config.offboard)
        self._use(config, ThrustAttitudeController(config.controller, self.dt_nominal))
        self.mission: Mission | None = None
        self._descent: Callable[[float], Reference] | None = None  # an early landing's reference
        self._flight_t0_ms: int | None = None
        self._takeoff_ms: int | None = None  # the vehicle's time when take-off began (armed in offboard)
        self._deferred: str | None = None  # a command waiting for the parameters it reads first
        self._timesync_sent: dict[int, float] = {}  # ts1 (ns) → sent at, loop clock; bounded
        self._rtts: list[float] = []
        self._link_compensated_s: float | None = None
        self._link_decided = identification is not None  # an identification's retune takes the link itself
        self._next_timesync = -math.inf
        self._next_early_request = -math.inf
        self._param_read_deadline: float | None = None
        self._params_original: dict[str, float] = {}
        self._last_control_ms: int | None = None
        self._streaming = False
        self._ticking = False  # lockstep: stepping the vehicle's LAND (_clock_tick)
        self._imu_requests, self._imu_next_request, self._imu_fallback = 0, -math.inf, False
        self._last_setpoint: Any = None
        self._last_sent_wall = -math.inf
        self._next_tick = clock.now()
        self._t_wall0 = clock.wall()
        self._message = ""
        self._interrupted = False
        self._sent = 0
        self._retransmits = 0
        self._ticks = 0  # lockstep: setpoints that only stepped the vehicle's time (its LAND)
        self._last_tick_ms: int | None = None
        self._dts: list[float] = []
        self._send_walls: list[float] = []
        self.touchdowns = TouchdownMonitor(config.touchdown)
        self.limit_cycle = LimitCycleDetector(config.limit_cycle, config.controller.tilt_max_rad)
        self.echo = SetpointEcho()  # thrust_only is the profile's, known once locked on (_watch_setpoints)
        self._intruded = False  # another source's setpoints seen, and acted on
        self._echo_silence_said = False
        self._limit_cycle_s: float | None = None
        self._limit_cycle_fallback = False
        self._limit_cycle_axis: str | None = None
        self._failure: str | None = None  # an impact or unplanned touchdown seen in the telemetry
        self._next_heartbeat_wall = -math.inf
        self._routed: Any = None
        self._ending: tuple[int, str, float] | None = None  # the machine's exit, while the vehicle is disarmed
        self._disarm_asked = False
        self._disarm_forced = False

    # -- the shell's view of the loop -------------------------------------------------------------

    def wait_s(self) -> float:
        """How long the shell may wait for data before the next tick, s."""
        if self.lockstep:
            return LOCKSTEP_POLL_S
        return max(0.0, self._next_tick - self.clock.now())

    @property
    def profile(self) -> Profile:
        return self.telemetry.profile or _FALLBACK_PROFILE

    def _send(self, msg: Any) -> None:
        data = self.link.codec.encode(msg)
        self.recorder.frame(data)
        self.link.send_bytes(data)

    # -- one tick ---------------------------------------------------------------------------------

    def tick(self, msgs: list[Any]) -> FlightResult | None:
        """Process ``msgs`` (decoded, in arrival order); the result once the flight has ended."""
        clock, machine, tel = self.clock, self.machine, self.telemetry
        now = clock.now()
        if clock.wall() - self._t_wall0 > self.wall_timeout_s:
            self._message = f"wall-clock limit of {self.wall_timeout_s:.0f} s reached"
            machine.interrupt()
        if self.stop() and not self._interrupted:
            self._interrupted = True
            machine.interrupt()
        clock_before = tel.clock_ms
        new_position = tel.ingest(msgs, now)
        if tel.system_id is not None:
            self.link.target = tel.system_id
            machine.needs_params = self.profile.needs_params
            if tel.address is not None and tel.address != self._routed:
                self.link.endpoint.route_to(tel.address)  # setpoints and commands to the vehicle alone
                self._routed = tel.address
        vehicle_time_moved = tel.clock_ms != clock_before
        if vehicle_time_moved:  # from any of its time-stamped frames, rejected positions too
            clock.observe(tel.clock_s)
        if new_position:
            self.recorder.vehicle_time_s = tel.vehicle_time_s
            self._watch_touchdown()
            self._watch_envelope(now)
        self._heartbeat()
        if isinstance(clock, LockstepClock) and not clock.started:
            # nothing runs on the machine's clock before the vehicle's time is known: a deadline set on the
            # wall clock would be compared with the vehicle's (a command that never times out)
            if self._interrupted:  # nothing was armed: stop at once
                return self._result(EXIT_INTERRUPTED, "interrupted before the vehicle's first position")
            if clock.wall() - self._t_wall0 > self.config.offboard.connect_timeout_s:
                return self._result(EXIT_LINK_LOST, f"no position from the vehicle within "
                                    f"{self.config.offboard.connect_timeout_s:.0f} s")
            if tel.system_id is not None and clock.wall() >= self._next_early_request:
                # a vehicle that sends nothing until asked (ArduPilot) gets asked now, untracked; the
                # machine asks again, tracked, once the vehicle's time runs
                self._next_early_request = clock.wall() + 1.0
                frames, _ = self.profile.command("intervals", self.link.mav, self.link.target, self.rate_hz)
                for frame in frames:
                    self._send(frame)
            return None
        now = clock.now()
        self._timesync(now)
        self._latency(now)
        self._compensate_link()
        self._imu(now)
        self._watch_setpoints(now)
        answers = answers_for(msgs, (tel.system_id or 0, AUTOPILOT_COMPONENT),
                              (self.config.link.system_id, self.config.link.component_id))
        answered = self._answered_at(now, msgs, answers, clock_before)
        outcome = self.commands.check(answered, answers)
        if outcome is not None:
            if outcome.reply is None and self._unsigned_to_a_signing_vehicle():
                # it drops every unsigned frame: say so now, not after every command has run out of tries
                what = COMMAND_MESSAGES.get(outcome.name, outcome.name)
                machine.refuse(f"its {what} went unanswered ({outcome.tries} tries)")
            machine.on_result(answered, outcome.name, outcome.accepted)
        if not self._due(now, new_position or vehicle_time_moved):
            return None
        result = self._control(now, machine.update(now, self._view(now)))
        self._watch_from_here()
        return result

    def _answered_at(self, now: float, msgs: list[Any], answers: list[Any], clock_before_ms: int | None) -> float:
        """When the vehicle answered: in lockstep its time at its last time-stamped frame before the first answer
        of this batch (an ACK carries no time of its own), else ``now``. The batch's newest instant is the host's
        doing: an ACK read together with the next step's telemetry was an ACK one step later, and a refused
        ARM retried a period after it (ArduCopter's IMU warm-up: twelve retries) moved the arming, and the
        flight, by a step or more between two runs of one seed."""
        if not isinstance(self.clock, LockstepClock) or clock_before_ms is None or not answers:
            return now
        first, t_ms = answers[0], clock_before_ms
        for m in msgs:
            if m is first:
                return min(now, t_ms / 1000.0)
            if m.get_srcSystem() == first.get_srcSystem() and m.get_srcComponent() == first.get_srcComponent():
                stamp = getattr(m, "time_boot_ms", None)  # as the telemetry's clock moves (view.py)
                if isinstance(stamp, int) and stamp > t_ms:
                    t_ms = min(stamp, t_ms + MAX_CLOCK_STEP_MS)
        return now

    def _timesync(self, now: float) -> None:
        """A TIMESYNC every ``TIMESYNC_PERIOD_S`` of the loop's clock (the vehicle's, in lockstep) once locked on."""
        if self.telemetry.system_id is None or now < self._next_timesync:
            return
        self._next_timesync = now + TIMESYNC_PERIOD_S
        stamp = int(now * 1e9)
        self._timesync_sent[stamp] = now
        while len(self._timesync_sent) > 16:
            self._timesync_sent.pop(next(iter(self._timesync_sent)))
        self._send(self.link.mav.timesync_encode(0, stamp))

    def _latency(self, now: float) -> None:
        """TIMESYNC replies of the locked vehicle to stamps we sent: the link's round trip. Beyond what the
        position loop tolerates (``LATENCY_PHASE_BUDGET_RAD`` / ω_c, over the round trip the config already
        compensates), the median of the last ``LATENCY_SAMPLES``: before take-off, a refusal to fly (exit 2);
        in flight, the vehicle handed to its own LAND (exit 6). A loop closed through that much delay
        oscillates or worse."""
        lockstep = isinstance(self.clock, LockstepClock)
        for ts1, vehicle_clock_s in self.telemetry.timesync_replies:
            sent = self._timesync_sent.pop(ts1, None)
            if sent is None:
                continue  # not a stamp of ours (or answered twice): no sample
            # in lockstep the vehicle's time when the reply arrived, not after the frames behind it in this
            # tick (those moved the clock one period on, at random, as the datagrams fell into ticks)
            self._rtts.append((vehicle_clock_s if lockstep else now) - sent)
            del self._rtts[:-1000]
            recent = sorted(self._rtts[-LATENCY_SAMPLES:])
            if len(recent) < LATENCY_SAMPLES:
                continue
            rtt = recent[len(recent) // 2]
            r = self.config.controller.response
            known = r.setpoint_delay_s + r.telemetry_delay_s if r.compensate_latency else 0.0
            budget = known + self._uncompensated_round_trip_budget_s()
            if rtt <= budget:
                continue
            slow = f"link round trip {1000 * rtt:.0f} ms, beyond the {1000 * budget:.0f} ms the position loop tolerates"
            if self.machine.phase in (Phase.TAKEOFF, Phase.MISSION):
                reason = slow + "; handed to the vehicle's LAND"
                if self.machine.abort(now, reason, EXIT_MISSION_FAILED) and self.progress:
                    self.progress(reason)
            else:  # before take-off: do not fly through it
                self.machine.refuse(slow + " (give [controller.response] the delays to compensate them, or a "
                                    "slower position loop): refusing to take off")

    def _uncompensated_round_trip_budget_s(self) -> float:
        """The round trip (s) the position loop tolerates beyond what its config compensates:
        ``LATENCY_PHASE_BUDGET_RAD`` of phase at its horizontal ω_c (200 ms at the default 2.5 rad/s)."""
        return LATENCY_PHASE_BUDGET_RAD / self.config.controller.position_xy.omega_c_rad_s

    def _compensate_link(self) -> None:
        """Before take-off, a response that leaves the link's delays unknown (both 0, the default) takes the
        round trip TIMESYNC measured, split evenly (``ResponseConfig.with_measured_link``): the ``attitude``
        observer input then predicts with the thrust that acts now, and the reference is shifted by the
        delays. Unknown, they landed in ξ̂: behind 20 ms each way and 50 ms motors the defaults' vertical loop
        limit-cycled (46° of tilt, companion/offline/independent.py) and flew with them known
        (docs/controller.md, "The link's delays, measured"). Decided once: before the controller's first step
        (the take-off) if the round trip is measured by then, else not at all; a flight that identifies its
        vehicle takes the round trip in its retune instead. The controller has not stepped yet: built anew."""
        if self._link_decided:
            return
        if self.controller.started:
            self._link_decided = True
            if self.progress and self.config.controller.response.link_unknown:
                self.progress("warning: the link's round trip was not measured before take-off: its delays are "
                              "not compensated")
            return
        rtt = self._link_round_trip_s()
        if rtt is None:
            return
        self._link_decided = True
        if rtt > self._uncompensated_round_trip_budget_s():
            return  # beyond what the position loop tolerates: refused (_latency), not compensated
        response = self.config.controller.response
        measured = response.with_measured_link(rtt)
        if measured is response:
            return
        config = replace(self.config, controller=replace(self.config.controller, response=measured))
        self._use(config, ThrustAttitudeController(config.controller, self.dt_nominal))
        self._link_compensated_s = rtt
        if self.progress:
            self.progress(f"link round trip {1000 * rtt:.0f} ms (TIMESYNC): compensating {500 * rtt:.0f} ms each way")

    def _imu(self, now: float) -> None:
        """The ``accelerometer`` observer input needs the vehicle's IMU (HIGHRES_IMU from PX4, SCALED_IMU from
        ArduPilot): asked for at the loop rate once streaming, again every ``IMU_REQUEST_PERIOD_S`` until a
        reading comes (at most ``IMU_REQUESTS``); without one after that, a warning, and the controller's
        observer predicts with the attitude (the controller does so on its own for any step that lacks a
        fresh reading)."""
        if self.config.controller.observer_input != "accelerometer" or not self._streaming:
            return
        tel = self.telemetry
        if tel.imu_samples:
            return
        if self._imu_requests < IMU_REQUESTS and now >= self._imu_next_request:
            mid = self.profile.imu_message_id
            self._send(self.link.mav.command_long_encode(self.link.target, 1, MavCmd.SET_MESSAGE_INTERVAL, 0, mid,
                                                         1e6 / self.rate_hz, 0, 0, 0, 0, 0))
            self._imu_requests += 1
            self._imu_next_request = now + IMU_REQUEST_PERIOD_S
        elif self._imu_requests >= IMU_REQUESTS and now >= self._imu_next_request and not self._imu_fallback:
            self._imu_fallback = True
            if self.progress:
                self.progress("warning: no accelerometer from the vehicle (HIGHRES_IMU / SCALED_IMU): the observer "
                              "predicts with the attitude instead")

    def _watch_setpoints(self, now: float) -> None:
        """Another source commanding the vehicle (:mod:`companion.flight.echo`): the vehicle's ATTITUDE_TARGETs
        compared with what the companion sent, while it flies a vehicle armed in OFFBOARD (PX4: the attitude and
        the thrust; ArduCopter, in GUIDED_NOGPS: the thrust). The verdict hands the vehicle to its own LAND (exit
        6): out of its offboard mode it flies neither source."""
        if not self.profile.echoes_setpoint_thrust:
            return
        tel, echo = self.telemetry, self.echo
        echo.thrust_only = not self.profile.echoes_attitude_setpoint
        t_s, heartbeats = tel.clock_s, tel.counters.heartbeats  # the vehicle's time: the same every lockstep run
        flying = self.machine.phase in FLOWN
        if not (tel.armed and tel.offboard):
            echo.watch(t_s, False)  # at once: a HEARTBEAT of another mode ends the watch before its echoes count
        for q, thrust in tel.attitude_targets:
            echo.echo(t_s, q, thrust, heartbeats)
        if not self._echo_silence_said and echo.silent(t_s):
            self._echo_silence_said = True
            if self.progress:
                self.progress(f"warning: the vehicle sends no ATTITUDE_TARGET ({ECHO_SILENT_S:.0f} s in its offboard "
                              "mode): another source of setpoints would go unseen")
        if self._intruded or not flying or not echo.intruded(t_s, heartbeats) or echo.last_foreign is None:
            return
        w, x, y, z, thrust = echo.last_foreign
        roll, pitch, _ = euler_from_quat((w, x, y, z))
        what = ("the companion's setpoints reach the vehicle altered: {n} of the attitude setpoints it flew within "
                "{w:.0f} s were the companion's attitude at another thrust" if echo.altered else
                "another source commands the vehicle: {n} of the attitude setpoints it flew within {w:.0f} s were none "
                "of the companion's").format(n=FOREIGN_ECHOES, w=FOREIGN_WINDOW_S)
        last = (f"thrust {thrust:.2f}" if echo.thrust_only else  # ArduCopter echoes its own attitude target
                f"roll {math.degrees(roll):.0f}°, pitch {math.degrees(pitch):.0f}°, thrust {thrust:.2f}")
        reason = f"{what} (the last: {last}); handed to the vehicle's LAND"
        self._intruded = self.machine.abort(now, reason, EXIT_MISSION_FAILED)
        if self._intruded and self.progress:
            self.progress(reason)

    def _watch_from_here(self) -> None:
        """Begin or end the echo watch on the decision just taken (the phase, the stream), at the vehicle's time
        of the tick that took it. Decided at the next tick instead, the grace began an instant early or late as
        a tick without data (the wall clock's) came between or not, and a lockstep flight counted one echo more
        or less from run to run."""
        if self.profile.echoes_setpoint_thrust:
            tel = self.telemetry
            flying = self.machine.phase in FLOWN
            self.echo.watch(tel.clock_s, flying and self._streaming and tel.armed and tel.offboard)

    def _heartbeat(self) -> None:
        """The companion's own HEARTBEAT at 1 Hz from the start: an onboard controller, so that an autopilot
        that waits for its client (udpout:, tcp:) hears it and its link-loss logic can see it."""
        wall = self.clock.wall()
        if wall < self._next_heartbeat_wall:
            return
        self._next_heartbeat_wall = wall + HEARTBEAT_PERIOD_S
        self._send(self.link.mav.heartbeat_encode(MavType.ONBOARD_CONTROLLER, MavAutopilot.INVALID, 0, 0,
                                                  MAV_STATE_ACTIVE))


    def _watch_envelope(self, now: float) -> None:
        """The in-flight envelope, on every accepted position: the geofence's radius and ceiling, its speed
        limit ×1.5, and the tilt limit +25°. Outside it the vehicle's own LAND takes over (exit 7)."""
        if self.mission is None or self.machine.phase not in FLOWN:
            return
        p, fence = self.telemetry.position, self.config.geofence
        start = self.mission.start
        breach = None
        radius = math.hypot(p.x - start[0], p.y - start[1])
        altitude = start[2] - p.z
        speed = math.sqrt(p.vx * p.vx + p.vy * p.vy + p.vz * p.vz)
        if radius > fence.radius_m:
            breach = f"{radius:.1f} m from the start (geofence {fence.radius_m:.0f} m)"
        elif altitude > fence.max_altitude_m:
            breach = f"{altitude:.1f} m high (ceiling {fence.max_altitude_m:.0f} m)"
        elif speed > ENVELOPE_SPEED_FACTOR * fence.max_speed_m_s:
            breach = f"{speed:.1f} m/s (limit {fence.max_speed_m_s:.1f} m/s)"
        else:
            a = self.telemetry.attitude
            if a is not None:
                tilt = math.degrees(tilt_rad((a.q1, a.q2, a.q3, a.q4)))
                limit = self.config.controller.limits.tilt_max_deg + ENVELOPE_TILT_MARGIN_DEG
                if tilt > limit:
                    breach = f"{tilt:.0f}° of tilt (limit {limit:.0f}°)"
        if breach is not None:
            reason = f"left the envelope: {breach}; handed to the vehicle's LAND"
            if self.machine.abort(now, reason, EXIT_ENVELOPE) and self.progress:
                self.progress(reason)

    def _watch_touchdown(self) -> None:
        p = self.telemetry.position
        if self.mission is None:
            return
        event = self.touchdowns.update(self.telemetry.vehicle_time_s, self.mission.start[2] - p.z, p.vz)
        if event is None:
            return
        planned = self.machine.phase in (Phase.LANDING, Phase.LAND_CONFIRM) and not event.impact
        if not planned and self._failure is None:
            what = "impact" if event.impact else "unplanned touchdown"
            self._failure = f"{what} at {event.speed_m_s:.1f} m/s (t = {event.t_s:.1f} s)"
            if self.progress:
                self.progress(self._failure)

    def _due(self, now: float, new_position: bool) -> bool:
        """Lockstep: a tick per step of the vehicle's time (``new_position``: a position came, accepted or
        not, so that the machine sees a run of rejected ones); otherwise at the loop's rate."""
        if self.lockstep:
            if (self._sent and self.telemetry.clock_ms == 0
                    and self.clock.wall() - self._last_sent_wall < LOCKSTEP_FALLBACK_S):
                # the vehicle's clock stands at 0 until its first step, and a setpoint stamped 0 cannot be told
                # from a new one (sitl/shell.py: MavlinkShell._repeated): a second one, resent or ticked on the
                # clock while the first step was slow, was stepped on too and kept two setpoints in flight for
                # the whole flight (every TIMESYNC one period long, in fresh clones). One, then one a fallback later
                return False
            quiet = self.clock.quiet_s()
            if not new_position and self.machine.phase is not Phase.CONNECTING and quiet < LOCKSTEP_FALLBACK_S:
                wall = self.clock.wall()
                if ((self._streaming or self._ticking) and quiet > LOCKSTEP_RESEND_AFTER_S
                        and self._last_setpoint is not None and wall - self._last_sent_wall > LOCKSTEP_RESEND_AFTER_S):
                    self._send(self._last_setpoint)  # a lost setpoint (or tick) stalls a lockstep vehicle
                    self._retransmits += 1
                    self._last_sent_wall = wall
                return False
        elif now < self._next_tick:
            return False
        self._next_tick = max(self._next_tick + self.dt_nominal, now - self.dt_nominal)
        return True

    def _t_flight(self) -> float:
        ms = self.telemetry.position_ms
        if self._flight_t0_ms is None or ms is None:
            return 0.0
        return (ms - self._flight_t0_ms) / 1000.0

    def _mission_phase(self) -> str:
        if self.mission is None or self._flight_t0_ms is None:
            return "takeoff"
        t = self._t_flight()
        phase = self.mission.phase(t)
        ident = self.identification
        if phase == "mission" and ident is not None and t - self.mission.t_takeoff < ident.segment_s:
            return "identify"  # the identification hover: not part of the mission's metrics
        return phase

    def _start(self, name: str, now: float) -> None:
        """Start the machine's command ``name``. ``params`` first reads what it will change (PARAM_REQUEST_READ,
        up to ``PARAM_READ_WAIT_S``), so that only our bits change and the originals can be put back."""
        tel, reads = self.telemetry, self.profile.params_read
        self._deferred = None
        if name == "params" and reads and not all(p in tel.params for p in reads):
            if self._param_read_deadline is None:
                for p in reads:
                    self._send(self.link.mav.param_request_read_encode(self.link.target, 1, p.encode(), -1))
                self._param_read_deadline = now + PARAM_READ_WAIT_S
            if now < self._param_read_deadline:
                self._deferred = name
                return
        if name == "params":
            self._params_original = {p: tel.params[p] for p in reads if p in tel.params}
        frames, accept = self.profile.command(name, self.link.mav, self.link.target, self.rate_hz, tel.params)
        self.commands.start(name, now, frames, accept)

    def _restore_params(self) -> None:
        """Put back the parameters ``params`` changed (at the end; the vehicle is on the ground or in its own
        LAND, where they do not matter), twice: a lost datagram must not leave them changed."""
        if not self._params_original:
            return
        for frame in self.profile.restore_frames(self.link.mav, self.link.target, self._params_original) * 2:
            self._send(frame)
        self._params_original = {}

    def _spooled(self) -> bool:
        """Whether the vehicle flies what it is sent: at once on PX4; on ArduCopter after its arming delay and
        spool-up (``profile.spool_up_s`` after take-off began) or as soon as it climbs."""
        tel, spool = self.telemetry, self.profile.spool_up_s
        if spool <= 0.0 or self._takeoff_ms is None or tel.position_ms is None:
            return True
        climbed = self.mission is not None and tel.position is not None and \
            self.mission.start[2] - tel.position.z > SPOOL_CLIMB_M
        return climbed or (tel.position_ms - self._takeoff_ms) / 1000.0 >= spool

    def _view(self, now: float) -> Any:
        tel = self.telemetry
        if self.machine.phase is Phase.TAKEOFF and self._takeoff_ms is None:
            self._takeoff_ms = tel.position_ms or 0
        if self.machine.phase is Phase.TAKEOFF and self._flight_t0_ms is None and self._spooled():
            self._flight_t0_ms = tel.position_ms or 0  # the mission clock starts once the motors fly
        p = tel.position
        if self.mission is None and p is not None:
            self.mission = Mission(self.mission_config, (p.x, p.y, 0.0), tel.yaw_rad())
        return tel.view(now, self._mission_phase())

    def _control(self, now: float, d: Decision) -> FlightResult | None:
        ticking = self.lockstep and not d.stream and self.machine.phase is Phase.LAND_CONFIRM
        self._streaming, self._ticking = d.stream, ticking
        if d.message and d.message != self._message:
            self._message = d.message
            if self.progress:
                self.progress(d.message)
        if d.exit_code is not None or self._ending is not None:
            return self._end(now, d)
        tel = self.telemetry
        if d.command is not None and not self.commands.busy:
            self._start(d.command, now)
        if self._deferred is not None and not self.commands.busy:
            self._start(self._deferred, now)
        if ticking:  # stamped with the vehicle's clock, which runs on through rejected positions: a tick
            # stamped with the last accepted position's time would be a repeat and stall a lockstep vehicle
            self._clock_tick(tel.clock_ms or 0, tel.yaw_rad())
            return None
        state = tel.state(now)
        if not d.stream or state is None:
            return None
        if self._takeoff_ms is not None and self._flight_t0_ms is None:
            state = state._replace(landed=True)  # spooling up: integrators and learning wait
        pos_ms = tel.position_ms or 0
        if self._last_control_ms is not None and pos_ms > self._last_control_ms:
            dt = (pos_ms - self._last_control_ms) / 1000.0
            self._dts.append(dt)
        else:
            dt = self.dt_nominal
        self._last_control_ms = pos_ms
        yaw_now = tel.yaw_rad()
        mission_phase = self._mission_phase()
        error_m: float | None = None
        if d.control == "fly" and self.mission is not None:
            t_flight = self._t_flight()
            ident = self.identification
            if (ident is not None and self.retune and not self._identified_published
                    and mission_phase in ("identify", "mission")
                    and t_flight - self.mission.t_takeoff >= ident.excitation_end_s):
                self._retune()
            if (self.machine.phase is Phase.LANDING and mission_phase in ("takeoff", "identify", "mission")
                    and self._descent is None):  # an early landing descends from where it is
                self._descent = self.mission.descent_from(state.position_ned_m, t_flight, yaw_now)
            ref = self._descent(t_flight) if self._descent is not None else self.mission.sample(t_flight)
            self.recorder.reference(pos_ms, ref)
            sp = self.controller.update(t_flight, state, ref, dt)
            roll_now_rad, pitch_now_rad, _ = euler_from_quat(state.q_nb)  # measured, Z-Y-X
            if (self.machine.phase in FLOWN
                    and self.limit_cycle.update(t_flight, sp.roll_rad, sp.pitch_rad, roll_now_rad, pitch_now_rad,
                                                self.controller.position.vertical_demand)):
                self._on_limit_cycle(now, t_flight)
            p_m, r_m = state.position_ned_m, ref.position_ned_m
            error_ned_m = (p_m[0] - r_m[0], p_m[1] - r_m[1], p_m[2] - r_m[2])  # m, NED: the vehicle less its reference
            m_kg, g = self.config.controller.model.mass_kg, self.config.controller.model.gravity_m_s2
            rates_ff = sp.body_rate_ff_frd_rad_s
            q_sp = self.profile.attitude_to_send(sp.q_nb, rates_ff, self._fold_lead_s)  # PX4 drops the rates
            thrust_normalized = self.config.thrust_map.normalise(sp.thrust_n, m_kg, g)
            type_mask = 0
            if ident is not None and mission_phase == "identify" and self._descent is None:
                # what is recorded is the roll sent (the fold's included: PX4's loop answers that angle; a
                # recorded sp.roll_rad had the vehicle answer faster than its setpoint, and the fit took the
                # bundled SITL's 0.1 s loop after 0.05 s for 0.052 s with no dead time, R² 0.73)
                roll_sent, pitch_sent, _ = euler_from_quat(q_sp)
                asked = thrust_normalized
                roll, thrust_normalized = ident.step(t_flight - self.mission.t_takeoff, roll_sent,
                                                     thrust_normalized, roll_now_rad, state.velocity_ned_m_s[2],
                                                     error_ned_m)
                if roll != roll_sent:  # a doublet: the attitude it shapes, no rate feed-forward
                    q_sp, rates_ff = quat_from_euler(roll, pitch_sent, sp.yaw_rad), (0.0, 0.0, 0.0)
                if thrust_normalized != asked and asked > 0.0:
                    # the thrust the rotors get is the doublet's: the observer predicts with it (the measured
                    # attitude it has already), or it reads the doublet as a disturbance and the hover after
                    # the pulse is off. Thrust maps are linear in the thrust
                    self.controller.position.thrust_applied(sp.thrust_n * thrust_normalized / asked)
            self.recorder.step(t_flight, pos_ms / 1000.0, state, ref, sp, thrust_normalized,
                               [ch.status for ch in self._channels], self._nominals, mission_phase, self.link.target)
            error_m = math.hypot(*error_ned_m)
        else:  # level at the heading it has: at the hover thrust estimate ("hold_level"), or idle
            q_sp, rates_ff, type_mask = quat_from_euler(0.0, 0.0, yaw_now), (0.0, 0.0, 0.0), TYPE_MASK_IGNORE_RATES
            thrust_normalized = self._hover_normalized if d.control == "hold_level" else 0.0
        frame = self.profile.setpoint(self.link.mav, pos_ms, self.link.target, q_sp, rates_ff, thrust_normalized,
                                      type_mask)
        self.echo.sent(tel.clock_s, q_sp, thrust_normalized)
        self._last_setpoint = frame
        self._send(frame)
        self._last_sent_wall = self.clock.wall()
        self._send_walls.append(self._last_sent_wall)
        self._sent += 1
        rec = self.recorder
        rec.setpoint(self.link.target, q_sp, thrust_normalized, rates_ff, d.control)
        if self._sent % int(self.rate_hz) == 0:
            hb = tel.heartbeat
            rec.status(self.link.target, self.machine.phase.value, hb.custom_mode if hb else None, tel.armed,
                       self._sent, self._retransmits, self.controller.invalid_input_events)
            if self.progress:
                mode = mode_name(hb.autopilot, hb.custom_mode) if hb else "?"
                err = f"{error_m:5.3f} m" if error_m is not None else "  —  "
                self.progress(f"{self.machine.phase.value:<12} {mode:<9} {'armed' if tel.armed else 'disarmed':<8} "
                              f"alt {-state.position_ned_m[2]:5.2f} m  error {err}")
        return None

    def _clock_tick(self, clock_ms: int, yaw_rad: float) -> None:
        """Lockstep, the vehicle in its own LAND: a setpoint that only steps its time (level, zero thrust). A
        vehicle out of its offboard mode flies none: PX4 publishes SET_ATTITUDE_TARGET's attitude only while its
        nav_state is OFFBOARD (MavlinkReceiver::handle_message_set_attitude_target,
        src/modules/mavlink/mavlink_receiver.cpp), ArduCopter drops it outside its guided modes
        (GCS_MAVLINK_Copter, ArduCopter/GCS_Mavlink.cpp), the SITL's personalities alike. A lockstep SITL
        advances one period per setpoint and, without them, runs on in real time (``sitl/shell.py``); the LAND
        and the touchdown it ends in were then sampled on the wall clock, and the touchdown speed read from them
        differed from run to run by up to 1.3 cm/s. Stepped, the whole flight is the same every run. Counted apart
        (``lockstep_ticks``).

        One tick per new instant of the vehicle, resent like a setpoint after 40 ms of silence (:meth:`_due`): a
        tick lost on the link left the SITL without a step, and it ran the rest of that LAND in real time. A
        resent tick the SITL has had is a repeat, answered with the present instant and no step; on a clock
        that stands (the telemetry dark) repeats are all the SITL gets, and 0.2 s of them let it run on in
        real time (``sitl/shell.py``, ``MavlinkShell._repeated``) until the ticks answer its new instants."""
        if clock_ms == self._last_tick_ms:
            return
        self._last_tick_ms = clock_ms
        frame = self.profile.setpoint(self.link.mav, clock_ms, self.link.target,
                                      quat_from_euler(0.0, 0.0, yaw_rad), (0.0, 0.0, 0.0), 0.0, TYPE_MASK_IGNORE_RATES)
        self._last_setpoint = frame
        self._send(frame)
        self._last_sent_wall = self.clock.wall()
        self._ticks += 1

    def _fit_identification(self) -> tuple[float, float, float] | None:
        """The identification hover's fit, once, kept for the result; the attitude's (τ s, dead time s, R²)
        when it fitted and the thrust did not."""
        assert self.identification is not None
        self._identified_published = True
        try:
            found = self.identification.result(self.dt_nominal)
            rtt = self._link_round_trip_s()
            self._identified = found if rtt is None else replace(found, link_round_trip_s=rtt)
        except ThrustNotIdentified as exc:
            self._identification_error = str(exc)
            return exc.attitude
        except IdentificationError as exc:
            self._identification_error = str(exc)
        return None

    def _link_round_trip_s(self) -> float | None:
        """The link's round trip (s) for the retune: the ``LINK_RTT_PERCENTILE``-th percentile (a sample, not
        an interpolation) of the TIMESYNC replies so far (one every ``TIMESYNC_PERIOD_S`` since the vehicle's
        clock ran), or ``None`` with fewer than ``LATENCY_SAMPLES`` (the thrust fit's dead time stands for it
        then, :meth:`Identified.response`). A low percentile, not the median: scheduling, queues and a
        lockstep vehicle that stepped on before a request reached it only ever add to a sample, so the path's
        own delay is the floor of the samples (NTP's clock filter keeps the least-delay sample for the same
        reason, RFC 5905 §10); one sample in ten may be low by mistake. (A fresh clone's suite once read the
        bundled link, no delay, as 10 ms in nearly every sample: two setpoints in flight from a slow first
        lockstep step, which :meth:`_due` now prevents.)"""
        if len(self._rtts) < LATENCY_SAMPLES:
            return None
        rtt = float(np.percentile(self._rtts, LINK_RTT_PERCENTILE, method="lower"))
        return rtt if 0.0 <= rtt <= MAX_LINK_ROUND_TRIP_S else None

    def _publish_identification(self) -> None:
        """What the fit found (or why nothing), logged and published."""
        found = self._identified
        self.recorder.identified(self.link.target, asdict(found) if found else None, self._identification_error)

    def _retune(self) -> None:
        """The identification hover is over: fit, publish, and fly on (``retune``, class docstring). The
        carry-over's thrust scale is the new thrust map's newtons per one of the old map's at the same
        normalised thrust."""
        attitude_only = self._fit_identification()
        found = self._identified
        if found is not None:
            config = tuned(self.tune_from, found)
        elif attitude_only is not None:
            config = tuned_on_attitude(self.tune_from, attitude_only, self.config.thrust_map, self._link_round_trip_s())
            tau, delay, _ = attitude_only
            self._identification_error = (f"{self._identification_error}; retuned on the attitude alone (τ {tau:.3f} s "
                                          f"after {delay:.3f} s), the vertical loop as cautious as before and the "
                                          "thrust map as configured")
        self._publish_identification()
        if found is None and attitude_only is None:
            if self.progress:
                self.progress(f"warning: identification refused ({self._identification_error}): flying on "
                              "without it")
            self._restore_learning()
            return
        m_kg, g = config.controller.model.mass_kg, config.controller.model.gravity_m_s2
        self._switch(config, config.thrust_map.full_scale_n(m_kg, g) / self.config.thrust_map.full_scale_n(m_kg, g))
        if found is None:
            if self.progress:
                self.progress(f"warning: {self._identification_error}")
            return
        if self.progress:
            c = config.controller
            self.progress(f"identified: attitude τ {found.attitude_time_constant_s:.3f} s after "
                          f"{found.attitude_delay_s:.3f} s, thrust τ {found.thrust_time_constant_s:.3f} s after "
                          f"{found.thrust_delay_s:.3f} s, hover thrust {found.hover_thrust_normalized:.3f}, link "
                          + ("round trip not measured" if found.link_round_trip_s is None else
                             f"round trip {found.link_round_trip_s:.3f} s (TIMESYNC)") + "; flying on "
                          f"ω_c {c.position_xy.omega_c_rad_s:.2f} / {c.position_z.omega_c_rad_s:.2f} rad/s (xy / z)")

    def _on_limit_cycle(self, now: float, t_flight: float) -> None:
        """The position loop swings between its tilt limits, or its vertical loop between its thrust limits
        (:class:`~companion.flight.safety.LimitCycleDetector`): the first time on bandwidths of that loop
        faster than the cautious ones, fly on those from the next step (the thrust map and the gain networks
        kept, the link's round trip measured so far; everything carried over); otherwise hand the vehicle to
        its LAND (exit 7). A pending identification still retunes when its hover is over: on what it
        measured. From here the guard counts the command alone (the vehicle's swing is the previous loop's:
        :meth:`~companion.flight.safety.LimitCycleDetector.reset`)."""
        axis = self.limit_cycle.axis
        self.limit_cycle.reset(count_measured=False)
        vertical = axis == "vertical"
        what = "its vertical loop limit-cycles between its thrust limits" if vertical else (
            f"the position loop limit-cycles between its {'tilt and thrust' if 'vertical' in axis else 'tilt'} limits")
        flown = self.config.controller.position_z if vertical else self.config.controller.position_xy
        first = self._limit_cycle_s is None
        if first:
            self._limit_cycle_s, self._limit_cycle_axis = t_flight, axis
        fallback = limit_cycle_fallback(self.config, self._link_round_trip_s(), vertical) if first else None
        if fallback is None:
            reason = (f"{what} (t = {t_flight:.1f} s) on ω_c {flown.omega_c_rad_s:.2f} rad/s, the slowest it "
                      "flies; handed to the vehicle's LAND")
            if self.machine.abort(now, reason, EXIT_ENVELOPE) and self.progress:
                self.progress(reason)
            return
        self._limit_cycle_fallback = True
        if self.progress:
            slower = fallback.controller.position_z if vertical else fallback.controller.position_xy
            self.progress(f"warning: {what} (t = {t_flight:.1f} s) on ω_c {flown.omega_c_rad_s:.2f} rad/s: "
                          f"flying on the cautious {slower.omega_c_rad_s:.2f} rad/s")
        self._switch(fallback, 1.0)

    def _restore_learning(self) -> None:
        """A refused identification flies on the take-off config, but with ``tune_from``'s gain networks: the
        hover flew them not learning (:func:`~companion.flight.identification.without_learning`), the
        mission learns at the configured rate. The controller is rebuilt on the same bandwidths and carries
        everything over (thrust scale 1: the same thrust map)."""
        bsnn = self.tune_from.controller.bsnn
        if self.config.controller.bsnn != bsnn:
            self._switch(replace(self.config, controller=replace(self.config.controller, bsnn=bsnn)), 1.0)

    def _switch(self, config: CompanionConfig, thrust_scale: float) -> None:
        """Fly on ``config`` from the next step, its controller carrying the running one's state over
        (:meth:`~companion.control.ThrustAttitudeController.carry_from`; ``thrust_scale``: the new thrust
        map's newtons per one of the old map's at the same normalised thrust)."""
        controller = ThrustAttitudeController(config.controller, self.dt_nominal)
        controller.carry_from(self.controller, thrust_scale)
        self._use(config, controller)

    def _use(self, config: CompanionConfig, controller: ThrustAttitudeController) -> None:
        """Fly on ``config`` with ``controller`` from the next step."""
        self.config = config
        self.controller = controller
        pos = controller.position
        self._channels = (pos.x, pos.y, pos.z)
        self._nominals = tuple(ch.nominal for ch in self._channels)
        self._fold_lead_s = config.controller.response.rate_fold_lead_s  # s, for an autopilot that drops rates
        m_kg, g = config.controller.model.mass_kg, config.controller.model.gravity_m_s2
        self._hover_normalized = config.thrust_map.normalise(m_kg * g, m_kg, g)  # holds m g

    def _end(self, now: float, d: Decision) -> FlightResult | None:
        """The machine has ended. A vehicle left armed on the ground is disarmed first: asked, and after half of
        ``DISARM_WAIT_S`` forced, but only after a touchdown the telemetry confirms (:meth:`_settled_on_ground`;
        a vehicle's land detector can miss one: a landing that swings): no exit leaves an armed vehicle
        sitting on the ground."""
        if self._ending is None:
            message = d.message or ""
            if d.command == "land":  # the machine's end in flight with nothing heard back
                self._land_blind()
                message += "; the vehicle was asked to LAND"
            self._ending = (d.exit_code if d.exit_code is not None else EXIT_COMMAND_FAILED, message, now)
        code, message, since = self._ending
        tel = self.telemetry
        low = self.config.touchdown.touchdown_altitude_m
        on_ground = tel.landed or (tel.position is not None and self.mission is not None
                                   and self.mission.start[2] - tel.position.z < low)
        if not tel.armed or not on_ground or code == EXIT_OK:
            if self._disarm_asked and not tel.armed:
                message += "; disarmed on the ground"
            return self._result(code, message)
        if now - since > DISARM_WAIT_S:
            return self._result(code, message + "; the vehicle did not disarm: it is armed on the ground")
        if not self.commands.busy:
            force = now - since > 0.5 * DISARM_WAIT_S and not self._disarm_forced and self._settled_on_ground()
            name = "disarm_force" if force else "disarm"
            frames, accept = self.profile.command(name, self.link.mav, self.link.target, self.rate_hz)
            self.commands.start(name, now, frames, accept)
            self._disarm_asked = True
            if force:
                self._disarm_forced = True
                if self.progress:
                    self.progress("the vehicle stays armed on the ground after a confirmed touchdown: forcing the "
                                  "disarm")
        return None

    def _land_blind(self) -> None:
        """The vehicle's LAND, untracked, twice (a lost datagram must not leave it flying)."""
        frames, _ = self.profile.command("land", self.link.mav, self.link.target, self.rate_hz)
        for frame in frames * 2:
            self._send(frame)

    def land_on_failure(self) -> bool:
        """The shell's last act when the loop itself failed (an exception, its own or a callback's) while it
        flew the vehicle (take-off, mission, its own landing): ask the vehicle's LAND, blind, and say so; True
        when asked. The companion's stream stops with it, and ArduCopter in GUIDED_NOGPS would hover on (module
        :mod:`companion.flight.offboard`)."""
        if self.machine.phase not in FLOWN or self._ending is not None:
            return False
        try:
            self._land_blind()
        except OSError:  # the link itself failed: nothing more to do
            return False
        return True

    def _settled_on_ground(self) -> bool:
        """A confirmed touchdown, from the telemetry itself: at the start's height (within the touchdown
        altitude), still (vertical speed under 0.2 m/s) and level (tilt under 15°). Only then may a disarm be
        forced: never in the air."""
        tel, mission = self.telemetry, self.mission
        p, a = tel.position, tel.attitude
        if p is None or a is None or mission is None:
            return False
        level = tilt_rad((a.q1, a.q2, a.q3, a.q4)) < math.radians(15.0)
        return mission.start[2] - p.z < self.config.touchdown.touchdown_altitude_m and abs(p.vz) < 0.2 and level

    def _unsigned_to_a_signing_vehicle(self) -> bool:
        """The vehicle's frames came in signed while the companion signs nothing (no key): it drops ours. (Another
        system's signed frames, a ground station's that ArduPilot routes, say nothing of the vehicle.)"""
        codec = getattr(self.link, "codec", None)
        return (codec is not None and not codec.signing and self.telemetry.system_id is not None
                and self.telemetry.system_id in codec.signed_systems)

    def _result(self, code: int, message: str) -> FlightResult:
        self._restore_params()
        if code != EXIT_OK and self._unsigned_to_a_signing_vehicle():
            # a vehicle that signs its frames drops ours, unsigned: the commands went unanswered
            message = ("the vehicle signs its MAVLink frames (MAVLink 2 signing) and ignores unsigned ones: fly "
                       f"with --signing-key-file PATH ([link] signing_key_file); {message}")
            code = EXIT_CONFIG
        if self._failure is not None:  # the telemetry showed an impact or a touchdown the mission did not plan
            message = f"{self._failure}; {message}"
            if code in (EXIT_OK, EXIT_INTERRUPTED):  # never a success
                code = EXIT_MISSION_FAILED
        log = self.recorder.log()
        d = np.asarray(self._dts) if self._dts else np.zeros(1)
        flight_s = float(log["t_s"][-1] - log["t_s"][0]) if log is not None else 0.0
        n_rows = len(log["t_s"]) if log is not None else 0
        wall = self.clock.wall() - self._t_wall0
        periods = np.diff(self._send_walls) if len(self._send_walls) > 2 else None
        c = self.machine.counters
        stats = FlightStats(
            setpoints_sent=self._sent, setpoint_retransmits=self._retransmits, lockstep_ticks=self._ticks,
            achieved_loop_rate_hz=(n_rows - 1) / flight_s if flight_s > 0 else None,
            dt_p50_s=float(np.percentile(d, 50)), dt_p99_s=float(np.percentile(d, 99)),
            telemetry_gap_max_s=float(d.max()),
            loop_period_wall_p50_s=float(np.percentile(periods, 50)) if periods is not None else None,
            loop_period_wall_p99_s=float(np.percentile(periods, 99)) if periods is not None else None,
            command_retries=self.commands.total_retries, offboard_requests=c.offboard_requests,
            arm_requests=c.arm_requests, mode_changes=self.telemetry.counters.mode_changes,
            stale_telemetry_events=c.stale_events, link_losses=c.link_losses,
            foreign_messages=self.telemetry.counters.foreign_messages,
            rejected_messages=self.telemetry.counters.rejected_messages,
            touchdowns=len(self.touchdowns.events), impacts=len(self.touchdowns.impacts),
            touchdown_speed_max_m_s=max((e.speed_m_s for e in self.touchdowns.events), default=None),
            nan_events=self.controller.invalid_input_events + self.controller.nonfinite_output_events,
            imu_samples=self.telemetry.imu_samples, imu_fallback=self._imu_fallback,
            setpoint_echoes=self.echo.echoes, foreign_setpoints=self.echo.foreign_echoes,
            link_rtt_p50_s=float(np.median(self._rtts)) if self._rtts else None,
            link_rtt_max_s=max(self._rtts) if self._rtts else None, link_compensated_s=self._link_compensated_s,
            limit_cycle_s=self._limit_cycle_s, limit_cycle_fallback=self._limit_cycle_fallback,
            limit_cycle_axis=self._limit_cycle_axis,
            wall_time_s=wall, flight_time_s=flight_s, sim_speed_x=flight_s / wall if wall > 0 else None)
        if self.identification is not None and not self._identified_published:
            self._fit_identification()
            self._publish_identification()
        return FlightResult(code, message, log, stats, self._identified, self._identification_error)


_FALLBACK_PROFILE = Px4Profile()

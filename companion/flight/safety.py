"""Touchdown and impact from the telemetry itself, independent of what the vehicle says of its landed state (a
vehicle that hit the ground may report nothing useful). Pure: samples in, events out.

A touchdown is the altitude above the start coming within ``touchdown_altitude_m`` of the ground after the
vehicle has been airborne (above ``airborne_altitude_m``). Its speed is the largest downward velocity in the
``window_s`` before it and on until the descent stops (:data:`SETTLED_M_S`, or ``window_s`` after), and the
speed the last sample still descending extrapolates to at the ground (the contact falls between two samples:
:meth:`TouchdownMonitor._contact_speed`); a descent that stopped a few cm above the ground and goes on within
:data:`FOLLOW_S` is the same touchdown, at the faster of the two speeds. Above ``impact_speed_m_s`` it is an
**impact**. One during the take-off or the mission is unplanned. After a touchdown, a hop of more than
:data:`BOUNCE_M` above the touchdown altitude that comes down faster than the impact speed is an impact too (a
bounce); one that comes down softly is not counted again. The flight loop never reports an impact or an
unplanned touchdown as a success (exit 6, :data:`~companion.flight.offboard.EXIT_MISSION_FAILED`).

A **limit cycle** of the position loop (:class:`LimitCycleDetector`) is the loop asking for its tilt limit (or
the vehicle flying past it) one way and the other on the same axis, for a share of a window: the attitude loop
behind it is slower than the bandwidths assume, and the command and the vehicle have come out of phase. The
vertical loop's command at its limit one way and the other is the same on the thrust's response (a vertical
bandwidth set on a thrust lag read short), with the attitude level.
ArduPilot watches its loops for the same thing, an actuator demand slewing past a limit one way and then the
other, and lowers their gains when it does ("Limit Cycle Detection",
ardupilot.org/copter/docs/common-servo-limit-cycle-detection.html; ``libraries/Filter/SlewLimiter.cpp``: N
exceedances of each sign within a window, so that one spike from a mode change does not count). Here the sign
of the command at its limit stands for the slew: a loop whose bandwidth is too fast behind a slow vehicle
swings between the limits (the zoo's heavy_550 on the defaults, offline: at its 35° limit both ways for 10-20
% of a 3 s window, within 3-14 s of the start), while no flight of the zoo on the defaults or identified came
within 6° of it (28.7° the largest tilt asked; the largest flown 32°, px4_330 in turbulence, offline over 5
seeds, so no axis past 35°). The slew itself separates them less well (docs/controller.md, "A loop too fast
for its vehicle"). The flight loop falls back to the cautious bandwidths
(:func:`~companion.flight.identification.cautious`) when it trips, and hands a second trip to the vehicle's
LAND. The vertical's share of the window is counted apart from the tilt's, so the tilt's verdicts are what
they were: offline over the zoo (every vehicle, scenario and kind, on the defaults and identified, 5 seeds,
1080 flights) it trips in the same 84 flights as the tilt alone did, all heavy_550's on the defaults, 30 of
them sooner on the vertical.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from mavlink_bridge.common.schema import param

__all__ = ["TouchdownConfig", "TouchdownMonitor", "Touchdown", "LimitCycleConfig", "LimitCycleDetector",
           "AT_LIMIT_FRACTION", "BOUNCE_M", "SETTLED_M_S", "CONTACT_FIT_S", "CONTACT_HEIGHT_NOISE_M",
           "FREE_FALL_M_S2", "FOLLOW_S"]


SETTLED_M_S = 0.2
"""m/s of descent below which a touchdown's descent has stopped (the ground reached): its speed is taken up
to there, or ``window_s`` after the touchdown altitude was crossed."""
BOUNCE_M = 0.02
"""m above the touchdown altitude that re-arms the impact check after a touchdown without the vehicle being
airborne again: heavy_550 landing on the defaults with the limit-cycle guard off bounced 6, 5 and 11 cm and came
down from the last at 1.21 m/s on the SITL's truth, which the companion, waiting for 0.5 m, never saw (exit 0;
``configs/campaigns/zoo_mavlink_limit_cycle.toml``). 2 cm is seven times the zoo's 3 mm of position noise."""


CONTACT_FIT_S = 0.05
"""s of descent before the last sample still descending whose slope is the acceleration the contact speed is
extrapolated with (:meth:`TouchdownMonitor._contact_speed`): six samples of a 100 Hz LOCAL_POSITION_NED, two of
a 30 Hz one."""
CONTACT_HEIGHT_NOISE_M = 0.01
"""m added to the last descending sample's height above the ground before it bounds the fall still to come:
about three standard deviations of the zoo's 3 mm of position noise, which puts a vehicle a few mm from the
ground at or below it."""
FOLLOW_S = 4.0
"""s after a touchdown's descent stopped within which a descent again (at :data:`SETTLED_M_S` or more, below
the touchdown altitude + :data:`BOUNCE_M`) is still its contact, the stop having come a few cm above the
ground. The companion's own landing is minimum-jerk to the ground (``Mission.descent_from``): from 2 m at
0.5 m/s its last 8 cm take 1.2 s as planned, racer_250's 1.1 s behind the SITL; the vehicle's LAND is faster
(PX4's MPC_LAND_SPEED 0.7 m/s by default, ArduCopter's LAND_SPEED 30 cm/s at the least). A vehicle held
above the ground longer is not landing."""
FREE_FALL_M_S2 = 9.81
"""m/s²: no descent speeds up faster than free fall, the rotors pushing only up (drag neglected)."""


@dataclass(frozen=True, slots=True)
class TouchdownConfig:
    """Thresholds of touchdown and impact detection (module docstring)."""

    impact_speed_m_s: float = param(1.2, unit="m/s", gt=0.0, max=20.0,
                                    doc="a touchdown faster than this is an impact (LAND descends at 0.5-0.7)")
    touchdown_altitude_m: float = param(0.08, unit="m", gt=0.0, max=2.0)
    airborne_altitude_m: float = param(0.5, unit="m", gt=0.0, max=50.0)
    window_s: float = param(0.4, unit="s", gt=0.0, max=5.0, doc="how far back the touchdown speed is taken")


@dataclass(frozen=True, slots=True)
class Touchdown:
    """A touchdown seen in the telemetry: when (vehicle time, s), how fast (m/s, down), and whether it was
    an impact."""

    t_s: float
    speed_m_s: float
    impact: bool


class TouchdownMonitor:
    """Feed it every new position (vehicle time s, altitude above the start m, NED vertical speed m/s);
    :attr:`events` holds the touchdowns counted, each with the fastest contact seen of it so far."""

    def __init__(self, config: TouchdownConfig, ground_altitude_m: float = 0.0) -> None:
        self.config = config
        self.ground = ground_altitude_m
        self.airborne = False
        self.hopped = False  # off the ground by more than BOUNCE_M, not airborne: a bounce or a failed climb
        self.events: list[Touchdown] = []
        self._recent: deque[tuple[float, float]] = deque()
        # (t s, speed so far m/s, airborne before, the rest of a descent that stopped above the ground)
        self._pending: tuple[float, float, bool, bool] | None = None
        self._following_since: float | None = None  # a touchdown that stopped above the ground: when (s)
        self._before: deque[tuple[float, float, float]] = deque()  # (t s, height m, vz m/s), CONTACT_FIT_S

    def update(self, t_s: float, altitude_m: float, vz_ned_m_s: float) -> Touchdown | None:
        """A touchdown after the vehicle was airborne, or an impact after a hop below the airborne height
        (a landing that bounces: :data:`BOUNCE_M`), once the descent that brought it has stopped; a touchdown
        counted before, again, when the rest of its descent (:data:`FOLLOW_S`) has made it an impact; None
        otherwise."""
        event = self._update(t_s, altitude_m, vz_ned_m_s)
        before = self._before
        if before and t_s < before[-1][0]:  # time went back (a reboot): those samples fit nothing now
            before.clear()
        before.append((t_s, altitude_m - self.ground, vz_ned_m_s))
        while before[0][0] < t_s - CONTACT_FIT_S:
            before.popleft()
        return event

    def _update(self, t_s: float, altitude_m: float, vz_ned_m_s: float) -> Touchdown | None:
        c = self.config
        recent = self._recent
        recent.append((t_s, vz_ned_m_s))
        while recent and recent[0][0] < t_s - c.window_s:
            recent.popleft()
        height = altitude_m - self.ground
        event = None
        if self._pending is not None:
            t0, speed, was_airborne, follows = self._pending
            speed = max(speed, vz_ned_m_s)
            if vz_ned_m_s >= SETTLED_M_S and t_s - t0 < c.window_s and height <= c.touchdown_altitude_m + BOUNCE_M:
                self._pending = (t0, speed, was_airborne, follows)
                return None
            self._pending = None
            if vz_ned_m_s < SETTLED_M_S:  # stopped: the contact came after the last sample still descending
                speed = max(speed, self._contact_speed(t_s))
            event = self._follow_up(speed) if follows else self._touchdown(t0, speed, was_airborne)
            if height <= c.touchdown_altitude_m + BOUNCE_M and not follows:
                # the descent has stopped, but maybe above the ground (a slow last approach, or a vehicle held
                # a few cm up): for FOLLOW_S the rest of the way down is this touchdown's contact, and it may
                # come faster. racer_250 behind the SITL came down its last 8 cm in 1.1 s at 0.12-0.03 m/s
                # and fell the last centimetre, meeting the ground at 0.28 m/s on the truth, read 0.17 m/s at
                # 8 cm; 8 cm of free fall is 1.25 m/s
                self._following_since = t0
        if height > c.airborne_altitude_m:
            self.airborne, self.hopped = True, False
            self._following_since = None
        elif height > c.touchdown_altitude_m + BOUNCE_M:
            self.hopped = True
            self._following_since = None
        elif self._following_since is not None and event is None and self._pending is None:
            if t_s - self._following_since > FOLLOW_S:
                self._following_since = None  # on the ground, or held above it too long to be landing
            elif vz_ned_m_s >= SETTLED_M_S:
                self._pending = (t_s, vz_ned_m_s, False, True)
        elif height < c.touchdown_altitude_m and (self.airborne or self.hopped) and event is None:
            # the speed is the fastest of the window before and of the descent on until it stops: a fall
            # still gains speed below the touchdown altitude (heavy_550's last bounce read 0.67 m/s at 8 cm,
            # 1.17 m/s at the ground in the same telemetry; the SITL's truth 1.21 m/s)
            self._pending = (t_s, max(v for _, v in recent), self.airborne, False)
            self._following_since = None
            self.airborne = self.hopped = False
        return event

    def _contact_speed(self, t_s: float) -> float:
        """The fastest the vehicle can have met the ground (m/s, down) between the last sample still
        descending (speed v, height h above the ground) and this one at ``t_s``, at rest: the descent's
        acceleration a (the least-squares slope of the samples :data:`CONTACT_FIT_S` up to the last, within
        [0, g]: the rotors push only up) held on, bounded both by the time, ``v + a (t - t_last)``, and by the
        height left, ``sqrt(v² + 2 a (h + CONTACT_HEIGHT_NOISE_M))``. v alone where the descent was not
        speeding up (a landing) or a single sample was there to fit; 0 with none."""
        fit = self._before
        if not fit:
            return 0.0
        t_last, height_last, v_last = fit[-1]
        n = len(fit)
        t_mean = sum(s[0] for s in fit) / n
        v_mean = sum(s[2] for s in fit) / n
        spread = sum((s[0] - t_mean) ** 2 for s in fit)
        if not spread > 0.0:
            return v_last
        slope = sum((s[0] - t_mean) * (s[2] - v_mean) for s in fit) / spread
        accel = min(max(slope, 0.0), FREE_FALL_M_S2)
        by_time = v_last + accel * max(t_s - t_last, 0.0)
        by_height = math.sqrt(v_last * v_last + 2.0 * accel * (max(height_last, 0.0) + CONTACT_HEIGHT_NOISE_M))
        return min(by_time, by_height)

    def _follow_up(self, speed_m_s: float) -> Touchdown | None:
        """The rest of a descent that stopped above the ground came down at ``speed_m_s``: the touchdown it
        ends takes that speed if faster, and is returned if that makes it an impact it was not."""
        if not self.events:
            return self._touchdown(self._following_since or 0.0, speed_m_s, False)
        last = self.events[-1]
        if speed_m_s <= last.speed_m_s:
            return None
        updated = Touchdown(last.t_s, speed_m_s, last.impact or speed_m_s > self.config.impact_speed_m_s)
        self.events[-1] = updated
        return updated if updated.impact and not last.impact else None

    def _touchdown(self, t_s: float, speed_m_s: float, was_airborne: bool) -> Touchdown | None:
        impact = speed_m_s > self.config.impact_speed_m_s
        if not was_airborne and not impact:
            return None  # a bounce that came down softly: the touchdown it follows was counted
        event = Touchdown(t_s, speed_m_s, impact)
        self.events.append(event)
        return event

    @property
    def impacts(self) -> list[Touchdown]:
        return [e for e in self.events if e.impact]


AT_LIMIT_FRACTION = 0.95
"""A roll or pitch asked within 5 % of the tilt limit (1.75° of 35°) counts as at the limit: the attitude
reference model (``attitude_reference_rad_s``) shapes the position loop's clipped command, so the setpoint
approaches the limit without reaching it to the bit."""

SWING_SHARE = 1.0
"""How far (a share of the limit) the vertical demand must leave a limit before it counts as reaching it again: a
visit to the upward limit counts again only after the demand has come down to −0.05 or below (the other side
of hover), not for ripple near the limit, nor a loop that holds it while climbing."""

ONE_SIDED_VISITS = 3
"""Visits to one vertical limit in one window, each after a swing of :data:`SWING_SHARE`, that count as a swing
at one limit: heavy_550 carrying its payload on a vertical loop too fast for its thrust (offline, ``ladrc``)
swings its demand between +1 and −0.45 at 0.9 Hz, 3 visits in every 3 s window, and never reaches −1: the
payload's weight, held in ξ̂, moves the swing's middle up. One step of the payload or the climb is one visit."""


@dataclass(frozen=True, slots=True)
class LimitCycleConfig:
    """When the position loop counts as limit-cycling (module docstring; :class:`LimitCycleDetector`)."""

    enabled: bool = param(True, doc="fall back to the cautious bandwidths on a limit cycle, land on a second")
    window_s: float = param(3.0, unit="s", gt=0.0, max=30.0, doc="how far back the limit's share is taken")
    at_limit_fraction: float = param(0.10, gt=0.0, max=1.0,
                                     doc="share of the window with roll or pitch asked at the tilt limit (or "
                                         "the vertical command at its own), the same axis at both signs within it")


class LimitCycleDetector:
    """Feed it every setpoint of the position loop (vehicle or flight time s; the roll and pitch asked, rad,
    the ``(φ*, θ*)`` of eq. 7's inversion in the heading frame; the roll and pitch measured then, Z-Y-X
    Euler angles of the vehicle's attitude, the same frame; and the vertical command as a signed share of its
    limit, :attr:`~companion.control.position.PositionStage.vertical_demand`); :meth:`update` is True once a
    full window holds the limit at ``at_limit_fraction`` of its samples with one axis at both signs, and
    :attr:`axis` then says which swings (the tilt and the vertical each on its own share).

    A tilt axis is at the limit when it is asked within :data:`AT_LIMIT_FRACTION` of the tilt limit, or
    measured past the limit itself: the vehicle swinging beyond what it can be asked is the same cycle, with
    the position loop's command just inside the band (heavy_550 under ``pid`` with the payload step, offline:
    asked ±30-34°, tilted to 43°). The vertical axis is at its limit when its demand is within
    :data:`AT_LIMIT_FRACTION` of ±1: a vertical loop too fast for the vehicle's thrust response swings between
    its acceleration limits with the attitude level (heavy_550 tuned on a thrust lag read 0.6 of the truth,
    offline in calm air: the thrust between 0.39 and 1.61 of the weight, the z channel's ``±accel_limit``,
    the tilt never near its limit). A swing around a steady load reaches one limit only: the vertical axis
    also swings when its demand visits one limit :data:`ONE_SIDED_VISITS` times in the window, leaving it
    by :data:`SWING_SHARE` between visits. :meth:`reset` starts a new window (after a change of
    bandwidths). Pure: samples in, a verdict out."""

    def __init__(self, config: LimitCycleConfig, tilt_max_rad: float) -> None:
        self.config = config
        self.limit_rad = AT_LIMIT_FRACTION * tilt_max_rad
        self.measured_limit_rad = tilt_max_rad
        self.count_measured = True
        self._samples: deque[tuple[float, int, int, int]] = deque()  # (t s, roll's, pitch's, vertical's sign)
        self._counts = [0] * 6  # samples in the window at the limit: roll +, -, pitch +, -, vertical +, -
        self._at_limit = [0, 0]  # samples in the window with roll or pitch at the limit, with the vertical
        self._since_s: float | None = None  # the first sample since the last reset
        self._visits: deque[tuple[float, int]] = deque()  # (t s, 0 up / 1 down): the vertical demand reached a limit
        self._left = [True, True]  # the demand has left the upward, the downward limit by SWING_SHARE since its visit
        self.axis = ""  # what the last verdict found swinging: "tilt", "vertical" or "tilt and vertical"

    def _sign(self, asked_rad: float, measured_rad: float) -> int:
        """+1 or -1 for an axis at the limit that way (asked, else measured), 0 if not or not finite."""
        if math.isfinite(asked_rad) and abs(asked_rad) >= self.limit_rad:
            return 1 if asked_rad > 0.0 else -1
        if self.count_measured and math.isfinite(measured_rad) and abs(measured_rad) >= self.measured_limit_rad:
            return 1 if measured_rad > 0.0 else -1
        return 0

    def _count(self, signs: tuple[int, int, int], step: int) -> None:
        c = self._counts
        for i, sign in enumerate(signs):
            if sign:
                c[2 * i if sign > 0 else 2 * i + 1] += step
        if signs[0] or signs[1]:
            self._at_limit[0] += step
        if signs[2]:
            self._at_limit[1] += step

    def reset(self, *, count_measured: bool | None = None) -> None:
        """A new window. ``count_measured=False``: from now on the command alone counts, not the attitude
        measured (after a fallback the vehicle's swing takes seconds to die out, and it is the previous
        loop's: heavy_550's weak motor, offline, tripped again at the first full window after the fallback
        on the attitude alone, while the cautious loop's command stayed inside the band)."""
        if count_measured is not None:
            self.count_measured = count_measured
        self._samples.clear()
        self._counts = [0] * 6
        self._at_limit = [0, 0]
        self._since_s = None
        self._visits.clear()
        self._left = [True, True]

    def _visit(self, t_s: float, demand: float) -> None:
        """Count a visit of the vertical demand to a limit it has left by :data:`SWING_SHARE` since the last."""
        if not math.isfinite(demand):
            return
        for side, d in ((0, demand), (1, -demand)):  # d: the demand towards that side's limit
            if d >= AT_LIMIT_FRACTION and self._left[side]:
                self._visits.append((t_s, side))
                self._left[side] = False
            elif d <= AT_LIMIT_FRACTION - SWING_SHARE:
                self._left[side] = True

    def update(self, t_s: float, roll_ref_rad: float, pitch_ref_rad: float,
               roll_rad: float = math.nan, pitch_rad: float = math.nan, vertical_demand: float = 0.0) -> bool:
        """One setpoint (and the attitude measured with it, if known); True while the window shows a limit
        cycle. A non-finite angle or demand counts as none."""
        if not self.config.enabled or not math.isfinite(t_s):
            return False
        samples = self._samples
        if samples and t_s < samples[-1][0]:  # time went back: a new window
            self.reset()
        vertical = (0 if not math.isfinite(vertical_demand) or abs(vertical_demand) < AT_LIMIT_FRACTION
                    else (1 if vertical_demand > 0.0 else -1))
        signs = (self._sign(roll_ref_rad, roll_rad), self._sign(pitch_ref_rad, pitch_rad), vertical)
        samples.append((t_s, *signs))
        self._count(signs, 1)
        self._visit(t_s, vertical_demand)
        if self._since_s is None:
            self._since_s = t_s
        window = self.config.window_s
        while samples[0][0] < t_s - window:
            _, r, p, v = samples.popleft()
            self._count((r, p, v), -1)
        visits = self._visits
        while visits and visits[0][0] < t_s - window:
            visits.popleft()
        if t_s - self._since_s < window:  # not a full window yet
            return False
        c, share = self._counts, self.config.at_limit_fraction * len(samples)
        tilt = ((c[0] > 0 and c[1] > 0) or (c[2] > 0 and c[3] > 0)) and self._at_limit[0] >= share
        up = sum(1 for _, side in visits if side == 0)
        swung = (c[4] > 0 and c[5] > 0) or up >= ONE_SIDED_VISITS or len(visits) - up >= ONE_SIDED_VISITS
        vertical = swung and self._at_limit[1] >= share  # the tilt's share apart: its own
        if not (tilt or vertical):
            return False
        self.axis = "tilt and vertical" if tilt and vertical else ("tilt" if tilt else "vertical")
        return True

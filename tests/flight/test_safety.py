"""The limit-cycle guard on its own (:class:`companion.flight.safety.LimitCycleDetector`, pure), the
fallback it leads to (:func:`companion.flight.identification.limit_cycle_fallback`), and the touchdown
monitor's bounces."""
from __future__ import annotations

import dataclasses
import math

import pytest

from companion.config import load_companion
from companion.flight.identification import cautious, limit_cycle_fallback
from companion.flight.safety import (
    AT_LIMIT_FRACTION,
    FOLLOW_S,
    LimitCycleConfig,
    LimitCycleDetector,
    Touchdown,
    TouchdownConfig,
    TouchdownMonitor,
)
from mavlink_bridge.common.configfile import ConfigError, load

TILT_MAX_RAD = math.radians(35.0)
DT_S = 0.01


def _first_trip(detector: LimitCycleDetector, roll_pitch: list[tuple[float, float]]) -> float | None:
    for k, (roll, pitch) in enumerate(roll_pitch):
        if detector.update(k * DT_S, roll, pitch):
            return k * DT_S
    return None


def _swing(amplitude_rad: float, period_s: float, seconds: float, axis: int = 1) -> list[tuple[float, float]]:
    """One axis swinging at ``amplitude_rad``, clipped at the tilt limit as the position loop clips it."""
    out = []
    for k in range(int(seconds / DT_S)):
        a = max(-TILT_MAX_RAD, min(TILT_MAX_RAD, amplitude_rad * math.sin(2 * math.pi * k * DT_S / period_s)))
        out.append((a, 0.0) if axis == 0 else (0.0, a))
    return out


@pytest.mark.parametrize("axis", [0, 1])
def test_a_loop_swinging_between_its_tilt_limits_trips_once_a_window_is_full(axis):
    """Driven past the limit both ways (twice the limit's amplitude: at the limit a third of the time), on
    either axis: tripped at the first full window, 3 s, not before."""
    detector = LimitCycleDetector(LimitCycleConfig(), TILT_MAX_RAD)
    t = _first_trip(detector, _swing(2.0 * TILT_MAX_RAD, 1.5, 10.0, axis))
    assert t == pytest.approx(3.0, abs=1.5 * DT_S)


def test_a_one_sided_limit_a_small_swing_and_a_single_spike_are_not_a_limit_cycle():
    """A wind the loop leans into at its limit (one sign only), a swing that stays inside the limit, and one
    excursion each way (a mode change's spike) under the window's share: none trips."""
    config = LimitCycleConfig()
    one_sided = [(0.0, TILT_MAX_RAD)] * 1000
    assert _first_trip(LimitCycleDetector(config, TILT_MAX_RAD), one_sided) is None
    inside = _swing(0.9 * AT_LIMIT_FRACTION * TILT_MAX_RAD, 1.0, 10.0)
    assert _first_trip(LimitCycleDetector(config, TILT_MAX_RAD), inside) is None
    spike = [(0.0, 0.0)] * 500 + [(0.0, TILT_MAX_RAD)] * 10 + [(0.0, -TILT_MAX_RAD)] * 10 + [(0.0, 0.0)] * 500
    assert _first_trip(LimitCycleDetector(config, TILT_MAX_RAD), spike) is None
    # the same excursions, longer: 0.2 s each way is 13 % of a 3 s window
    longer = [(0.0, 0.0)] * 500 + [(0.0, TILT_MAX_RAD)] * 20 + [(0.0, -TILT_MAX_RAD)] * 20 + [(0.0, 0.0)] * 500
    assert _first_trip(LimitCycleDetector(config, TILT_MAX_RAD), longer) is not None


def test_a_vehicle_swinging_past_the_limit_while_asked_inside_it_is_a_limit_cycle():
    """heavy_550 under ``pid`` with the payload step tilted to 43° while its position loop asked ±30-34°, just
    inside the 5 % band: measured past the limit both ways it is the same cycle and trips; measured past it
    one way (leaning into a gust), or within it both ways, it does not; a measured NaN counts as none."""
    config = LimitCycleConfig()
    asked = _swing(0.9 * AT_LIMIT_FRACTION * TILT_MAX_RAD, 1.6, 10.0)  # inside the band
    flown = _swing(1.25 * TILT_MAX_RAD, 1.6, 10.0)  # the vehicle overshooting it: past 35° both ways
    both = [(*a, *f) for a, f in zip(asked, flown, strict=True)]
    assert _first_trip(LimitCycleDetector(config, TILT_MAX_RAD), asked) is None
    detector = LimitCycleDetector(config, TILT_MAX_RAD)
    trips = [k * DT_S for k, sample in enumerate(both) if detector.update(k * DT_S, *sample)]
    assert trips and trips[0] == pytest.approx(3.0, abs=1.5 * DT_S)
    one_way = [(*a, f[0], max(f[1], 0.0)) for a, f in zip(asked, flown, strict=True)]
    within = [(*a, f[0], 0.97 * TILT_MAX_RAD * math.copysign(1.0, f[1])) for a, f in zip(asked, flown, strict=True)]
    nan = [(*a, math.nan, math.nan) for a in asked]
    for samples in (one_way, within, nan):
        detector = LimitCycleDetector(config, TILT_MAX_RAD)
        assert not any(detector.update(k * DT_S, *sample) for k, sample in enumerate(samples))
    # after a fallback the vehicle's swing is the previous loop's: the command alone counts from then on
    detector = LimitCycleDetector(config, TILT_MAX_RAD)
    detector.reset(count_measured=False)
    assert not any(detector.update(k * DT_S, *sample) for k, sample in enumerate(both))
    asked_limit = [(*a, *f) for a, f in zip(_swing(2.0 * TILT_MAX_RAD, 1.5, 10.0), flown, strict=True)]
    detector.reset()  # count_measured as it was (False)
    trips = [k * DT_S for k, sample in enumerate(asked_limit) if detector.update(k * DT_S, *sample)]
    assert trips and trips[0] == pytest.approx(3.0, abs=1.5 * DT_S) and not detector.count_measured


def _vertical_trips(demands: list[float], tilt: list[tuple[float, float]] | None = None) -> list[tuple[float, str]]:
    """(time s, axis) of every step the guard reports a limit cycle, fed level setpoints (or ``tilt``'s) and
    the vertical loop's demands."""
    detector = LimitCycleDetector(LimitCycleConfig(), TILT_MAX_RAD)
    tilt = tilt or [(0.0, 0.0)] * len(demands)
    return [(k * DT_S, detector.axis) for k, (d, (roll, pitch)) in enumerate(zip(demands, tilt, strict=True))
            if detector.update(k * DT_S, roll, pitch, vertical_demand=d)]


def test_a_vertical_loop_swinging_between_its_thrust_limits_trips_with_the_attitude_level():
    """heavy_550's vertical loop tuned on a thrust lag read 0.6 of the truth, offline: the thrust between 0.39
    and 1.61 of the weight (the z channel's ±6 m/s²) at about 1 Hz while the roll and pitch stay level. The
    demand at ±1 both ways trips at the first full window and says "vertical"; a climb or a payload held at
    the upward limit alone, a swing inside the band, one short excursion each way, and non-finite demands do
    not. The tilt's share and the vertical's are each their own: half the tenth on each does not trip."""
    swing = [max(-1.0, min(1.0, 2.0 * math.sin(2 * math.pi * k * DT_S / 0.9))) for k in range(1000)]
    trips = _vertical_trips(swing)
    assert trips and trips[0][0] == pytest.approx(3.0, abs=1.5 * DT_S) and trips[0][1] == "vertical", trips[:1]
    assert not _vertical_trips([1.0] * 1000)  # the most upward it may ask, held: a climb, a heavy payload
    assert not _vertical_trips([0.9 * AT_LIMIT_FRACTION * math.sin(2 * math.pi * k * DT_S) for k in range(1000)])
    spike = [0.0] * 500 + [1.0] * 10 + [-1.0] * 10 + [0.0] * 500
    assert not _vertical_trips(spike)
    assert not _vertical_trips([math.nan] * 1000) and not _vertical_trips([math.inf, -math.inf] * 500)
    # 6 % of each window on the tilt (roll both ways) and 6 % on the vertical: neither share is a tenth
    k_of = [k % 100 for k in range(1000)]
    roll = [(TILT_MAX_RAD if k < 3 else (-TILT_MAX_RAD if k < 6 else 0.0), 0.0) for k in k_of]
    vertical = [1.0 if 50 <= k < 53 else (-1.0 if 53 <= k < 56 else 0.0) for k in k_of]
    assert not _vertical_trips(vertical, roll)
    both = _vertical_trips(swing, _swing(2.0 * TILT_MAX_RAD, 1.5, 10.0))
    assert both and both[0][1] == "tilt and vertical"


def test_a_vertical_swing_around_a_steady_load_reaches_one_limit_and_trips():
    """heavy_550 carrying its payload on the vertical loop tuned on a thrust lag read short, offline (``ladrc``):
    the payload's weight in ξ̂ moves the swing's middle up, and the demand swings between +1 and −0.45 at 0.9
    Hz, never at −1. Three visits to the upward limit in a window, each after the demand came down past −0.05,
    trip on the vertical (the first full window, the third visit in it). Ripple at the limit (+1 to +0.2),
    one step held at the limit, two visits in a window, and the same swing mirrored below the hover do what
    they should: the mirror trips, the others do not."""
    def swing(low: float, period_s: float) -> list[float]:
        mid, half = (1.3 + low) / 2.0, (1.3 - low) / 2.0  # from low to 1.3, clipped: at +1 a while each cycle
        return [min(1.0, mid + half * math.sin(2 * math.pi * k * DT_S / period_s)) for k in range(1000)]

    trips = _vertical_trips(swing(-0.45, 1.1))
    assert trips and trips[0][1] == "vertical" and trips[0][0] == pytest.approx(3.0, abs=1.5 * DT_S), trips[:1]
    mirrored = _vertical_trips([-d for d in swing(-0.45, 1.1)])
    assert mirrored and mirrored[0][1] == "vertical"
    assert not _vertical_trips(swing(0.2, 1.1))  # never left the limit by a whole share: ripple, not a swing
    assert not _vertical_trips(swing(-0.45, 1.6))  # two visits in each 3 s window
    step = [0.0] * 500 + [1.0] * 80 + [-0.4] * 60 + [0.0] * 360  # a payload picked up: one visit, one overshoot
    assert not _vertical_trips(step)


def test_the_vertical_fallback_is_the_cautious_vertical_loop_and_there_is_none_below_it():
    """A vertical limit cycle falls back when the cautious vertical loop is slower than the one flown, whatever
    the horizontal one: heavy_550 identified flies the cautious horizontal bandwidths already (nothing slower
    for a tilt swing) but a faster vertical loop than the cautious one; tuned to the cautious vertical loop or
    below, there is none (the vehicle's LAND)."""
    defaults = load_companion(None)
    slow = cautious(defaults)
    c = slow.controller
    fast_z = dataclasses.replace(slow, controller=dataclasses.replace(
        c, position_z=dataclasses.replace(c.position_z, omega_c_rad_s=1.7 * c.position_z.omega_c_rad_s)))
    assert limit_cycle_fallback(fast_z) is None  # its horizontal loop is the cautious one
    fallback = limit_cycle_fallback(fast_z, vertical=True)
    assert fallback is not None
    assert fallback.controller.position_z.omega_c_rad_s == pytest.approx(c.position_z.omega_c_rad_s)
    assert limit_cycle_fallback(slow, vertical=True) is None
    assert limit_cycle_fallback(defaults, vertical=True) is not None  # the defaults' ω_c_z 3 against 1.86


def test_nonfinite_angles_count_as_none_time_going_back_restarts_and_disabled_never_trips():
    swing = _swing(2.0 * TILT_MAX_RAD, 1.5, 10.0)
    nan = [(math.nan, math.nan)] * 1000
    assert _first_trip(LimitCycleDetector(LimitCycleConfig(), TILT_MAX_RAD), nan) is None
    assert _first_trip(LimitCycleDetector(LimitCycleConfig(enabled=False), TILT_MAX_RAD), swing) is None
    detector = LimitCycleDetector(LimitCycleConfig(), TILT_MAX_RAD)
    for k in range(250):  # 2.5 s of the swing, then the clock restarts: a new window, 3 s from there
        assert not detector.update(k * DT_S, *swing[k])
    assert _first_trip(detector, swing) == pytest.approx(3.0, abs=1.5 * DT_S)
    detector.reset()
    assert not detector.update(0.0, *swing[0])


def test_the_fallback_is_the_cautious_loop_and_there_is_none_below_it():
    """The defaults fall back to :func:`cautious` (slower), with the measured round trip split each way; a
    cautious flight has nothing slower and gets ``None`` (the vehicle's LAND)."""
    defaults = load_companion(None)
    fallback = limit_cycle_fallback(defaults, 0.08)
    assert fallback is not None
    assert fallback.controller.position_xy.omega_c_rad_s < 0.5 * defaults.controller.position_xy.omega_c_rad_s
    assert fallback.controller.response.setpoint_delay_s == pytest.approx(0.04)
    assert fallback.thrust_map == defaults.thrust_map and fallback.controller.bsnn == defaults.controller.bsnn
    assert limit_cycle_fallback(cautious(defaults)) is None
    assert limit_cycle_fallback(fallback) is None


@pytest.mark.parametrize("key, value, reason", [("window_s", "-1.0", "window_s"), ("at_limit_fraction", "1.5",
                                                                                  "at_limit_fraction"),
                                                ("enabled", "\"yes\"", "enabled")])
def test_a_bad_limit_cycle_section_names_the_file_and_the_key(tmp_path, key, value, reason):
    path = tmp_path / "bad.toml"
    path.write_text(f"{key} = {value}\n")
    with pytest.raises(ConfigError) as err:
        load(LimitCycleConfig, path)
    assert str(path) in str(err.value) and reason in str(err.value)


def test_the_guard_is_on_in_the_defaults():
    assert dataclasses.asdict(load_companion(None).limit_cycle) == {"enabled": True, "window_s": 3.0,
                                                                   "at_limit_fraction": 0.10}


def _descend(monitor: TouchdownMonitor, t_s: float, from_m: float, to_m: float, speed_m_s: float,
             dt_s: float = 0.01) -> tuple[float, list[Touchdown]]:
    """Feed a straight climb (``speed_m_s`` < 0) or descent (> 0, NED) from ``from_m`` to ``to_m`` above the
    start, a descent then stopped there (one sample at rest: the ground); the time it ends at and the
    events."""
    events, h = [], from_m
    while (h > to_m) if speed_m_s > 0 else (h < to_m):
        h -= speed_m_s * dt_s
        t_s += dt_s
        event = monitor.update(t_s, h, speed_m_s)
        if event is not None:
            events.append(event)
    if speed_m_s > 0:
        t_s += dt_s
        event = monitor.update(t_s, to_m, 0.0)
        if event is not None:
            events.append(event)
    return t_s, events


def test_a_landing_that_bounces_and_comes_down_hard_is_an_impact_and_a_soft_bounce_is_not_counted():
    """The SITL's truth read heavy_550 landing at 0.9 m/s, bouncing 6, 5 and 11 cm and hitting at 1.21 m/s from
    the last; waiting for 0.5 m before it counted another touchdown, the companion saw the first alone and
    said exit 0. Now a hop above the touchdown altitude + 2 cm re-arms the impact check: a hard second contact
    is an impact, a soft one not another touchdown, and a vehicle sitting on the ground in 3 mm of noise
    never re-arms it. The speed is the fall's own down to the ground, not the one it had at the touchdown
    altitude (there the same telemetry read 0.67 m/s, 1.17 at its last sample falling)."""
    config = TouchdownConfig()
    monitor = TouchdownMonitor(config)
    t, first = _descend(monitor, 0.0, 2.0, 0.0, 0.9)
    assert [e.impact for e in first] == [False] and first[0].speed_m_s == pytest.approx(0.9)
    t, _ = _descend(monitor, t, 0.0, 0.06, -0.5)  # a 6 cm bounce: under the touchdown altitude + 2 cm
    t, low = _descend(monitor, t, 0.06, 0.0, 0.6)
    t, _ = _descend(monitor, t, 0.0, 0.11, -0.5)  # 11 cm
    t, soft = _descend(monitor, t, 0.11, 0.0, 0.5)
    assert low == [] and soft == []
    t, _ = _descend(monitor, t, 0.0, 0.11, -0.5)
    t, hard = _descend(monitor, t, 0.11, 0.0, 1.3)
    assert [(e.impact, e.speed_m_s) for e in hard] == [(True, pytest.approx(1.3))]
    assert len(monitor.events) == 2 and len(monitor.impacts) == 1
    still = TouchdownMonitor(config)
    for k in range(2000):  # on the ground, the position's noise (3 mm) and a descent rate noise of 2 m/s
        assert still.update(0.01 * k, 0.003 * math.sin(1.7 * k), 2.0 * math.sin(0.9 * k)) is None


def test_a_fall_still_gaining_speed_below_the_touchdown_altitude_is_judged_at_the_ground():
    """Down at 0.6 m/s to the touchdown altitude (0.08 m), then falling at 9 m/s²: the ground is reached at
    1.32 m/s, an impact that the speed at 8 cm (0.6 m/s) would have called soft; judged once the descent
    has stopped, not before."""
    monitor = TouchdownMonitor(TouchdownConfig())
    t, h, v = 0.0, 2.0, 0.6
    while h > 0.08:  # down at 0.6 m/s to the touchdown altitude
        t, h = t + 0.01, h - 0.006
        assert monitor.update(t, h, 0.6) is None
    while h > 0.0:  # then accelerating at 9 m/s² to the ground
        t, v = t + 0.01, v + 0.09
        h -= v * 0.01
        e = monitor.update(t, max(h, 0.0), v)
        assert e is None  # not before the descent has stopped
    e = monitor.update(t + 0.01, 0.0, 0.0)
    # the contact came between the last sample still falling and the one at rest: at most 10 ms more at 9 m/s²
    assert e is not None and e.impact and v > 1.2 and v <= e.speed_m_s <= v + 0.09 + 1e-9


HEAVY_550_LAST_BOUNCE = [  # (time_boot_ms, height above the start m, vz NED m/s), its LOCAL_POSITION_NED
    (42710, 0.0975, -0.284), (42722, 0.1037, -0.235), (42730, 0.1044, -0.229), (42740, 0.1073, -0.193),
    (42752, 0.1041, -0.148), (42762, 0.1122, -0.105), (42770, 0.1106, -0.070), (42782, 0.1065, -0.005),
    (42790, 0.1148, 0.040), (42800, 0.1067, 0.129), (42810, 0.1044, 0.172), (42822, 0.1009, 0.256),
    (42830, 0.1047, 0.306), (42840, 0.0987, 0.366), (42852, 0.0944, 0.475), (42860, 0.0915, 0.531),
    (42870, 0.0811, 0.571), (42882, 0.0762, 0.670), (42890, 0.0745, 0.722), (42902, 0.0666, 0.814),
    (42910, 0.0533, 0.864), (42920, 0.0449, 0.922), (42932, 0.0359, 0.994), (42942, 0.0229, 1.071),
    (42950, 0.0190, 1.121), (42960, 0.0026, 1.166), (42972, -0.0040, -0.003), (42984, 0.0005, -0.007),
    (42992, -0.0062, 0.005)]


def test_the_contact_between_two_samples_is_judged_at_the_speed_the_fall_reached_there():
    """heavy_550 (the limit-cycle guard off, ``ladrc``, the payload step over MAVLink) came down from its last
    bounce at 1.209 m/s on the SITL's truth; its telemetry's last sample still falling read 1.166 m/s (2.6 mm
    up, speeding up at about 6 m/s²), the next one at rest 12 ms later, and the companion said exit 0. The
    contact lies between them: extrapolated there the fall is an impact, by no more than the fall could gain
    (4 cm/s). A landing at a steady 0.7 m/s in the same noise is read at its speed, and a fall whose telemetry
    stops for a second before the ground is bounded by the height left, not by the second."""
    monitor = TouchdownMonitor(TouchdownConfig())
    t = 0.0
    t, _ = _descend(monitor, t, 0.0, 2.0, -1.0)  # airborne
    t, first = _descend(monitor, t, 2.0, 0.0, 0.7)
    assert [(e.impact, round(e.speed_m_s, 6)) for e in first] == [(False, 0.7)]  # steady: no extrapolation
    t, _ = _descend(monitor, t, 0.0, 0.11, -0.5)  # the hop that re-arms the check
    events = [e for ms, h, vz in HEAVY_550_LAST_BOUNCE if (e := monitor.update(t + ms / 1000.0, h, vz)) is not None]
    assert max(vz for _, _, vz in HEAVY_550_LAST_BOUNCE) < 1.2  # no sample alone says impact
    assert len(events) == 1 and events[0].impact and 1.209 <= events[0].speed_m_s <= 1.25

    noisy = TouchdownMonitor(TouchdownConfig())
    t, _ = _descend(noisy, 0.0, 0.0, 2.0, -1.0)
    h, k, landing = 2.0, 0, []
    while h > 0.0:  # 0.7 m/s, the position's 3 mm and the velocity's 2 cm/s of noise
        t, h, k = t + 0.01, h - 0.007, k + 1
        e = noisy.update(t, h + 0.003 * math.sin(1.7 * k), 0.7 + 0.02 * math.sin(2.3 * k))
        landing += [e] if e is not None else []
    landing += [e] if (e := noisy.update(t + 0.01, 0.0, 0.0)) is not None else []
    assert len(landing) == 1 and not landing[0].impact and landing[0].speed_m_s < 0.75

    stalled = TouchdownMonitor(TouchdownConfig())
    t, _ = _descend(stalled, 0.0, 0.0, 2.0, -1.0)
    t, h, v = t, 0.2, 0.5
    while h > 0.01:  # falling at 5 m/s² to 1 cm, then the telemetry's next sample a second later, at rest
        t, v = t + 0.01, v + 0.05
        h -= v * 0.01
        assert stalled.update(t, h, v) is None
    e = stalled.update(t + 1.0, 0.0, 0.0)
    assert e is not None and v < e.speed_m_s <= math.sqrt(v * v + 2.0 * 5.0 * (h + 0.01)) + 1e-6


def test_a_descent_that_stops_above_the_ground_is_judged_where_it_meets_it():
    """Once a touchdown has stopped descending a few cm up (a slow last approach, or a vehicle held there), the
    rest of the way down is its contact: racer_250 behind the SITL crossed 8 cm at 0.12 m/s, crept to 1 cm,
    and fell the rest, meeting the ground at 0.28 m/s on the truth, while the companion kept the 0.17 m/s it
    had at 8 cm. A vehicle that stops at 7.8 cm and drops from there (a thrust cut: 1.24 m/s at the ground) is
    an impact, which the touchdown at 8 cm alone called soft; one held above the ground longer than
    ``FOLLOW_S`` is not landing, and its later drop is not that touchdown's."""
    creep = TouchdownMonitor(TouchdownConfig())
    t, _ = _descend(creep, 0.0, 0.0, 2.0, -1.0)  # airborne
    h, v, events = 2.0, 0.5, []
    while h > 0.0:  # 0.5 m/s slowing to 0.12 at 8 cm and 0.03 at 1 cm, then falling at 6 m/s² to the ground
        if h > 0.01:
            v = 0.5 if h > 0.5 else (0.12 + 0.38 * (h - 0.08) / 0.42 if h > 0.08 else 0.03 + 0.09 * (h - 0.01) / 0.07)
        else:
            v += 6.0 * 0.01
        t, h = t + 0.01, h - v * 0.01
        events += [e] if (e := creep.update(t, max(h, 0.0), v)) is not None else []
    events += [e] if (e := creep.update(t + 0.01, 0.0, 0.0)) is not None else []
    assert [e.impact for e in events] == [False] and len(creep.events) == 1
    assert events[0].speed_m_s < 0.2 and creep.events[0].speed_m_s == pytest.approx(v, abs=0.07) and v > 0.3

    stall = TouchdownMonitor(TouchdownConfig())
    t, _ = _descend(stall, 0.0, 0.0, 2.0, -1.0)
    t, soft = _descend(stall, t, 2.0, 0.078, 0.1)  # the touchdown: 0.1 m/s at 8 cm, at rest at 7.8 cm
    assert [(e.impact, round(e.speed_m_s, 6)) for e in soft] == [(False, 0.1)]
    for k in range(100):  # held at 7.8 cm for a second
        assert stall.update(t + 0.01 * (k + 1), 0.078, 0.0) is None
    t += 1.0
    h, v, drop = 0.078, 0.0, []
    while h > 0.0:  # then a free fall
        t, v = t + 0.01, v + 0.0981
        h -= v * 0.01
        drop += [e] if (e := stall.update(t, max(h, 0.0), v)) is not None else []
    drop += [e] if (e := stall.update(t + 0.01, 0.0, 0.0)) is not None else []
    assert math.sqrt(2 * 9.81 * 0.078) > 1.2
    assert len(drop) == 1 and drop[0].impact and drop[0].speed_m_s > 1.2
    assert len(stall.events) == 1 and stall.impacts == drop  # the same touchdown, now an impact

    held = TouchdownMonitor(TouchdownConfig())
    t, _ = _descend(held, 0.0, 0.0, 2.0, -1.0)
    t, _ = _descend(held, t, 2.0, 0.078, 0.1)
    for k in range(int(FOLLOW_S * 100) + 10):  # held longer than FOLLOW_S
        assert held.update(t + 0.01 * (k + 1), 0.078, 0.0) is None
    t += FOLLOW_S + 0.1
    h, v = 0.078, 0.0
    while h > 0.0:
        t, v = t + 0.01, v + 0.0981
        h -= v * 0.01
        assert held.update(t, max(h, 0.0), v) is None
    assert held.update(t + 0.01, 0.0, 0.0) is None and held.impacts == []

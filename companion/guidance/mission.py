"""Missions: take-off, a chain of trajectory segments, landing; one reference over the whole flight.

A mission TOML has ``takeoff_altitude_m``, ``takeoff_time_s``, a list of ``[[segment]]`` tables (each a
:class:`~companion.guidance.trajectory.TrajectoryConfig` plus ``duration_s``; each segment starts where the last
one ended, so ``center_ned_m`` and ``altitude_m`` are filled in) and ``land_speed_m_s``. Take-off and
landing are minimum-jerk vertical moves (peak speed 1.875× the mean). Pure; validated against the
companion's geofence and speed/tilt limits before anything is armed.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.control.controller import Reference
from companion.guidance.trajectory import Trajectory, TrajectoryConfig
from mavlink_bridge.common.schema import ConfigError, param

__all__ = ["SegmentConfig", "MissionConfig", "Mission", "GeofenceConfig"]


@dataclass(frozen=True, slots=True)
class SegmentConfig:
    """One mission segment: a trajectory flown for ``duration_s``."""

    duration_s: float = param(10.0, unit="s", gt=0.0, max=3600.0)
    trajectory: TrajectoryConfig = param(default_factory=TrajectoryConfig)


MAX_SEGMENTS = 1000
MAX_MISSION_S = 3600.0
"""A mission's segments last at most an hour in all."""
VALIDATE_DENSE_S = 60.0
"""Each segment is checked every 50 ms over its first minute (its ramp, its blend and whole periods of a
periodic trajectory), then at 200 points over the rest: validation costs O(segments), not O(duration)."""


@dataclass(frozen=True, slots=True)
class MissionConfig:
    name: str = param("mission")
    takeoff_altitude_m: float = param(2.0, unit="m", gt=0.2, max=500.0)
    takeoff_time_s: float = param(4.0, unit="s", gt=0.5, max=120.0)
    land_speed_m_s: float = param(0.5, unit="m/s", gt=0.05, max=3.0)
    blend_s: float = param(2.0, unit="s", min=0.0, max=30.0,
                           doc="minimum-jerk blend from each segment's end state into the next (0: none)")
    max_velocity_step_m_s: float = param(0.1, unit="m/s", gt=0.0, max=5.0,
                                         doc="the largest velocity step a join may have (without a blend)")
    segment: tuple[SegmentConfig, ...] = param(())

    def check(self) -> None:
        if not self.segment:
            raise ConfigError("segment", "a mission needs at least one [[segment]]")
        if len(self.segment) > MAX_SEGMENTS:
            raise ConfigError("segment", f"{len(self.segment)} segments (at most {MAX_SEGMENTS})")
        total = sum(seg.duration_s for seg in self.segment)
        if total > MAX_MISSION_S:
            raise ConfigError("segment", f"the segments last {total:.0f} s in all (at most {MAX_MISSION_S:.0f} s: "
                              "longer than any quadrotor's battery)")


@dataclass(frozen=True, slots=True)
class GeofenceConfig:
    """Where and how the companion may fly; a mission outside it is refused before arming."""

    radius_m: float = param(50.0, max=100000, unit="m", gt=0.0, doc="horizontal distance from the start")
    max_altitude_m: float = param(30.0, max=10000, unit="m", gt=0.0)
    max_speed_m_s: float = param(5.0, max=100, unit="m/s", gt=0.0)
    max_tilt_deg: float = param(30.0, unit="deg", gt=0.0, max=80.0, doc="tilt the reference may demand")


Vec = tuple[float, float, float]


def _blend(v0: Vec, a0: Vec, T: float) -> Callable[[float], tuple[Vec, Vec, Vec]]:
    """The quintic Δ(τ) on [0, T] from Δ(0) = 0, Δ̇(0) = ``v0``, Δ̈(0) = ``a0`` to rest at zero (Δ, Δ̇, Δ̈ = 0
    at T): added to a segment's own reference, it starts the segment from the previous one's end state
    (position, velocity and acceleration continuous) and fades out with minimum jerk."""
    coeffs = []
    for v, a in zip(v0, a0):
        coeffs.append((v, 0.5 * a, -6.0 * v / T ** 2 - 1.5 * a / T, 8.0 * v / T ** 3 + 1.5 * a / T ** 2,
                       -3.0 * v / T ** 4 - 0.5 * a / T ** 3))

    def at(tau: float) -> tuple[Vec, Vec, Vec]:
        if tau >= T:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        p, v, a = [], [], []
        for c1, c2, c3, c4, c5 in coeffs:
            p.append(tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5)))))
            v.append(c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5))))
            a.append(2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5)))
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])

    return at


def _none(tau: float) -> tuple[Vec, Vec, Vec]:
    return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


def _min_jerk(t: float, T: float) -> tuple[float, float, float]:
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= T:
        return 1.0, 0.0, 0.0
    s = t / T
    return (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5, (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T,
            (60 * s - 180 * s ** 2 + 120 * s ** 3) / (T * T))


class Mission:
    """The reference of a whole flight from ``start_ned_m`` (on the ground): phases and :meth:`sample`."""

    def __init__(self, config: MissionConfig, start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 yaw_rad: float = 0.0) -> None:
        self.config = config
        self.start = start_ned_m
        self.yaw = yaw_rad
        n, e, d = start_ned_m
        self.t_takeoff = config.takeoff_time_s
        top = (n, e, d - config.takeoff_altitude_m)
        self.segments: list[tuple[float, float, Trajectory]] = []
        self.blends: list[Callable[[float], tuple[Vec, Vec, Vec]]] = []
        self.velocity_steps_m_s: list[float] = []  # |Δv| at the start of each segment and of the landing
        t = self.t_takeoff
        pos = top
        end_v: Vec = (0.0, 0.0, 0.0)
        end_a: Vec = (0.0, 0.0, 0.0)
        for seg in config.segment:
            tc = dataclasses.replace(seg.trajectory, center_ned_m=(pos[0], pos[1]), altitude_m=-pos[2])
            traj = Trajectory(tc)
            first = traj.sample(0.0)
            self.blends.append(self._join(end_v, end_a, first.velocity_ned_m_s, first.acceleration_ned_m_s2,
                                          seg.duration_s))
            self.segments.append((t, seg.duration_s, traj))
            last = traj.sample(seg.duration_s)
            pos, end_v, end_a = last.position_ned_m, last.velocity_ned_m_s, last.acceleration_ned_m_s2
            t += seg.duration_s
        self.t_mission_end = t
        self.land_from = pos
        height = max(0.0, -pos[2] + d)
        self.t_land = 1.875 * height / config.land_speed_m_s if height > 0 else 0.0
        self.t_end = t + self.t_land
        self.land_blend = self._join(end_v, end_a, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), max(self.t_land, 1.0))

    def _join(self, v_end: Vec, a_end: Vec, v_start: Vec, a_start: Vec,
              duration_s: float) -> Callable[[float], tuple[Vec, Vec, Vec]]:
        dv = (v_end[0] - v_start[0], v_end[1] - v_start[1], v_end[2] - v_start[2])
        da = (a_end[0] - a_start[0], a_end[1] - a_start[1], a_end[2] - a_start[2])
        self.velocity_steps_m_s.append(math.sqrt(dv[0] ** 2 + dv[1] ** 2 + dv[2] ** 2))
        blend = min(self.config.blend_s, duration_s)
        if blend <= 0.0 or not any(dv + da):
            return _none
        return _blend(dv, da, blend)

    @staticmethod
    def _with(r: Reference, blend: tuple[Vec, Vec, Vec]) -> Reference:
        (dp, dv, da) = blend
        if not (any(dp) or any(dv) or any(da)):
            return r
        p, v, a = r.position_ned_m, r.velocity_ned_m_s, r.acceleration_ned_m_s2
        return Reference((p[0] + dp[0], p[1] + dp[1], p[2] + dp[2]), (v[0] + dv[0], v[1] + dv[1], v[2] + dv[2]),
                         (a[0] + da[0], a[1] + da[1], a[2] + da[2]), r.yaw_rad, r.yaw_rate_rad_s)

    def phase(self, t: float) -> str:
        if t < self.t_takeoff:
            return "takeoff"
        if t < self.t_mission_end:
            return "mission"
        return "landing" if t < self.t_end else "landed"

    def sample(self, t: float) -> Reference:
        """The reference at flight time ``t`` (s from the start of the take-off)."""
        n, e, d = self.start
        if t < self.t_takeoff:
            f, df, ddf = _min_jerk(t, self.t_takeoff)
            h = self.config.takeoff_altitude_m
            return Reference((n, e, d - h * f), (0.0, 0.0, -h * df), (0.0, 0.0, -h * ddf), self.yaw, 0.0)
        if t < self.t_mission_end:
            for (t0, dur, traj), blend in zip(self.segments, self.blends):
                if t < t0 + dur:
                    return self._with(traj.sample(t - t0), blend(t - t0))
        ln, le, ld = self.land_from
        f, df, ddf = _min_jerk(t - self.t_mission_end, self.t_land) if self.t_land > 0 else (1.0, 0.0, 0.0)
        drop = d - ld
        last_yaw = self.segments[-1][2].sample(self.segments[-1][1]).yaw_rad if self.segments else self.yaw
        landing = Reference((ln, le, ld + drop * f), (0.0, 0.0, drop * df), (0.0, 0.0, drop * ddf), last_yaw, 0.0)
        return self._with(landing, self.land_blend(t - self.t_mission_end))

    def descent_from(self, position_ned_m: tuple[float, float, float], t0: float, yaw_rad: float):
        """A landing reference from ``position_ned_m`` starting at flight time ``t0`` (an early landing:
        an interrupt); returns a function of flight time, minimum-jerk at the mission's land speed."""
        n, e, d = position_ned_m
        ground = self.start[2]
        drop = ground - d
        duration = max(0.5, 1.875 * abs(drop) / self.config.land_speed_m_s)

        def sample(t: float) -> Reference:
            f, df, ddf = _min_jerk(t - t0, duration)
            return Reference((n, e, d + drop * f), (0.0, 0.0, drop * df), (0.0, 0.0, drop * ddf), yaw_rad, 0.0)
        return sample

    def validate(self, fence: GeofenceConfig, gravity_m_s2: float = 9.81, tilt_max_deg: float | None = None) -> None:
        """Refuse a mission that leaves the geofence, demands too much speed or tilt, or steps its
        velocity at a join by more than ``max_velocity_step_m_s`` without a blend (ConfigError)."""
        for i, step in enumerate(self.velocity_steps_m_s):
            if self.config.blend_s <= 0.0 and step > self.config.max_velocity_step_m_s:
                where = f"segment[{i}]" if i < len(self.segments) else "landing"
                raise ConfigError(where, f"starts with a velocity step of {step:.2f} m/s (limit "
                                  f"{self.config.max_velocity_step_m_s} m/s): give the mission a blend_s > 0 "
                                  "or segments that meet at the same velocity")
        tilt_lim = math.radians(min(fence.max_tilt_deg, tilt_max_deg or 90.0))
        for t in self._check_times():
            r = self.sample(t)
            p, v, a = r.position_ned_m, r.velocity_ned_m_s, r.acceleration_ned_m_s2
            dist = math.hypot(p[0] - self.start[0], p[1] - self.start[1])
            if dist > fence.radius_m:
                raise ConfigError("segment", f"leaves the geofence: {dist:.1f} m from the start at t = {t:.1f} s "
                                  f"(radius {fence.radius_m} m)")
            alt = self.start[2] - p[2]
            if alt > fence.max_altitude_m:
                raise ConfigError(
                    "segment", f"climbs to {alt:.1f} m at t = {t:.1f} s (geofence {fence.max_altitude_m} m)"
                )
            speed = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
            if speed > fence.max_speed_m_s:
                raise ConfigError("segment",
                                  f"needs {speed:.1f} m/s at t = {t:.1f} s (limit {fence.max_speed_m_s} m/s)")
            tilt = math.atan2(math.hypot(a[0], a[1]), max(gravity_m_s2 - a[2], 0.1))
            if tilt > tilt_lim:
                raise ConfigError("segment", f"needs {math.degrees(tilt):.0f} deg of tilt at t = {t:.1f} s "
                                  f"(limit {math.degrees(tilt_lim):.0f} deg)")

    def _check_times(self) -> list[float]:
        """The instants :meth:`validate` samples (:data:`VALIDATE_DENSE_S`): take-off, each segment, landing."""
        spans = [(0.0, self.t_takeoff)] + [(t0, t0 + d) for t0, d, _ in self.segments] + \
            [(self.t_mission_end, self.t_end)]
        times: list[float] = []
        for t0, t1 in spans:
            dense_end = min(t1, t0 + VALIDATE_DENSE_S)
            n = int((dense_end - t0) / 0.05)
            times += [t0 + 0.05 * k for k in range(n + 1)]
            if t1 > dense_end:
                times += [dense_end + (t1 - dense_end) * k / 200 for k in range(1, 201)]
        return times

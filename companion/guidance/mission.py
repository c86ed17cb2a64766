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


@dataclass(frozen=True, slots=True)
class MissionConfig:
    name: str = param("mission")
    takeoff_altitude_m: float = param(2.0, unit="m", gt=0.2, max=500.0)
    takeoff_time_s: float = param(4.0, unit="s", gt=0.5, max=120.0)
    land_speed_m_s: float = param(0.5, unit="m/s", gt=0.05, max=3.0)
    segment: tuple[SegmentConfig, ...] = param(())

    def check(self) -> None:
        if not self.segment:
            raise ConfigError("segment", "a mission needs at least one [[segment]]")


@dataclass(frozen=True, slots=True)
class GeofenceConfig:
    """Where and how the companion may fly; a mission outside it is refused before arming."""

    radius_m: float = param(50.0, unit="m", gt=0.0, doc="horizontal distance from the start")
    max_altitude_m: float = param(30.0, unit="m", gt=0.0)
    max_speed_m_s: float = param(5.0, unit="m/s", gt=0.0)
    max_tilt_deg: float = param(30.0, unit="deg", gt=0.0, max=80.0, doc="tilt the reference may demand")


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
        t = self.t_takeoff
        pos = top
        for seg in config.segment:
            tc = dataclasses.replace(seg.trajectory, center_ned_m=(pos[0], pos[1]), altitude_m=-pos[2])
            traj = Trajectory(tc)
            self.segments.append((t, seg.duration_s, traj))
            pos = traj.sample(seg.duration_s).position_ned_m
            t += seg.duration_s
        self.t_mission_end = t
        self.land_from = pos
        height = max(0.0, -pos[2] + d)
        self.t_land = 1.875 * height / config.land_speed_m_s if height > 0 else 0.0
        self.t_end = t + self.t_land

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
            for t0, dur, traj in self.segments:
                if t < t0 + dur:
                    return traj.sample(t - t0)
        ln, le, ld = self.land_from
        f, df, ddf = _min_jerk(t - self.t_mission_end, self.t_land) if self.t_land > 0 else (1.0, 0.0, 0.0)
        drop = d - ld
        last_yaw = self.segments[-1][2].sample(self.segments[-1][1]).yaw_rad if self.segments else self.yaw
        return Reference((ln, le, ld + drop * f), (0.0, 0.0, drop * df), (0.0, 0.0, drop * ddf), last_yaw, 0.0)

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
        """Refuse a mission that leaves the geofence or demands too much speed or tilt (ConfigError)."""
        tilt_lim = math.radians(min(fence.max_tilt_deg, tilt_max_deg or 90.0))
        t, dt = 0.0, 0.05
        while t <= self.t_end:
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
            t += dt

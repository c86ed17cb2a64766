"""Reference trajectories with their derivatives: hover, step, circle, helix, figure-eight, waypoints.

Every trajectory gives NED position (m), velocity (m/s) and acceleration (m/s²), and yaw (rad) with
its rate, analytically (no numerical differentiation). Periodic paths start from rest: their phase
speed ramps in over ``ramp_s`` with a smoothstep, so velocity and acceleration are continuous from
``t = 0``; only ``step`` is discontinuous, on purpose. Waypoint paths are rest-to-rest minimum-jerk
segments, ``p(s) = p_0 + (p_1 − p_0)(10 s³ − 15 s⁴ + 6 s⁵)`` (Flash and Hogan, 1985).

Altitudes in the config are metres above the NED origin (``z_ned = −altitude_m``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.controller import Reference
from mavlink_bridge.common.frames import Vector3
from mavlink_bridge.common.schema import ConfigError, param

__all__ = ["TrajectoryConfig", "Trajectory", "TRAJECTORY_KINDS"]

TRAJECTORY_KINDS = ("hover", "step", "circle", "helix", "figure_eight", "waypoints")


@dataclass(frozen=True, slots=True)
class TrajectoryConfig:
    """A reference trajectory; which keys matter depends on ``kind``."""

    kind: str = param("hover", choices=TRAJECTORY_KINDS)
    center_ned_m: tuple[float, float] = param((0.0, 0.0), unit="m", doc="north, east of hover/centre")
    altitude_m: float = param(2.0, unit="m", min=-1000.0, max=10000.0, doc="start altitude")
    radius_m: float = param(1.0, unit="m", min=0.0, max=1000.0, doc="circle/helix radius, lemniscate half-width")
    period_s: float = param(10.0, max=3600, unit="s", gt=0.0, doc="time of one lap")
    climb_rate_m_s: float = param(0.0, unit="m/s", min=-20.0, max=20.0, doc="helix climb rate (up positive)")
    ramp_s: float = param(3.0, max=600, unit="s", min=0.0, doc="time for the phase speed to ramp in from rest")
    step_ned_m: tuple[float, float, float] = param((1.0, 0.0, 0.0), unit="m", doc="step size, NED")
    step_time_s: float = param(2.0, max=3600, unit="s", min=0.0)
    waypoints_ned_m: tuple[tuple[float, float, float], ...] = param((), unit="m", doc="NED waypoints")
    segment_time_s: float = param(4.0, max=3600, unit="s", gt=0.0, doc="minimum-jerk time per waypoint segment")
    hold_s: float = param(0.0, max=3600, unit="s", min=0.0, doc="hold at each waypoint")
    yaw_deg: float = param(0.0, unit="deg", min=-360.0, max=360.0)
    yaw_rate_deg_s: float = param(0.0, unit="deg/s", min=-180.0, max=180.0, doc="constant yaw spin")

    def check(self) -> None:
        if self.kind == "waypoints" and len(self.waypoints_ned_m) < 1:
            raise ConfigError("waypoints_ned_m", "needs at least one waypoint for kind = \"waypoints\"")


def _smooth_phase(t: float, omega: float, ramp: float) -> tuple[float, float, float]:
    """Phase θ (rad), θ̇, θ̈ whose speed ramps from 0 to ω over ``ramp`` s with a smoothstep."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if ramp <= 0.0 or t >= ramp:
        base = 0.5 * omega * ramp if ramp > 0.0 else 0.0
        return base + omega * (t - max(ramp, 0.0)), omega, 0.0
    x = t / ramp
    return omega * ramp * (x ** 3 - 0.5 * x ** 4), omega * (3 * x * x - 2 * x ** 3), omega * (6 * x - 6 * x * x) / ramp


class Trajectory:
    """A sampled reference: :meth:`sample` gives a :class:`~companion.control.Reference` at time ``t`` (s)."""

    def __init__(self, config: TrajectoryConfig) -> None:
        self.config = config
        self._omega = 2.0 * math.pi / config.period_s
        self._yaw0 = math.radians(config.yaw_deg)
        self._yaw_rate = math.radians(config.yaw_rate_deg_s)
        c = config
        self._start = (c.center_ned_m[0], c.center_ned_m[1], -c.altitude_m)
        self._wps: tuple[Vector3, ...] = ((self._start,) + tuple((w[0], w[1], w[2]) for w in c.waypoints_ned_m)
                                          if c.kind == "waypoints" else ())

    @property
    def duration_s(self) -> float:
        """Natural length of the path (waypoints: all segments and holds; others: one lap after the ramp)."""
        c = self.config
        if c.kind == "waypoints":
            return (len(self._wps) - 1) * (c.segment_time_s + c.hold_s)
        if c.kind == "step":
            return c.step_time_s + 5.0
        if c.kind == "hover":
            return 10.0
        return c.ramp_s + c.period_s

    def sample(self, t: float) -> Reference:
        """Position, velocity, acceleration and yaw at ``t`` seconds."""
        c = self.config
        yaw = self._yaw0 + self._yaw_rate * t
        yaw = (yaw + math.pi) % (2.0 * math.pi) - math.pi
        n0, e0, d0 = self._start
        kind = c.kind
        if kind == "hover":
            return Reference((n0, e0, d0), yaw_rad=yaw, yaw_rate_rad_s=self._yaw_rate)
        if kind == "step":
            if t >= c.step_time_s:
                s = c.step_ned_m
                return Reference((n0 + s[0], e0 + s[1], d0 + s[2]), yaw_rad=yaw, yaw_rate_rad_s=self._yaw_rate)
            return Reference((n0, e0, d0), yaw_rad=yaw, yaw_rate_rad_s=self._yaw_rate)
        if kind == "waypoints":
            return self._waypoints(t, yaw)
        th, dth, ddth = _smooth_phase(t, self._omega, c.ramp_s)
        r = c.radius_m
        if kind in ("circle", "helix"):
            ct, st = math.cos(th), math.sin(th)
            pos = [n0 + r * (ct - 1.0), e0 + r * st, d0]
            vel = [-r * st * dth, r * ct * dth, 0.0]
            acc = [-r * (ct * dth * dth + st * ddth), r * (-st * dth * dth + ct * ddth), 0.0]
            if kind == "helix":
                k = c.climb_rate_m_s / self._omega  # climb per radian of phase
                pos[2] = d0 - k * th
                vel[2] = -k * dth
                acc[2] = -k * ddth
        else:  # figure_eight: Gerono lemniscate n = r sin θ, e = (r/2) sin 2θ
            s1, c1 = math.sin(th), math.cos(th)
            s2, c2 = math.sin(2 * th), math.cos(2 * th)
            pos = [n0 + r * s1, e0 + 0.5 * r * s2, d0]
            vel = [r * c1 * dth, r * c2 * dth, 0.0]
            acc = [r * (-s1 * dth * dth + c1 * ddth), r * (-2.0 * s2 * dth * dth + c2 * ddth), 0.0]
        return Reference((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]), yaw,
                         self._yaw_rate)

    def _waypoints(self, t: float, yaw: float) -> Reference:
        c = self.config
        span = c.segment_time_s + c.hold_s
        wps = self._wps
        if t <= 0.0:
            return Reference(wps[0], yaw_rad=yaw, yaw_rate_rad_s=self._yaw_rate)
        i = int(t // span)
        if i >= len(wps) - 1:
            return Reference(wps[-1], yaw_rad=yaw, yaw_rate_rad_s=self._yaw_rate)
        tau = t - i * span
        p0, p1 = wps[i], wps[i + 1]
        if tau >= c.segment_time_s:
            return Reference(p1, yaw_rad=yaw, yaw_rate_rad_s=self._yaw_rate)
        T = c.segment_time_s
        s = tau / T
        f = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        df = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
        ddf = (60 * s - 180 * s ** 2 + 120 * s ** 3) / (T * T)
        d = (p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2])
        return Reference((p0[0] + d[0] * f, p0[1] + d[1] * f, p0[2] + d[2] * f),
                         (d[0] * df, d[1] * df, d[2] * df), (d[0] * ddf, d[1] * ddf, d[2] * ddf),
                         yaw, self._yaw_rate)

"""Touchdown and impact from the telemetry itself, independent of what the vehicle says of its landed
state (a vehicle that hit the ground may report nothing useful). Pure: samples in, events out.

A touchdown is the altitude above the start coming within ``touchdown_altitude_m`` of the ground after
the vehicle has been airborne (above ``airborne_altitude_m``). Its speed is the largest downward
velocity in the ``window_s`` before it; above ``impact_speed_m_s`` it is an **impact**. Either during the
take-off or the mission is unplanned. The flight loop never reports an impact or an unplanned touchdown
as a success (exit 6, :data:`~companion.flight.offboard.EXIT_MISSION_FAILED`).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from mavlink_bridge.common.schema import param

__all__ = ["TouchdownConfig", "TouchdownMonitor", "Touchdown"]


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
    """Feed it every new position (vehicle time s, altitude above the start m, NED vertical speed m/s)."""

    def __init__(self, config: TouchdownConfig, ground_altitude_m: float = 0.0) -> None:
        self.config = config
        self.ground = ground_altitude_m
        self.airborne = False
        self.events: list[Touchdown] = []
        self._recent: deque[tuple[float, float]] = deque()

    def update(self, t_s: float, altitude_m: float, vz_ned_m_s: float) -> Touchdown | None:
        c = self.config
        recent = self._recent
        recent.append((t_s, vz_ned_m_s))
        while recent and recent[0][0] < t_s - c.window_s:
            recent.popleft()
        height = altitude_m - self.ground
        if height > c.airborne_altitude_m:
            self.airborne = True
            return None
        if self.airborne and height < c.touchdown_altitude_m:
            self.airborne = False
            speed = max(v for _, v in recent)
            event = Touchdown(t_s, speed, speed > c.impact_speed_m_s)
            self.events.append(event)
            return event
        return None

    @property
    def impacts(self) -> list[Touchdown]:
        return [e for e in self.events if e.impact]

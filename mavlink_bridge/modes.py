"""Flight-mode encodings on the wire: PX4's ``custom_mode`` and ArduCopter's mode numbers.

PX4: ``custom_mode = main_mode << 16 | sub_mode << 24`` (px4-offboard-wire.md R2.4). ArduCopter:
``custom_mode`` is the mode number itself. Pure: no pymavlink, no sockets.
"""
from __future__ import annotations

from enum import IntEnum

__all__ = ["Px4Main", "Px4AutoSub", "px4_custom_mode", "px4_decode", "CopterMode", "PX4_MODE_NAMES",
           "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_SAFETY_ARMED"]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128


class Px4Main(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSub(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's ``custom_mode`` for a main mode and (for AUTO) a sub mode."""
    return (int(main) << 16) | (int(sub) << 24)


def px4_decode(custom_mode: int) -> tuple[int, int]:
    """``(main, sub)`` from a PX4 ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


PX4_MODE_NAMES = {
    (Px4Main.POSCTL, 0): "POSCTL", (Px4Main.OFFBOARD, 0): "OFFBOARD",
    (Px4Main.AUTO, Px4AutoSub.LOITER): "HOLD", (Px4Main.AUTO, Px4AutoSub.LAND): "LAND",
    (Px4Main.AUTO, Px4AutoSub.TAKEOFF): "TAKEOFF", (Px4Main.STABILIZED, 0): "STABILIZED",
    (Px4Main.MANUAL, 0): "MANUAL", (Px4Main.ALTCTL, 0): "ALTCTL", (Px4Main.AUTO, Px4AutoSub.RTL): "RTL",
}


class CopterMode(IntEnum):
    """ArduCopter flight-mode numbers (the subset the stand-in implements)."""

    STABILIZE = 0
    ALT_HOLD = 2
    GUIDED = 4
    LOITER = 5
    LAND = 9
    GUIDED_NOGPS = 20

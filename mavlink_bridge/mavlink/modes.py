"""MAVLink constants as IntEnums, and flight-mode encodings: PX4's ``custom_mode`` and ArduCopter's numbers.

PX4: ``custom_mode = main_mode << 16 | sub_mode << 24`` (px4-offboard-wire.md R2.4). ArduCopter:
``custom_mode`` is the mode number itself. Pure: no pymavlink, no sockets, so that the SITL's autopilot
core and the companion's pure parts can name what they mean; ``tests/test_modes.py`` checks every value
against pymavlink's ``common`` dialect.
"""
from __future__ import annotations

from enum import IntEnum

__all__ = ["Px4Main", "Px4AutoSub", "px4_custom_mode", "px4_decode", "CopterMode", "PX4_MODE_NAMES",
           "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_SAFETY_ARMED", "MavResult", "MavCmd",
           "LandedState", "MavAutopilot", "MavType", "MavSeverity", "mode_name"]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128


class MavResult(IntEnum):
    """MAV_RESULT of a COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class MavCmd(IntEnum):
    """The MAV_CMD values the companion and the SITL use."""

    NAV_LAND = 21
    NAV_TAKEOFF = 22
    DO_SET_MODE = 176
    COMPONENT_ARM_DISARM = 400
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520


class LandedState(IntEnum):
    """MAV_LANDED_STATE of EXTENDED_SYS_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MavAutopilot(IntEnum):
    """MAV_AUTOPILOT of a HEARTBEAT (the two flight stacks this project speaks to)."""

    GENERIC = 0
    ARDUPILOTMEGA = 3
    INVALID = 8
    PX4 = 12


class MavType(IntEnum):
    """MAV_TYPE of a HEARTBEAT (the few this project tells apart)."""

    GENERIC = 0
    FIXED_WING = 1
    QUADROTOR = 2
    GCS = 6
    ONBOARD_CONTROLLER = 18


class MavSeverity(IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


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


PX4_MODE_NAMES: dict[tuple[int, int], str] = {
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


def mode_name(autopilot: int, custom_mode: int) -> str:
    """A person's name for a HEARTBEAT's mode (``OFFBOARD``, ``GUIDED_NOGPS``, ``4/6`` when unknown)."""
    if autopilot == MavAutopilot.ARDUPILOTMEGA:
        try:
            return CopterMode(custom_mode).name
        except ValueError:
            return f"mode {custom_mode}"
    main, sub = px4_decode(custom_mode)
    return PX4_MODE_NAMES.get((main, sub)) or PX4_MODE_NAMES.get((main, 0)) or f"{main}/{sub}"

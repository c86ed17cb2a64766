"""The pure MAVLink constants match pymavlink's common dialect; mode encodings round-trip."""
from __future__ import annotations

import pytest

from mavlink_bridge.mavlink import modes
from mavlink_bridge.mavlink.modes import (
    CopterMode,
    MavAutopilot,
    Px4AutoSub,
    Px4Main,
    mode_name,
    px4_custom_mode,
    px4_decode,
)
from mavlink_bridge.mavlink.wire import mavlink as M

ENUMS = {modes.MavResult: "MAV_RESULT_", modes.MavCmd: "MAV_CMD_", modes.LandedState: "MAV_LANDED_STATE_",
         modes.MavAutopilot: "MAV_AUTOPILOT_", modes.MavType: "MAV_TYPE_", modes.MavSeverity: "MAV_SEVERITY_"}


@pytest.mark.parametrize("enum", list(ENUMS), ids=lambda e: e.__name__)
def test_every_value_is_pymavlinks(enum):
    for member in enum:
        assert getattr(M, ENUMS[enum] + member.name) == member.value, member


def test_flags_are_pymavlinks():
    assert modes.MAV_MODE_FLAG_SAFETY_ARMED == M.MAV_MODE_FLAG_SAFETY_ARMED
    assert modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_px4_custom_mode_round_trips_and_names():
    cm = px4_custom_mode(Px4Main.AUTO, Px4AutoSub.LAND)
    assert cm == (4 << 16) | (6 << 24) and px4_decode(cm) == (4, 6)
    assert mode_name(MavAutopilot.PX4, cm) == "LAND"
    assert mode_name(MavAutopilot.PX4, px4_custom_mode(Px4Main.OFFBOARD)) == "OFFBOARD"
    assert mode_name(MavAutopilot.ARDUPILOTMEGA, CopterMode.GUIDED_NOGPS) == "GUIDED_NOGPS"
    assert mode_name(MavAutopilot.ARDUPILOTMEGA, 99) == "mode 99"

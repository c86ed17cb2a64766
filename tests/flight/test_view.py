"""The telemetry view on its own: decoded pymavlink frames in, what the flight may believe out."""
from __future__ import annotations

from typing import Any

import pytest

from companion.flight.offboard import NEAR_GROUND_M
from companion.flight.view import VehicleTelemetry
from mavlink_bridge.mavlink.modes import LandedState, MavAutopilot, MavType
from mavlink_bridge.mavlink.wire import Codec

VEHICLE = Codec(1, 1)


def frames(*msgs: Any) -> list[Any]:
    """Each message as the companion receives it: encoded by the vehicle, decoded with real pymavlink."""
    return [VEHICLE.decode(VEHICLE.encode(m))[0] for m in msgs]


@pytest.fixture
def tel() -> VehicleTelemetry:
    t = VehicleTelemetry()
    mav = VEHICLE.mav
    t.ingest(frames(mav.heartbeat_encode(MavType.QUADROTOR, MavAutopilot.PX4, 0, 0, 3)), 0.0)
    return t


def _position(ms: int, down_m: float) -> Any:
    return VEHICLE.mav.local_position_ned_encode(ms, 0.0, 0.0, down_m, 0.0, 0.0, 0.0)


def test_an_attitude_or_an_imu_reading_older_than_the_one_held_does_not_replace_it(tel):
    """A frame that arrives late (a second path through a router, a reordering link) is the past: positions
    were kept in order already, attitudes and accelerations replaced the newer one."""
    mav = VEHICLE.mav
    new_q, old_q = (0.9950042, 0.0998334, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    tel.ingest(frames(mav.attitude_quaternion_encode(200, *new_q, 0.0, 0.0, 0.0),
                      mav.attitude_quaternion_encode(190, *old_q, 0.0, 0.0, 0.0)), 0.1)
    assert tel.attitude.time_boot_ms == 200 and tel.attitude.q2 == pytest.approx(new_q[1], rel=1e-6)
    tel.ingest(frames(mav.attitude_quaternion_encode(200, *old_q, 0.0, 0.0, 0.0)), 0.2)  # the same instant
    assert tel.attitude.q1 == pytest.approx(1.0)  # again: the newest word on it stands
    tel.ingest(frames(mav.highres_imu_encode(300_000, 0.0, 0.0, -9.8, *[0.0] * 10, 0),
                      mav.highres_imu_encode(290_000, 5.0, 0.0, -9.8, *[0.0] * 10, 0)), 0.3)
    assert tel.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, -9.8)) and tel.imu_samples == 1


def test_a_landed_state_is_believed_near_the_ground_alone_and_counted_when_not(tel):
    mav = VEHICLE.mav
    on_ground = mav.extended_sys_state_encode(0, LandedState.ON_GROUND)
    tel.ingest(frames(_position(100, 0.0), on_ground), 0.1)
    assert tel.landed and tel.counters.rejected_messages == 0
    tel.ingest(frames(_position(2000, -NEAR_GROUND_M + 0.01)), 2.0)
    assert tel.landed  # just under 1 m up: the land detector's word
    tel.ingest(frames(_position(4000, -3.0), on_ground), 4.0)  # 3 m up
    assert not tel.landed and tel.counters.rejected_messages == 1
    tel.ingest(frames(mav.extended_sys_state_encode(0, LandedState.IN_AIR)), 4.1)
    assert not tel.landed and tel.counters.rejected_messages == 1

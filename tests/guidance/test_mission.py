"""Missions: the phases and their reference, the early descent, and validation against the geofence."""
from __future__ import annotations

import pytest

from companion.guidance.mission import GeofenceConfig, Mission, MissionConfig, SegmentConfig
from companion.guidance.trajectory import TrajectoryConfig
from mavlink_bridge.common.schema import ConfigError, build


def mission(**traj: object) -> Mission:
    seg = SegmentConfig(8.0, TrajectoryConfig(**traj))  # type: ignore[arg-type]
    return Mission(MissionConfig("m", takeoff_altitude_m=1.5, takeoff_time_s=3.0, land_speed_m_s=0.5,
                                 segment=(seg,)), start_ned_m=(2.0, -1.0, 0.0), yaw_rad=0.3)


def test_phases_follow_the_timeline_and_the_reference_is_continuous_at_each_join():
    m = mission(kind="circle", radius_m=1.0, period_s=8.0, ramp_s=2.0)
    assert [m.phase(t) for t in (0.0, 2.9, 3.0, 10.9, 11.0, m.t_end - 0.01, m.t_end)] == \
        ["takeoff", "takeoff", "mission", "mission", "landing", "landing", "landed"]
    for t_join in (m.t_takeoff, m.t_mission_end):
        a, b = m.sample(t_join - 1e-6), m.sample(t_join + 1e-6)
        assert a.position_ned_m == pytest.approx(b.position_ned_m, abs=1e-4)


def test_takeoff_rises_from_the_start_to_the_takeoff_altitude_and_landing_ends_on_the_ground():
    m = mission(kind="hover")
    assert m.sample(0.0).position_ned_m == pytest.approx((2.0, -1.0, 0.0))
    assert m.sample(m.t_takeoff).position_ned_m == pytest.approx((2.0, -1.0, -1.5))
    end = m.sample(m.t_end + 1.0)
    assert end.position_ned_m[2] == pytest.approx(0.0) and end.velocity_ned_m_s == pytest.approx((0, 0, 0))
    peak = max(m.sample(m.t_mission_end + 0.01 * k).velocity_ned_m_s[2] for k in range(int(100 * m.t_land)))
    assert peak == pytest.approx(0.5, rel=0.02)  # minimum-jerk landing: its peak speed is the land speed


def test_an_early_descent_goes_straight_down_from_where_the_vehicle_is():
    m = mission(kind="hover")
    down = m.descent_from((2.5, -1.2, -1.0), 5.0, 0.3)
    assert down(5.0).position_ned_m == pytest.approx((2.5, -1.2, -1.0))
    assert down(30.0).position_ned_m == pytest.approx((2.5, -1.2, 0.0))


@pytest.mark.parametrize("fence,what", [(GeofenceConfig(radius_m=1.0), "geofence"),
                                        (GeofenceConfig(max_altitude_m=1.0), "climbs"),
                                        (GeofenceConfig(max_speed_m_s=0.5), "m/s"),
                                        (GeofenceConfig(max_tilt_deg=2.0), "tilt")])
def test_validation_refuses_a_mission_outside_the_envelope_with_the_reason(fence, what):
    m = mission(kind="circle", radius_m=2.0, period_s=6.0, ramp_s=1.0)
    with pytest.raises(ConfigError) as err:
        m.validate(fence)
    assert err.value.key == "segment" and what in err.value.reason


def test_a_mission_inside_the_envelope_validates():
    mission(kind="circle", radius_m=1.0, period_s=10.0, ramp_s=3.0).validate(GeofenceConfig())


def test_a_mission_without_segments_is_refused():
    with pytest.raises(ConfigError) as err:
        build(MissionConfig, {"name": "empty"})
    assert err.value.key == "segment"


def test_validation_costs_a_bounded_number_of_samples_per_segment():
    from companion.guidance.mission import Mission, MissionConfig, SegmentConfig
    from companion.guidance.trajectory import TrajectoryConfig

    def n_samples(segments: int, duration_s: float) -> int:
        seg = SegmentConfig(duration_s=duration_s, trajectory=TrajectoryConfig(kind="hover"))
        return len(Mission(MissionConfig(segment=(seg,) * segments))._check_times())

    # O(segments): a segment of an hour costs what one of two minutes does; 10x the segments, ~10x
    assert n_samples(1, 3000.0) == n_samples(1, 120.0)
    assert n_samples(10, 300.0) <= 11 * n_samples(1, 300.0)
    assert n_samples(1, 3000.0) < 2000

"""Trajectories: velocity and acceleration are the derivatives of position (finite differences), the
paths start where they say, and bad configs are refused with the key."""
from __future__ import annotations

import math

import pytest

from companion.guidance.trajectory import TRAJECTORY_KINDS, Trajectory, TrajectoryConfig
from mavlink_bridge.common.schema import ConfigError, build

CASES = {
    "hover": TrajectoryConfig(kind="hover", altitude_m=2.0),
    "step": TrajectoryConfig(kind="step", step_ned_m=(1.0, -0.5, 0.0), step_time_s=1.0),
    "circle": TrajectoryConfig(kind="circle", radius_m=1.5, period_s=8.0, ramp_s=2.0),
    "helix": TrajectoryConfig(kind="helix", radius_m=1.0, period_s=6.0, climb_rate_m_s=0.3, ramp_s=2.0),
    "figure_eight": TrajectoryConfig(kind="figure_eight", radius_m=2.0, period_s=10.0, ramp_s=3.0),
    "waypoints": TrajectoryConfig(kind="waypoints", altitude_m=1.0,
                                  waypoints_ned_m=((1.0, 0.0, -1.0), (1.0, 1.0, -2.0)), segment_time_s=3.0,
                                  hold_s=0.5),
}


def test_every_kind_is_covered():
    assert set(CASES) == set(TRAJECTORY_KINDS)


@pytest.mark.parametrize("kind", [k for k in TRAJECTORY_KINDS if k != "step"])
def test_velocity_and_acceleration_are_the_derivatives_of_position(kind):
    traj, h = Trajectory(CASES[kind]), 1e-4
    for t in (0.3, 1.1, 2.5, 4.0, 7.7):
        r, rp, rm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
        for i in range(3):
            dp = (rp.position_ned_m[i] - rm.position_ned_m[i]) / (2 * h)
            dv = (rp.velocity_ned_m_s[i] - rm.velocity_ned_m_s[i]) / (2 * h)
            assert r.velocity_ned_m_s[i] == pytest.approx(dp, abs=1e-5), (kind, t, i)
            assert r.acceleration_ned_m_s2[i] == pytest.approx(dv, abs=1e-4), (kind, t, i)


@pytest.mark.parametrize("kind", TRAJECTORY_KINDS)
def test_paths_start_at_rest_at_their_start_point(kind):
    c = CASES[kind]
    r = Trajectory(c).sample(0.0)
    assert r.position_ned_m == pytest.approx((c.center_ned_m[0], c.center_ned_m[1], -c.altitude_m))
    assert r.velocity_ned_m_s == pytest.approx((0.0, 0.0, 0.0))


def test_helix_climbs_at_its_rate_after_the_ramp_and_circles_at_its_radius():
    c = CASES["helix"]
    traj = Trajectory(c)
    r = traj.sample(5.0)
    assert -r.velocity_ned_m_s[2] == pytest.approx(c.climb_rate_m_s)
    centre = (c.center_ned_m[0] - c.radius_m, c.center_ned_m[1])
    assert math.dist(r.position_ned_m[:2], centre) == pytest.approx(c.radius_m)
    assert math.hypot(*r.velocity_ned_m_s[:2]) == pytest.approx(2 * math.pi * c.radius_m / c.period_s)


def test_waypoints_end_at_the_last_one_and_hold():
    traj = Trajectory(CASES["waypoints"])
    r = traj.sample(traj.duration_s + 1.0)
    assert r.position_ned_m == pytest.approx((1.0, 1.0, -2.0)) and r.velocity_ned_m_s == pytest.approx((0, 0, 0))


def test_yaw_spins_and_wraps():
    traj = Trajectory(TrajectoryConfig(kind="hover", yaw_deg=170.0, yaw_rate_deg_s=20.0))
    assert -math.pi <= traj.sample(1.0).yaw_rad < math.pi
    assert math.degrees(traj.sample(1.0).yaw_rad) == pytest.approx(-170.0)


@pytest.mark.parametrize("table,key", [({"kind": "spiral"}, "kind"), ({"period_s": 0.0}, "period_s"),
                                       ({"kind": "waypoints"}, "waypoints_ned_m"), ({"radius": 1.0}, "radius")])
def test_bad_trajectories_are_refused_with_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        build(TrajectoryConfig, table, prefix="reference")
    assert err.value.key == f"reference.{key}"

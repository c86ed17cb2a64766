"""The one frame convention (NED/FRD, Hamilton scalar-first q_nb, Z-Y-X Euler): invariants."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavlink_bridge.common.frames import (
    body_rates_to_euler_rates,
    euler_from_quat,
    euler_rates_to_body_rates,
    fold_roll_pitch_rates,
    quat_conjugate,
    quat_from_euler,
    quat_multiply,
    quat_rotate,
    tilt_rad,
    wrap_pi,
)

angle = st.floats(-math.pi, math.pi)
tilt = st.floats(-1.4, 1.4)  # away from ±90° pitch
rate = st.floats(-5.0, 5.0)


@given(angle, tilt, angle)
@settings(max_examples=200, deadline=None)
def test_euler_quaternion_round_trip(roll, pitch, yaw):
    q = quat_from_euler(roll, pitch, yaw)
    assert sum(c * c for c in q) == pytest.approx(1.0)
    r, p, y = euler_from_quat(q)
    assert (wrap_pi(r - roll), p - pitch, wrap_pi(y - yaw)) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


@given(angle, tilt, angle, st.tuples(rate, rate, rate))
@settings(max_examples=200, deadline=None)
def test_rotation_matches_the_z_y_x_matrix(roll, pitch, yaw, v):
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    expected = rz @ ry @ rx @ np.array(v)
    q = quat_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(quat_rotate(q, v), expected, atol=1e-9)
    # q ⊗ q* is the identity
    assert quat_multiply(q, quat_conjugate(q)) == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-12)


def test_nose_down_points_thrust_forward():
    """Pitch θ < 0 tilts the thrust (body −z) toward north: eq. 7's m ẍ = −u sin θ."""
    up_n = quat_rotate(quat_from_euler(0.0, -0.2, 0.0), (0.0, 0.0, -1.0))
    assert up_n[0] == pytest.approx(math.sin(0.2)) and up_n[2] < 0


@given(angle, tilt, rate, rate, rate)
@settings(max_examples=200, deadline=None)
def test_body_and_euler_rates_are_inverse_maps(roll, pitch, p, q, r):
    """ω = W_η η̇ and its inverse (paper eq. 5–6)."""
    e = body_rates_to_euler_rates(roll, pitch, p, q, r)
    assert euler_rates_to_body_rates(roll, pitch, *e) == pytest.approx((p, q, r), abs=1e-7)


def test_euler_rates_against_finite_differences_of_the_attitude():
    roll, pitch, yaw, h = 0.3, -0.2, 1.0, 1e-6
    dr, dp, dy = 0.4, -0.7, 0.25
    q0 = quat_from_euler(roll, pitch, yaw)
    q1 = quat_from_euler(roll + dr * h, pitch + dp * h, yaw + dy * h)
    dq = quat_multiply(quat_conjugate(q0), q1)  # body-frame increment: ≈ (1, ω h / 2)
    omega = tuple(2.0 * c / h for c in dq[1:])
    assert omega == pytest.approx(euler_rates_to_body_rates(roll, pitch, dr, dp, dy), abs=1e-5)


@pytest.mark.parametrize("roll,pitch,yaw", [(0.0, 0.0, 2.0), (0.3, 0.0, 0.0), (0.0, -0.5, 1.0), (0.4, 0.6, -2.5),
                                            (math.pi, 0.0, 0.0)])
def test_tilt_is_the_angle_of_the_body_z_axis_from_down(roll, pitch, yaw):
    q = quat_from_euler(roll, pitch, yaw)
    down_b = quat_rotate(q, (0.0, 0.0, 1.0))  # the body z axis in NED
    assert tilt_rad(q) == pytest.approx(math.acos(max(-1.0, min(1.0, down_b[2]))), abs=1e-9)
    assert tilt_rad(q) == pytest.approx(math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch)))), abs=1e-9)


def test_folding_the_roll_and_pitch_rates_turns_the_setpoint_by_rate_times_lead_and_leaves_yaw():
    q = quat_from_euler(0.1, -0.2, 0.7)
    assert fold_roll_pitch_rates(q, (0.0, 0.0, 0.5), 0.15) == q  # a yaw rate alone: PX4 keeps it, no fold
    folded = fold_roll_pitch_rates(q, (0.4, -0.3, 0.5), 0.15)
    d = quat_multiply(quat_conjugate(q), folded)  # the turn, in the body frame
    # a rotation vector of lead (p, q, 0): 0.06 and -0.045 rad about body x and y, none about z
    assert 2.0 * d[1] / d[0] == pytest.approx(0.06, rel=1e-3)
    assert 2.0 * d[2] / d[0] == pytest.approx(-0.045, rel=1e-3)
    assert d[3] == pytest.approx(0.0, abs=1e-12)
    assert math.isclose(sum(c * c for c in folded), 1.0, rel_tol=1e-12)

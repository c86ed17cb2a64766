"""Frames, quaternions and Euler angles: the one convention of the project.

World frame NED (x north, y east, z down), body frame FRD (x forward, y right, z down). Quaternions
are Hamilton, scalar first ``(w, x, y, z)``; ``q_nb`` rotates body (FRD) vectors into NED. Euler
angles are MAVLink's Z-Y-X (yaw ψ, then pitch θ, then roll φ), radians.

Everything here is plain-float math on tuples (no numpy) because it runs inside control and physics
steps where per-call array allocation would dominate the cost.

Reference: the kinematic map between body rates and Euler rates is the paper's eq. 5–6,
``ω = W_η η̇`` (Yañez-Badillo et al., Vehicles 2020, 2, 468–490).
"""
from __future__ import annotations

import math

Quaternion = tuple[float, float, float, float]
Vector3 = tuple[float, float, float]

QUATERNION_IDENTITY: Quaternion = (1.0, 0.0, 0.0, 0.0)
TWO_PI = 2.0 * math.pi


TILT_COSINE_FLOOR = 0.3
"""cos(tilt) floor (≈ 72.5° of tilt) below which a thrust demand is no longer divided by cos(tilt): far from
level, 1/cos would blow the demand up. Shared by the companion's position stage and the SITL's loops."""


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [−π, π), radians."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quaternion:
    """``q_nb`` from Z-Y-X Euler angles (yaw, then pitch, then roll), radians."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q_nb: Quaternion) -> Vector3:
    """Z-Y-X Euler angles ``(roll, pitch, yaw)`` in radians from ``q_nb`` (need not be unit).

    Pitch is clamped to ±π/2 at the gimbal-lock singularity instead of returning NaN.
    """
    w, x, y, z = q_nb
    n2 = w * w + x * x + y * y + z * z
    if n2 <= 0.0 or not math.isfinite(n2):
        raise ValueError(f"quaternion {q_nb!r} has no direction")
    s = 2.0 * (w * y - z * x) / n2
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    roll = math.atan2(2.0 * (w * x + y * z), n2 - 2.0 * (x * x + y * y))
    yaw = math.atan2(2.0 * (w * z + x * y), n2 - 2.0 * (y * y + z * z))
    return roll, math.asin(s), yaw


def tilt_rad(q_nb: Quaternion) -> float:
    """The tilt of the body z axis (FRD down) from NED down, rad in [0, π], of a unit ``q_nb``:
    ``acos(1 − 2(q_x² + q_y²))``, which is ``acos(cos φ cos θ)`` in Z-Y-X Euler angles."""
    _, x, y, _ = q_nb
    c = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(1.0 if c > 1.0 else (-1.0 if c < -1.0 else c))


def quat_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """Hamilton product ``a ⊗ b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Quaternion) -> Quaternion:
    """Conjugate (the inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


UNIT_QUATERNION_TOLERANCE = 0.01
"""|‖q‖ − 1| beyond this is not an attitude: autopilots send unit quaternions to float precision."""


def is_unit_quaternion(q: Quaternion, tolerance: float = UNIT_QUATERNION_TOLERANCE) -> bool:
    """Whether ``q`` is finite and of unit norm within ``tolerance`` (untrusted input: refuse, don't normalise)."""
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    return math.isfinite(n2) and abs(math.sqrt(n2) - 1.0) <= tolerance


def quat_normalize(q: Quaternion) -> Quaternion:
    """Unit quaternion in the same direction; raises ``ValueError`` for a zero or non-finite one."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"quaternion {q!r} cannot be normalised")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def fold_roll_pitch_rates(q_nb: Quaternion, rates_frd_rad_s: Vector3, lead_s: float) -> Quaternion:
    """The attitude setpoint ``q_nb`` turned on by the roll and pitch body rates (rad/s, FRD) over ``lead_s``
    (s): ``q ⊗ exp(½ lead (p, q, 0))``. For an autopilot that drops the body-rate feed-forward (PX4) this
    carries it in the angle: with an attitude loop ``ω_sp = P (q_sp ⊖ q)`` and ``lead = 1/P`` it asks for
    the same rate, ``P (q_r ⊖ q) + ω_ff``, to first order. Yaw is left alone (PX4 keeps the yaw rate)."""
    rx, ry = lead_s * rates_frd_rad_s[0], lead_s * rates_frd_rad_s[1]
    angle = math.sqrt(rx * rx + ry * ry)
    if not angle > 0.0:
        return q_nb
    s = math.sin(0.5 * angle) / angle
    return quat_normalize(quat_multiply(q_nb, (math.cos(0.5 * angle), rx * s, ry * s, 0.0)))


def quat_rotate(q_nb: Quaternion, v_b: Vector3) -> Vector3:
    """Rotate a body-frame vector into NED with unit ``q_nb``: ``v_n = q ⊗ v_b ⊗ q*``."""
    w, x, y, z = q_nb
    vx, vy, vz = v_b
    # t = 2 (q_vec × v)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def body_rates_to_euler_rates(
    roll_rad: float, pitch_rad: float, p_rad_s: float, q_rad_s: float, r_rad_s: float
) -> Vector3:
    """Euler-angle rates ``(φ̇, θ̇, ψ̇)`` from FRD body rates ``(p, q, r)``: ``η̇ = W_η⁻¹ ω`` (eq. 5–6).

    ``cos θ`` is kept away from zero so the result stays finite at ±90° pitch.
    """
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    cp = math.cos(pitch_rad)
    if abs(cp) < 1e-6:
        cp = 1e-6 if cp >= 0.0 else -1e-6
    tp = math.sin(pitch_rad) / cp
    qs_rc = q_rad_s * sr + r_rad_s * cr
    return p_rad_s + qs_rc * tp, q_rad_s * cr - r_rad_s * sr, qs_rc / cp


def euler_rates_to_body_rates(
    roll_rad: float, pitch_rad: float, droll_rad_s: float, dpitch_rad_s: float, dyaw_rad_s: float
) -> Vector3:
    """FRD body rates ``(p, q, r)`` from Euler-angle rates: ``ω = W_η η̇`` (paper eq. 5–6)."""
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    return (
        droll_rad_s - sp * dyaw_rad_s,
        cr * dpitch_rad_s + sr * cp * dyaw_rad_s,
        -sr * dpitch_rad_s + cr * cp * dyaw_rad_s,
    )

"""The plant (eq. 7 and eqs. 3–4), the mixer (eq. 1) and the disturbance library."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.physics.airframe import VehicleConfig
from sitl.physics.disturbance import DisturbanceConfig, Disturbances, PayloadConfig, SensorNoise, SensorNoiseConfig
from sitl.physics.mixer import Mixer
from sitl.physics.plant import Plant

MODELS = ("paper", "rigid_body")


@pytest.mark.parametrize("model", MODELS)
def test_hover_equilibrium_at_u_equals_mg(model):
    v = VehicleConfig(model=model)
    p = Plant(v, (1.0, 2.0, -5.0), yaw_rad=0.3)
    w = v.hover_rotor_speed_rad_s
    for _ in range(2000):
        p.step(0.001, (w, w, w, w))
    s = p.state()
    assert s.thrust_n == pytest.approx(v.mass_kg * v.gravity_m_s2, rel=1e-12)
    assert s.position_ned_m == pytest.approx((1.0, 2.0, -5.0), abs=1e-9)
    assert s.velocity_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert s.euler_rad == pytest.approx((0.0, 0.0, 0.3), abs=1e-9)


@pytest.mark.parametrize("model", MODELS)
def test_free_fall(model):
    v = VehicleConfig(model=model, rotor_speed_min_rad_s=0.0)
    p = Plant(v, (0.0, 0.0, -100.0), rotor_speed_rad_s=0.0)
    for _ in range(1000):
        p.step(0.001, (0.0, 0.0, 0.0, 0.0))
    s = p.state()
    assert s.velocity_ned_m_s[2] == pytest.approx(v.gravity_m_s2 * 1.0, rel=1e-9)
    assert s.position_ned_m[2] == pytest.approx(-100.0 + 0.5 * v.gravity_m_s2, rel=1e-9)


def test_quaternion_stays_unit_while_tumbling():
    v = VehicleConfig()
    p = Plant(v, (0.0, 0.0, -500.0))
    rng = np.random.default_rng(4)
    for _ in range(3000):
        w1, w2, w3, w4 = (float(x) for x in rng.uniform(30.0, 400.0, 4))
        cmd = (w1, w2, w3, w4)
        p.step(0.001, cmd, (0.0, 0.0, 0.0, *rng.normal(0, 0.05, 3)))
    q = p.state().q_nb
    assert sum(c * c for c in q) == pytest.approx(1.0, abs=1e-12)
    assert max(abs(w) for w in p.state().angular_velocity_frd_rad_s) > 1.0  # it really tumbled


def test_unrolled_rk4_equals_the_generic_rk4_on_the_same_derivative():
    """The rigid body's hand-written RK4 is the classic RK4 of ``_deriv_rigid``, to rounding."""
    p = Plant(VehicleConfig(), (0.0, 0.0, -10.0))
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x = [*rng.normal(size=3), *rng.normal(size=3), *q, *rng.normal(0, 2.0, 3)]
        u = float(rng.uniform(0, 20))
        tau = (float(rng.normal(0, 0.3)), float(rng.normal(0, 0.3)), float(rng.normal(0, 0.3)))
        om = float(rng.normal(0, 50))
        d0, d1, d2, d3, d4, d5 = (float(d) for d in rng.normal(0, 0.5, 6))
        dist = (d0, d1, d2, d3, d4, d5)
        fast = p._rk4_rigid(list(x), u, *tau, om, dist, 0.001)
        k1 = p._deriv_rigid(tuple(x), u, *tau, om, dist)
        slow = Plant._rk4(list(x), k1, p._deriv_rigid, (u, *tau, om, dist), 0.001)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)


def _excite(model: str, amp: float):
    v = VehicleConfig(model=model)
    p = Plant(v, (0.0, 0.0, -10.0))
    w = v.hover_rotor_speed_rad_s
    for k in range(1000):  # roll/pitch/yaw excitation for 1 s
        s = amp * math.sin(2 * math.pi * k / 500)
        p.step(0.001, (w * (1 - s), w * (1 + s), w * (1 + 0.5 * s), w * (1 - 0.5 * s)))
    return p.state()


def test_paper_and_rigid_body_models_agree_near_hover():
    """They differ by terms of second order in the tilt: the gap shrinks faster than the motion."""
    gaps = []
    for amp in (0.004, 0.002):
        a, b = _excite("paper", amp), _excite("rigid_body", amp)
        excursion = max(abs(x) for x in a.euler_rad)
        gap = max(abs(x - y) for x, y in zip(a.euler_rad, b.euler_rad))
        pos_gap = max(abs(x - y) for x, y in zip(a.position_ned_m, b.position_ned_m))
        assert gap < 0.05 * excursion and pos_gap < 1e-3
        gaps.append((gap, excursion))
    (g1, e1), (g2, e2) = gaps
    assert e1 / e2 == pytest.approx(2.0, rel=0.05)  # the motion is linear in the excitation
    assert g1 / g2 > 3.0  # the gap is (about) quadratic


def test_ground_stops_the_vehicle_and_it_can_lift_off():
    v = VehicleConfig()
    p = Plant(v, (0.0, 0.0, -0.5))
    for _ in range(2000):
        p.step(0.001, (100.0,) * 4)  # too little thrust: it falls and lands
    s = p.state()
    assert s.on_ground and s.position_ned_m[2] == 0.0 and s.velocity_ned_m_s == (0.0, 0.0, 0.0)
    for _ in range(500):
        p.step(0.001, (300.0,) * 4)
    assert not p.state().on_ground and p.state().position_ned_m[2] < -0.1


def test_mixer_inverts_eq_1():
    v = VehicleConfig()
    mixer = Mixer(v)
    out = mixer.mix(7.0, (0.05, -0.04, 0.01))
    assert not out.saturated
    assert out.thrust_n == pytest.approx(7.0)
    assert out.torque_frd_n_m == pytest.approx((0.05, -0.04, 0.01))
    f = [v.thrust_coefficient_n_s2 * w * w for w in out.rotor_speed_rad_s]
    assert (f[1] - f[3]) * v.arm_length_m == pytest.approx(0.05)  # τ_φ = (F2 − F4) l
    assert (f[2] - f[0]) * v.arm_length_m == pytest.approx(-0.04)  # τ_θ = (F3 − F1) l


@given(st.floats(-5.0, 40.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-1.0, 1.0))
@settings(max_examples=200, deadline=None)
def test_mixer_saturates_honestly(u, tr, tp, ty):
    v = VehicleConfig()
    mixer = Mixer(v)
    out = mixer.mix(u, (tr, tp, ty))
    for w in out.rotor_speed_rad_s:
        assert v.rotor_speed_min_rad_s - 1e-9 <= w <= v.rotor_speed_max_rad_s + 1e-9
    # what it reports is what those rotor speeds produce
    f1, f2, f3, f4 = (v.thrust_coefficient_n_s2 * w * w for w in out.rotor_speed_rad_s)
    f = (f1, f2, f3, f4)
    thrust, tau = mixer.wrench(f)
    assert out.thrust_n == pytest.approx(thrust) and out.torque_frd_n_m == pytest.approx(tau)
    achieved = (out.thrust_n, *out.torque_frd_n_m)
    if not out.saturated:
        assert achieved == pytest.approx((u, tr, tp, ty), abs=1e-9)
    else:
        assert achieved != pytest.approx((u, tr, tp, ty), abs=1e-9)


def test_mixer_gives_up_yaw_first():
    mixer = Mixer(VehicleConfig())
    out = mixer.mix(6.4, (0.3, 0.0, 0.5))  # far more yaw than the rotors have
    assert out.saturated
    assert out.torque_frd_n_m[0] == pytest.approx(0.3) and out.thrust_n == pytest.approx(6.4)
    assert 0.0 < out.torque_frd_n_m[2] < 0.5


def _dist(*entries, payload=None, seed=1):
    return Disturbances(tuple(entries), payload or PayloadConfig(), np.random.default_rng(seed))


def test_disturbance_shapes():
    d = _dist(DisturbanceConfig(kind="step", axis="north", value=2.0, t0_s=1.0),
              DisturbanceConfig(kind="gust", axis="east", value=3.0, t0_s=2.0, duration_s=1.0),
              DisturbanceConfig(kind="sinusoids", axis="yaw", amplitudes=(0.1, 0.05), frequencies_hz=(1.0, 2.0),
                                phases_deg=(90.0, 0.0)),
              DisturbanceConfig(kind="constant", axis="down", value=-1.0))
    assert d.sample(0.5) == pytest.approx((0.0, 0.0, -1.0, 0.0, 0.0, -0.1))  # 0.1 sin(π + π/2)
    assert d.sample(1.5)[0] == 2.0
    assert d.sample(2.5)[1] == pytest.approx(3.0)  # gust peak at mid-duration
    assert d.sample(3.5)[1] == 0.0
    assert d.sample(0.25)[5] == pytest.approx(0.1 * math.cos(math.pi / 2) + 0.05 * math.sin(math.pi))
    assert d.step_time_s == 1.0


def test_turbulence_statistics_and_seed():
    entry = DisturbanceConfig(kind="turbulence", axis="north", value=0.8, tau_s=0.5)
    d = _dist(entry, seed=3)
    xs = np.array([d.sample(k * 0.001)[0] for k in range(1, 200_001)])  # 200 s
    assert np.std(xs) == pytest.approx(0.8, rel=0.15)
    lag = 500  # 0.5 s = τ: autocorrelation e^{−1}
    r = np.corrcoef(xs[:-lag], xs[lag:])[0, 1]
    assert r == pytest.approx(math.exp(-1.0), abs=0.1)
    again = _dist(entry, seed=3)
    assert [again.sample(k * 0.001)[0] for k in range(1, 100)] == pytest.approx(xs[:99].tolist())


def test_payload_and_noise():
    d = _dist(payload=PayloadConfig(mass_kg=0.2, t0_s=3.0))
    assert d.extra_mass_kg(2.9) == 0.0 and d.extra_mass_kg(3.0) == 0.2 and d.step_time_s == 3.0
    noise = SensorNoise(SensorNoiseConfig(position_m=0.1, rate_rad_s=0.01), np.random.default_rng(0))
    draws = np.array([noise.draw() for _ in range(5000)])
    assert np.std(draws[:, 0]) == pytest.approx(0.1, rel=0.1)
    assert np.std(draws[:, 9]) == pytest.approx(0.01, rel=0.1)
    assert np.all(draws[:, 3:9] == 0.0)

"""The plant (eq. 7 and eqs. 3–4), the mixer (eq. 1) and the disturbance library."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.physics.airframe import VehicleConfig
from sitl.physics.disturbance import (
    DisturbanceConfig,
    Disturbances,
    MotorFaultConfig,
    PayloadConfig,
    SensorNoise,
    SensorNoiseConfig,
)
from sitl.physics.mixer import Mixer
from sitl.physics.plant import Plant
from sitl.physics.stepping import advance_plant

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


def _wrench(rng: np.random.Generator, std: float) -> tuple[float, float, float, float, float, float]:
    d0, d1, d2, d3, d4, d5 = (float(d) for d in rng.normal(0, std, 6))
    return d0, d1, d2, d3, d4, d5


@pytest.mark.parametrize("drag", [(0.0, 0.0), (0.05, 0.0), (0.0, 0.3), (0.05, 0.2)])
def test_compiled_rigid_body_equals_its_python_reference_bit_for_bit(drag):
    """The kernel (sitl.physics.kernel) and Plant._advance_python are the same math in the same order:
    a flight that tumbles under random commands and wrenches, changes mass, stops its motors, lands
    hard several times and takes a NaN command agrees to the last bit in state, rotors, thrust,
    acceleration, applied wrench and touchdowns."""
    v = VehicleConfig(quadratic_drag_n_s2_m2=drag[0], rotor_drag_1_s=drag[1])
    fast, ref = (Plant(v, (0.0, 0.0, -3.0), 0.4, compiled=c) for c in (True, False))
    assert fast.compiled and not ref.compiled
    rng = np.random.default_rng(7)
    w = v.hover_rotor_speed_rad_s
    for k in range(2500):
        if k % 700 < 80:
            cmd = (0.0, 0.0, 0.0, 0.0)  # motors stopped: it falls and touches down
        elif k == 1234:
            cmd = (math.nan, w, w, w)
        else:
            c0, c1, c2, c3 = (float(c) for c in w * rng.uniform(0.6, 1.5, 4))
            cmd = (c0, c1, c2, c3)
        masses = [v.mass_kg * (1.0 + 0.2 * (k > 1500))] * 4
        wrenches = [_wrench(rng, 0.3) for _ in range(4)]
        assert fast.advance(0.001, cmd, masses, wrenches) == ref.advance(0.001, cmd, masses, wrenches)
        assert fast.x == ref.x and fast.rotors == ref.rotors
        assert (fast.thrust_n, fast.torque, fast.accel, fast.disturbance, fast.on_ground, fast.t) == \
            (ref.thrust_n, ref.torque, ref.accel, ref.disturbance, ref.on_ground, ref.t)
    assert fast.contacts == ref.contacts >= 3
    assert fast.last_contact == ref.last_contact
    assert max(abs(c) for c in fast.x[10:13]) > 0.0 or fast.on_ground


def test_advance_refuses_mismatched_sub_steps():
    p = Plant(VehicleConfig(), (0.0, 0.0, -3.0))
    w = VehicleConfig().hover_rotor_speed_rad_s
    with pytest.raises(ValueError, match="one mass and one wrench per sub-step"):
        p.advance(0.001, (w, w, w, w), [1.0, 1.0], [(0.0,) * 6])
    with pytest.raises(ValueError, match="at least one"):
        p.advance(0.001, (w, w, w, w), [], [])
    with pytest.raises(ValueError, match="one row of six"):  # six rows of five: not five rows of six
        p.advance(0.001, (w, w, w, w), [1.0] * 6, np.zeros((6, 5)))
    assert p.t == 0.0  # nothing stepped


def test_rigid_body_derivative_is_eqs_3_4():
    """_deriv_rigid against eqs. 3–4 written with numpy: m v̇ = −u R e₃ + m g e₃ − k v + d_F,
    q̇ = ½ q ⊗ (0, ω), J ω̇ = −ω × Jω − J_r Ω (ω × e₃) + τ + d_τ."""
    v = VehicleConfig(linear_drag_n_s_m=0.1)
    p = Plant(v, (0.0, 0.0, -10.0), compiled=False)
    rng = np.random.default_rng(1)
    jm = np.diag(v.inertia_kg_m2)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        vel, om_b = rng.normal(size=3), rng.normal(0, 2.0, 3)
        x = [*rng.normal(size=3), *vel, *q, *om_b]
        u = float(rng.uniform(0, 20))
        t0, t1, t2 = (float(t) for t in rng.normal(0, 0.3, 3))
        om = float(rng.normal(0, 50))
        dist = _wrench(rng, 0.5)
        got = np.array(p._deriv_rigid(tuple(float(c) for c in x), u, t0, t1, t2, om, dist))
        w_, x_, y_, z_ = q
        body_z = np.array([2 * (x_ * z_ + w_ * y_), 2 * (y_ * z_ - w_ * x_), 1 - 2 * (x_ * x_ + y_ * y_)])
        acc = (-u * body_z + v.mass_kg * v.gravity_m_s2 * np.array([0, 0, 1.0]) - 0.1 * vel
               + np.array(dist[:3])) / v.mass_kg
        qdot = 0.5 * np.array([-x_ * om_b[0] - y_ * om_b[1] - z_ * om_b[2], w_ * om_b[0] + y_ * om_b[2] - z_ * om_b[1],
                               w_ * om_b[1] + z_ * om_b[0] - x_ * om_b[2], w_ * om_b[2] + x_ * om_b[1] - y_ * om_b[0]])
        wdot = np.linalg.solve(jm, -np.cross(om_b, jm @ om_b) - v.rotor_inertia_kg_m2 * om * np.cross(om_b, [0, 0, 1.0])
                               + np.array([t0, t1, t2]) + np.array(dist[3:]))
        np.testing.assert_allclose(got, np.concatenate([vel, acc, qdot, wdot]), rtol=1e-12, atol=1e-12)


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


def test_the_estimator_noise_has_its_stds_its_time_constant_and_a_position_that_integrates_its_velocity():
    """``model = "estimator"`` (an EKF's output error, PX4's output predictor): over 400 s at 50 Hz the
    position's and velocity's stds are as configured, the velocity's autocorrelation after τ = √2 σ_p / σ_v is
    the model's e^{-1}, the position's increments are the velocity's integral (the random walk white velocity
    noise would add is not there: ∫ e_v dt − Δe_p stays within the pull-back), draws at uneven spacings have
    the same statistics, and the attitude's and rates' white noise is unchanged in kind."""
    cfg = SensorNoiseConfig(position_m=0.003, velocity_m_s=0.01, attitude_rad=0.002, model="estimator")
    tau = cfg.estimator_time_constant_s
    assert tau == pytest.approx(math.sqrt(2.0) * 0.3)
    noise = SensorNoise(cfg, np.random.default_rng(4))
    dt, n = 0.02, 20_000
    d = np.array([noise.draw(k * dt) for k in range(n)])
    assert np.std(d[:, 0:3]) == pytest.approx(0.003, rel=0.1)
    assert np.std(d[:, 3:6]) == pytest.approx(0.01, rel=0.1)
    assert np.std(d[:, 6:9]) == pytest.approx(0.002, rel=0.05) and np.all(d[:, 9:] == 0.0)
    lag = int(round(tau / dt))  # e_v(t + τ) = e^{-1} e_v(t) + noise
    r = np.mean([np.corrcoef(d[:-lag, 3 + i], d[lag:, 3 + i])[0, 1] for i in range(3)])
    assert r == pytest.approx(math.exp(-1.0), abs=0.07)
    ep, ev = d[:, 0], d[:, 3]
    predicted = ep[:-1] * math.exp(-dt / tau) + dt * ev[:-1] * math.exp(-dt / tau)  # Φ(dt) without the new draw
    residual = ep[1:] - predicted
    # the position's step is the velocity's: what is left is the process noise within a step, √(2 dt / 3τ)
    # of it (0.18 at 50 Hz)
    assert np.std(residual) < 0.25 * np.std(np.diff(ep))
    white = SensorNoise(SensorNoiseConfig(position_m=0.003, velocity_m_s=0.01), np.random.default_rng(4))
    w = np.array([white.draw(k * dt) for k in range(n)])
    assert np.std(np.diff(w[:, 0])) > 10 * np.std(np.diff(ep))  # white noise jumps; the estimator's does not
    uneven = SensorNoise(cfg, np.random.default_rng(5))
    times = np.cumsum(np.random.default_rng(6).uniform(0.001, 0.05, n))
    u = np.array([uneven.draw(t) for t in times])
    assert np.std(u[:, 0:3]) == pytest.approx(0.003, rel=0.1) and np.std(u[:, 3:6]) == pytest.approx(0.01, rel=0.1)
    assert uneven.draw(float(times[-1])) [:6] == tuple(u[-1, :6])  # the same instant twice: the same error


@pytest.mark.parametrize("table", [{"model": "estimator", "position_m": 0.003},
                                   {"model": "estimator", "velocity_m_s": 0.01},
                                   {"model": "kalman"}])
def test_an_estimator_noise_without_both_stds_or_an_unknown_model_is_refused_naming_the_key(table):
    from mavlink_bridge.common.schema import ConfigError, build

    with pytest.raises(ConfigError, match="model"):
        build(SensorNoiseConfig, table, "sensor_noise")


def test_a_weak_rotor_turns_at_the_root_of_its_factor_from_its_time_and_nothing_changes_before():
    """A ``[motor_fault]`` (ArduPilot's SIM_ENGINE_MUL): rotor 1 gives 0.64 of the thrust commanded from
    t0 = 0.5 s, the three others exactly what they gave; before t0 the flight is the unfaulted one, bit for bit."""
    v = VehicleConfig(model="rigid_body")
    fault = MotorFaultConfig(rotor=1, thrust_factor=0.64, t0_s=0.5)
    faulty = Disturbances((), PayloadConfig(), np.random.default_rng(1), motor_fault=fault)
    plain = _dist()
    a, b = Plant(v, (0.0, 0.0, -50.0)), Plant(v, (0.0, 0.0, -50.0))
    w = v.hover_rotor_speed_rad_s
    cmd = (w, w, w, w)
    assert faulty.rotor_commands(cmd, 0.49) is cmd and faulty.step_time_s == 0.5
    t, dt = 0.0, 0.004
    while t < 0.5 - 1e-9:
        advance_plant(a, cmd, faulty, t, 4, 0.001, v.mass_kg)
        advance_plant(b, cmd, plain, t, 4, 0.001, v.mass_kg)
        t += dt
    assert a.x == b.x and a.rotors == b.rotors
    while t < 1.5:  # ten motor time constants and more
        advance_plant(a, cmd, faulty, t, 4, 0.001, v.mass_kg)
        t += dt
    assert a.rotors[0] == pytest.approx(0.8 * w, rel=1e-9)
    assert a.rotors[1:] == pytest.approx([w, w, w], rel=1e-12)
    kf = v.thrust_coefficient_n_s2
    assert a.thrust_n == pytest.approx(kf * w * w * (3 + 0.64), rel=1e-6)  # a quarter of 36 % of hover lost
    assert a.x[5] > 0.5  # falling: the rotors gave 9 % less than the weight
    assert MotorFaultConfig(rotor=0, thrust_factor=0.5).active is False
    assert MotorFaultConfig(rotor=2, thrust_factor=1.0).active is False

"""The discrete LESO (CONTROL.md §4): pole placement, unbiasedness, disturbance estimation,
agreement with the continuous observer."""
import math

import numpy as np
import pytest

from companion.control.leso import Leso, observer_matrices


@pytest.mark.parametrize("extension", [1, 2])
@pytest.mark.parametrize("omega_o,dt", [(15.0, 0.01), (60.0, 0.004), (20.0, 0.02)])
def test_error_poles_sit_at_exp_minus_omega_dt(extension, omega_o, dt):
    phi, _, gain = observer_matrices(extension, omega_o, dt)
    err = phi - np.outer(gain, phi[0])  # current form: ε_k = (Φ − L C Φ) ε_{k−1}
    # a repeated pole: compare the characteristic polynomial, not the (ill-conditioned) eigenvalues
    np.testing.assert_allclose(np.poly(err), np.poly(np.full(2 + extension, math.exp(-omega_o * dt))), atol=1e-9)


@pytest.mark.parametrize("output", ["position", "velocity"])
@pytest.mark.parametrize("extension", [1, 2])
def test_unbiased_on_a_coasting_double_integrator(extension, output):
    """Constant velocity, no disturbance, no input: ξ̂ must go to zero (no false damping)."""
    dt, obs = 0.01, Leso(extension, 20.0, 0.01, output)
    obs.reset(0.0, 0.0)
    for k in range(1, 600):
        obs.step(1.0 + 3.0 * k * dt, 0.0, dt, 3.0)
    assert abs(obs.disturbance) < 1e-9
    rate = obs.z[1] if output == "position" else obs.z[0]
    assert rate == pytest.approx(3.0, abs=1e-9)


@pytest.mark.parametrize("extension", [1, 2])
@pytest.mark.parametrize("omega_o,dt", [(15.0, 0.01), (60.0, 0.004)])
def test_velocity_form_poles(extension, omega_o, dt):
    phi, _, gain = observer_matrices(extension, omega_o, dt, "velocity")
    assert phi.shape == (1 + extension, 1 + extension)
    err = phi - np.outer(gain, phi[0])
    np.testing.assert_allclose(np.poly(err), np.poly(np.full(1 + extension, math.exp(-omega_o * dt))), atol=1e-9)


def _simulate(obs, xi, seconds, dt, v=lambda t: 0.0, sub=20):
    """γ̈ = v + ξ(t) integrated finely; the observer samples γ every dt. Returns t, ξ, ξ̂ arrays."""
    y = yd = 0.0
    h = dt / sub
    ts, true, est = [], [], []
    v_prev = 0.0
    for k in range(int(seconds / dt)):
        t = k * dt
        obs.step(y, v_prev, dt, yd)
        ts.append(t)
        true.append(xi(t))
        est.append(obs.disturbance)
        v_prev = v(t)
        for j in range(sub):
            tt = t + j * h
            ydd = v_prev + xi(tt + 0.5 * h)
            y += yd * h + 0.5 * ydd * h * h
            yd += ydd * h
    return np.array(ts), np.array(true), np.array(est)


@pytest.mark.parametrize("output", ["position", "velocity"])
@pytest.mark.parametrize("extension", [1, 2])
def test_estimates_a_constant_disturbance(extension, output):
    omega_o, dt = 20.0, 0.01
    t, xi, est = _simulate(Leso(extension, omega_o, dt, output), lambda t: 1.5, 3.0, dt,
                           v=lambda t: 0.5 * math.sin(t))
    settled = t > (8.0 if extension == 1 else 14.0) / omega_o  # a triple (quadruple) pole at ω_o settles
    assert np.max(np.abs(est[settled] - xi[settled])) < 0.02 * 1.5


def _lag_error(extension: int, output: str, omega_o: float, omega_d: float) -> float:
    """Steady-state |ξ − ξ̂| per unit amplitude of a sinusoid at ω_d, from the continuous error dynamics."""
    n = (2 if output == "position" else 1) + extension
    coeffs = np.poly(np.full(n, -omega_o))  # (s + ω_o)^n = s^n + l1 s^{n−1} + … + l_n
    s = 1j * omega_d
    k = n - extension  # ξ is state k (0-based); its error obeys E/Ξ = 1 − (l_n + …)/(…)
    den = np.polyval(coeffs, s)
    num = np.polyval(coeffs[:k + 1], s) * s ** (n - k)  # the part of the polynomial the ξ state does not see
    return float(abs(num / den))


@pytest.mark.parametrize("output", ["position", "velocity"])
@pytest.mark.parametrize("extension", [1, 2])
def test_tracks_a_sinusoidal_disturbance_with_the_predicted_lag(extension, output):
    """A 0.5 Hz disturbance at ω_o = 20 rad/s: the error is what the error dynamics predict
    (≈ 3ω_d/ω_o for extension 1 in position form, second order in ω_d for extension 2)."""
    omega_o, dt, amp, f = 20.0, 0.002, 1.0, 0.5
    xi = lambda t: amp * math.sin(2 * math.pi * f * t)  # noqa: E731
    t, true, est = _simulate(Leso(extension, omega_o, dt, output), xi, 6.0, dt)
    err = np.max(np.abs(est[t > 1.5] - true[t > 1.5]))
    predicted = _lag_error(extension, output, omega_o, 2 * math.pi * f)
    assert err == pytest.approx(predicted * amp, rel=0.15)
    if extension == 2:
        assert err < 0.5 * _lag_error(1, output, omega_o, 2 * math.pi * f)


def test_discrete_observer_matches_the_continuous_one():
    """At a fine sample period, the discrete current-form LESO follows the continuous one."""
    omega_o, dt = 20.0, 0.001
    l1, l2, l3 = 3 * omega_o, 3 * omega_o ** 2, omega_o ** 3
    xi = lambda t: 0.8 * math.sin(2 * math.pi * 0.7 * t) + 0.3  # noqa: E731
    t, true, est = _simulate(Leso(1, omega_o, dt), xi, 3.0, dt)
    # continuous LESO on the same (piecewise-constant) measurement, RK4 with 10 sub-steps
    y_meas = np.zeros_like(t)
    y = yd = 0.0
    for k in range(len(t)):
        y_meas[k] = y
        for j in range(20):
            tt = t[k] + (j + 0.5) * dt / 20
            ydd = xi(tt)
            y += yd * dt / 20 + 0.5 * ydd * (dt / 20) ** 2
            yd += ydd * dt / 20
    z = np.zeros(3)
    cont = np.zeros_like(t)

    def f(z, ym):
        e = ym - z[0]
        return np.array([z[1] + l1 * e, z[2] + l2 * e, l3 * e])

    for k in range(len(t)):
        cont[k] = z[2]
        h = dt / 10
        for _ in range(10):
            k1 = f(z, y_meas[k]); k2 = f(z + h / 2 * k1, y_meas[k])  # noqa: E702
            k3 = f(z + h / 2 * k2, y_meas[k]); k4 = f(z + h * k3, y_meas[k])  # noqa: E702
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    settled = t > 0.6
    assert np.max(np.abs(est[settled] - cont[settled])) < 0.01
    # and both lag the truth by what the error dynamics predict (≈ 3 ω_d/ω_o of the amplitude)
    lag = _lag_error(1, "position", omega_o, 2 * math.pi * 0.7) * 0.8
    assert np.max(np.abs(cont[settled] - true[settled])) == pytest.approx(lag, rel=0.15)

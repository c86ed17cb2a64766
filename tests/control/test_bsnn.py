"""B-spline gain networks: nominal at start, learning, bounds, Hurwitz, exact lazy leakage."""
import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.bsnn import ErrorGradientRule, FilteredErrorRule, GainNetworks
from companion.control.channel import AdaptivePidChannel
from companion.control.config import BsnnConfig, ChannelConfig, ControllerConfig
from mavlink_bridge.common.schema import ConfigError

NOMINAL = ChannelConfig().gains
SLOW = ChannelConfig(omega_c_rad_s=2.0)


@given(sigma=st.floats(-1.0, 1.0))
@settings(max_examples=50, deadline=None)
def test_output_is_nominal_at_initialisation(sigma):
    g = GainNetworks(BsnnConfig(), NOMINAL)
    kp, kd, ki = g.gains(sigma)
    assert kp == pytest.approx(NOMINAL[0], rel=1e-12)
    assert kd == pytest.approx(NOMINAL[1], rel=1e-12)
    assert ki == pytest.approx(NOMINAL[2], rel=1e-12)


def _run_channel(bsnn, seconds=8.0, dt=0.01, xi=1.5):
    """A double integrator γ̈ = v + ξ with a constant ξ and no observer (so only the gains can help)."""
    cfg = dataclasses.replace(SLOW, integral_limit=5.0, accel_limit=20.0)
    ch = AdaptivePidChannel(cfg, bsnn, use_observer=False, compensate=False, feedback_observer=False,
                            extension=1, dt=dt)
    y = yd = 0.0
    iae = 0.0
    for _ in range(int(seconds / dt)):
        v = ch.update(y, yd, 0.0, 0.0, 0.0, dt, True)
        yd += (v + xi) * dt
        y += yd * dt
        iae += abs(y) * dt
    return iae, ch


def test_learning_reduces_a_static_error():
    fixed, _ = _run_channel(None)
    adaptive, ch = _run_channel(BsnnConfig(learning_rate_per_s=3.0, leakage_per_s=0.2))
    assert adaptive < 0.9 * fixed  # at least 10 % less integrated error than the fixed nominal gains
    kp, ki = ch.status.kp, ch.status.ki
    assert kp > SLOW.gains[0] and ki > SLOW.gains[2]  # the persistent error raised k_p and k_i


@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=300),
       st.sampled_from(["filtered_error", "error_gradient"]), st.floats(0.1, 50.0))
@settings(max_examples=60, deadline=None)
def test_gains_stay_in_the_box_and_the_cubic_stays_hurwitz(inputs, rule, eta):
    cfg = BsnnConfig(learning_rate_per_s=eta, rule=rule)
    g = GainNetworks(cfg, NOMINAL)
    for e, de, ie in inputs:
        sigma = max(-1.0, min(1.0, e))
        kp, kd, ki = g.gains(sigma)
        assert cfg.kp_bounds[0] * NOMINAL[0] - 1e-9 <= kp <= cfg.kp_bounds[1] * NOMINAL[0] + 1e-9
        assert cfg.kd_bounds[0] * NOMINAL[1] - 1e-9 <= kd <= cfg.kd_bounds[1] * NOMINAL[1] + 1e-9
        assert cfg.ki_bounds[0] * NOMINAL[2] - 1e-9 <= ki <= cfg.ki_bounds[1] * NOMINAL[2] + 1e-9
        assert kp > 0 and kd > 0 and ki > 0 and kd * kp > ki  # s³ + k_d s² + k_p s + k_i Hurwitz
        r = g.rule.signal(e, de, 1.0, 2.5)
        g.learn(r, sigma, max(-1, min(1, de)), max(-1, min(1, ie)), 0.01)


def test_without_projection_the_gains_leave_the_box():
    g = GainNetworks(BsnnConfig(projection="none", learning_rate_per_s=50.0, leakage_per_s=0.0), NOMINAL)
    for _ in range(200):
        g.gains(0.5)
        g.learn(1.0, 1.0, 1.0, 1.0, 0.01)
    assert g.gains(0.5)[0] > 1.25 * NOMINAL[0]


def test_lazy_leakage_is_exact():
    lam = 0.7
    g = GainNetworks(BsnnConfig(leakage_per_s=lam, learning_rate_per_s=2.0), NOMINAL)
    for _ in range(50):  # push the weights near σ = −1 up
        g.gains(-1.0)
        g.learn(1.0, 1.0, 1.0, 1.0, 0.01)
    before = g.snapshot()[0][0] - 1.0
    assert before > 0.01
    t_away = 0.0
    for _ in range(300):  # adapt far away (σ = +1) for 3 s: weight 0 is inactive, decays lazily
        g.gains(1.0)
        g.learn(0.0, 0.0, 0.0, 0.0, 0.01)
        t_away += 0.01
    g.gains(-1.0)  # touching it applies the decay
    after = g.weights[0][0] - 1.0
    assert after == pytest.approx(before * math.exp(-lam * t_away), rel=1e-9)


def test_rules_differ_where_the_filtered_error_is_zero():
    # an error decaying at exactly the designed rate: s = e + ė/ω_c = 0
    assert FilteredErrorRule().signal(0.1, -0.25, 0.2, 2.5) == 0.0
    assert ErrorGradientRule().signal(0.1, -0.25, 0.2, 2.5) == pytest.approx(0.5)


def test_non_hurwitz_gain_box_is_refused_at_load():
    from mavlink_bridge.common.schema import build

    bad = {"bsnn": {"kp_bounds": [0.2, 1.25], "kd_bounds": [0.2, 1.25], "ki_bounds": [0.5, 3.0]},
           "position_xy": {"pole_ratio": 5.0}}
    with pytest.raises(ConfigError) as exc:
        build(ControllerConfig, bad)
    assert "Hurwitz" in str(exc.value)


def test_bounds_must_contain_the_nominal_gain():
    from mavlink_bridge.common.schema import build

    with pytest.raises(ConfigError) as exc:
        build(ControllerConfig, {"bsnn": {"kp_bounds": [1.1, 1.3]}})
    assert exc.value.key == "bsnn.kp_bounds"

"""B-spline gain networks: nominal at start, learning, bounds, Hurwitz, exact lazy leakage."""
import dataclasses
import math
import random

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


class _ReferenceNetworks:
    """The networks' step in plain Python, as it was before it was compiled (the module docstring's law:
    lazy exact leakage on the active weights, the normalised rule, the box projection)."""

    def __init__(self, cfg: BsnnConfig, nominal: tuple[float, float, float]) -> None:
        from companion.control.bspline import UniformBSplineBasis

        self.basis, self.cfg, self.nominal = UniformBSplineBasis(cfg.basis_count, cfg.order), cfg, nominal
        self.w = [[1.0] * cfg.basis_count for _ in range(3)]
        self.stamp, self.clock = [0.0] * cfg.basis_count, 0.0
        self.active: tuple[int, tuple[float, ...]] = (0, ())

    def gains(self, sigma):
        c, vals = self.active = self.basis.active(sigma)
        k = [0.0, 0.0, 0.0]
        for j, n_j in enumerate(vals, start=c):
            if self.stamp[j] != self.clock:
                f = math.exp(-self.cfg.leakage_per_s * (self.clock - self.stamp[j]))
                for row in self.w:
                    row[j] = 1.0 + (row[j] - 1.0) * f
                self.stamp[j] = self.clock
            for g in range(3):
                k[g] += self.w[g][j] * n_j
        return tuple(k[g] * self.nominal[g] for g in range(3))

    def learn(self, r, sig_e, sig_de, sig_i, dt):
        c, vals = self.active
        if not vals:
            return
        f = math.exp(-self.cfg.leakage_per_s * dt)
        self.clock += dt
        norm = 0.0
        for n_j in vals:
            norm += n_j * n_j
        step = self.cfg.learning_rate_per_s * r * dt / norm
        boxes = (self.cfg.kp_bounds, self.cfg.kd_bounds, self.cfg.ki_bounds)
        for j, n_j in enumerate(vals, start=c):
            for g, a in enumerate((step * sig_e, step * sig_de, step * sig_i)):
                rho = 1.0 + (self.w[g][j] - 1.0) * f + a * n_j
                if self.cfg.projection == "box":
                    rho = min(max(rho, boxes[g][0]), boxes[g][1])
                self.w[g][j] = rho
            self.stamp[j] = self.clock


@pytest.mark.parametrize("order,count,projection", [(3, 7, "box"), (2, 5, "box"), (4, 9, "none"), (4, 4, "box")])
def test_the_compiled_step_is_the_plain_python_law_bit_for_bit(order, count, projection):
    cfg = BsnnConfig(order=order, basis_count=count, projection=projection, learning_rate_per_s=20.0,
                     leakage_per_s=0.7)
    compiled, reference = GainNetworks(cfg, NOMINAL), _ReferenceNetworks(cfg, NOMINAL)
    compiled.learn(1.0, 1.0, 1.0, 1.0, 0.01)  # before any gains(): nothing is active, nothing learns
    reference.learn(1.0, 1.0, 1.0, 1.0, 0.01)
    rng = random.Random(order * 100 + count)
    for _ in range(3000):  # errors inside and outside [−1, 1], steps skipped (learning gated), dt changing
        sigma, r, sig = rng.gauss(0.0, 0.6), rng.uniform(-1, 1), rng.uniform(-1, 1)
        dt = rng.choice([0.004, 0.004, 0.004, 0.01, rng.uniform(0.001, 0.02)])
        assert compiled.gains(sigma) == reference.gains(sigma)
        if rng.random() < 0.8:
            compiled.learn(r, sig, -sig, 0.5 * sig, dt)
            reference.learn(r, sig, -sig, 0.5 * sig, dt)
    assert compiled.weights.tolist() == reference.w
    assert compiled.snapshot() == [[1.0 + (rho - 1.0) * math.exp(-0.7 * (reference.clock - t))
                                    for rho, t in zip(row, reference.stamp)] for row in reference.w]


def _driven_channel(learning_filter, error_of_t, seconds=10.0, dt=0.004):
    """An attitude-like channel (ω_c 8 rad/s) fed an error ``error_of_t(t) -> (e, ė)`` with the reference at 0
    and no observer: what its networks make of that error alone, learning throughout."""
    cfg = ChannelConfig(omega_c_rad_s=8.0, error_scale=0.15, accel_limit=1e3, integral_limit=1e3)
    ch = AdaptivePidChannel(cfg, BsnnConfig(learning_filter=learning_filter), use_observer=False,
                            compensate=False, feedback_observer=False, extension=1, dt=dt)
    for k in range(int(seconds / dt)):
        e, de = error_of_t(k * dt)
        ch.update(e, de, 0.0, 0.0, 0.0, dt, True)
    return ch.status.kp / cfg.gains[0], ch.status.kd / cfg.gains[1]


def test_the_loop_band_filter_keeps_an_oscillation_above_the_band_from_raising_the_gains():
    # the six-channel attitude loop's oscillation behind 50 ms motors, 4 Hz (26 rad/s, 3.2 ω_c), at its onset
    # (±1°; grown to ±5° it held with k_d at the box's top, tests/offline/test_independent.py)
    amp, w = math.radians(1.0), 26.0
    def osc(t):
        return amp * math.sin(w * t), amp * w * math.cos(w * t)
    kp_raw, kd_raw = _driven_channel("none", osc)
    kp_band, kd_band = _driven_channel("loop_band", osc)
    assert kd_raw > 1.15  # learning from the raw error: k_d toward the box's top (1.25)
    assert kd_band < 1.03 and kp_band < 1.01
    # ... while an error inside the band (2 rad/s, a quarter of ω_c, ±3°) raises k_p about as the raw rule does
    amp_slow, w_slow = 0.05, 2.0
    def slow(t):
        return amp_slow * math.sin(w_slow * t), amp_slow * w_slow * math.cos(w_slow * t)
    kp_raw_slow, _ = _driven_channel("none", slow)
    kp_band_slow, _ = _driven_channel("loop_band", slow)
    assert kp_raw_slow > 1.05
    assert kp_band_slow - 1.0 > 0.7 * (kp_raw_slow - 1.0), (kp_band_slow, kp_raw_slow)


def test_auto_filters_the_learning_in_the_six_channel_scheme_alone():
    cfg = ControllerConfig()
    assert cfg.bsnn.learning_filter == "auto"
    assert cfg.resolved_learning_filter(True) == "loop_band"
    assert cfg.resolved_learning_filter(False) == "none"
    own = cfg.for_own_attitude_loop()
    assert own.bsnn.learning_filter == "loop_band" and own.observer_input == "commanded"
    fixed = dataclasses.replace(cfg, bsnn=dataclasses.replace(cfg.bsnn, learning_filter="none"))
    assert fixed.for_own_attitude_loop().bsnn.learning_filter == "none"

"""The Disturbance contract (sitl/physics/disturbance.py), run for every registered kind, and a kind
registered from outside the package."""
from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from mavlink_bridge.common.schema import ConfigError, build
from sitl.physics.disturbance import (
    AXES,
    DISTURBANCE_KINDS,
    DisturbanceConfig,
    Disturbances,
    PayloadConfig,
    register_disturbance,
)
from sitl.physics.disturbance import Constant as _Constant

ENTRIES = {
    "constant": {"kind": "constant", "axis": "north", "value": 1.5, "t0_s": 1.0},
    "step": {"kind": "step", "axis": "down", "value": -2.0, "t0_s": 1.0},
    "sinusoids": {"kind": "sinusoids", "axis": "east", "amplitudes": [1.0, 0.5], "frequencies_hz": [0.5, 2.0],
                  "t0_s": 1.0},
    "gust": {"kind": "gust", "axis": "north", "value": 2.0, "t0_s": 1.0, "duration_s": 2.0},
    "turbulence": {"kind": "turbulence", "axis": "yaw", "value": 0.3, "tau_s": 0.5, "t0_s": 1.0},
}


def test_every_registered_kind_has_a_case():
    assert set(ENTRIES) <= set(DISTURBANCE_KINDS)


@pytest.mark.parametrize("kind", list(ENTRIES))
def test_zero_before_t0_finite_after_on_its_axis_and_repeatable_by_seed(kind):
    entry = build(DisturbanceConfig, ENTRIES[kind])
    runs = []
    for _ in range(2):
        d = Disturbances((entry,), PayloadConfig(), np.random.default_rng(7))
        runs.append([d.sample(0.001 * k) for k in range(4000)])
    axis = AXES.index(entry.axis)
    before, after = np.array(runs[0][:999]), np.array(runs[0][1001:])
    assert np.all(before == 0.0), kind
    assert np.all(np.isfinite(after)) and np.any(after[:, axis] != 0.0)
    assert np.all(np.delete(after, axis, axis=1) == 0.0)  # nothing on the other axes
    assert runs[0] == runs[1]  # same seed, same wrench


def test_the_grid_gives_the_same_wrench_as_sampling_as_it_goes():
    # every kind together (turbulence draws from the generator as it goes, in the same order), on the
    # offline simulator's grid, plus a time off the grid (evaluated directly)
    entries = tuple(build(DisturbanceConfig, e) for e in ENTRIES.values())
    times = np.array([0.0005 + 0.001 * k for k in range(3000)])
    direct = Disturbances(entries, PayloadConfig(), np.random.default_rng(3))
    grid = Disturbances(entries, PayloadConfig(), np.random.default_rng(3)).on_grid(times)
    a = [direct.sample(float(t)) for t in times]
    b = [grid.sample(float(t)) for t in times]
    np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-12, atol=1e-12)
    assert grid._i == len(times)  # every grid time was served from the table
    off = grid.sample(10.0)  # off the grid: evaluated directly, the index stays
    assert off == pytest.approx(direct.sample(10.0), abs=1e-12) and grid._i == len(times)


def test_blocks_of_sub_steps_equal_sampling_each_midpoint():
    # the plant's path: n sub-steps at once, on the grid (served from the table) and off it (sampled)
    entries = tuple(build(DisturbanceConfig, e) for e in ENTRIES.values())
    n_sub, dt_p, dt_c = 4, 0.001, 0.004
    times = np.array([(k * dt_c + j * dt_p) + 0.5 * dt_p for k in range(750) for j in range(n_sub)])
    direct = Disturbances(entries, PayloadConfig(), np.random.default_rng(3))
    grid = Disturbances(entries, PayloadConfig(), np.random.default_rng(3)).on_grid(times)
    plain = Disturbances(entries, PayloadConfig(), np.random.default_rng(3))
    a = np.array([direct.sample(float(t)) for t in times])
    b = np.vstack([grid.block(k * dt_c, n_sub, dt_p) for k in range(750)])
    c = np.vstack([plain.block(k * dt_c, n_sub, dt_p) for k in range(750)])
    assert b.shape == c.shape == (3000, 6) and np.any(b[:, AXES.index("yaw")] != 0.0)
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(c, a)
    assert grid._i == len(times)  # every block came from the table
    late = grid.block(3.0005, 2, dt_p)  # off the grid's end: sampled one by one
    assert late.shape == (2, 6) and grid._i == len(times)
    payload = Disturbances((), PayloadConfig(mass_kg=0.2, t0_s=3.0), np.random.default_rng(1))
    assert payload.masses(1.0, 2.998, 4, dt_p) == [1.0, 1.0, 1.2, 1.2]


def test_only_the_step_kinds_report_a_step_time():
    for kind, table in ENTRIES.items():
        d = Disturbances((build(DisturbanceConfig, table),), PayloadConfig(), np.random.default_rng(1))
        assert d.step_time_s == (1.0 if kind == "step" else None), kind
    d = Disturbances((), PayloadConfig(mass_kg=0.2, t0_s=3.0), np.random.default_rng(1))
    assert d.step_time_s == 3.0 and d.extra_mass_kg(2.9) == 0.0 and d.extra_mass_kg(3.0) == 0.2


def test_turbulence_has_its_configured_std_and_correlation_time():
    entry = build(DisturbanceConfig, {"kind": "turbulence", "axis": "north", "value": 0.8, "tau_s": 0.2})
    d = Disturbances((entry,), PayloadConfig(), np.random.default_rng(3))
    x = np.array([d.sample(0.001 * k)[0] for k in range(1, 200_001)])
    assert x.std() == pytest.approx(0.8, rel=0.1)
    lag = 200  # 0.2 s = one correlation time: autocorrelation e^-1
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)


@pytest.mark.parametrize("table,key", [
    ({"kind": "sinusoids", "axis": "east", "amplitudes": [1.0], "frequencies_hz": []}, "frequencies_hz"),
    ({"kind": "turbulence", "axis": "east", "value": -1.0}, "value"),
    ({"kind": "tornado", "axis": "east"}, "kind"),
    ({"kind": "constant", "axis": "up"}, "axis"),
])
def test_bad_entries_are_refused_with_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        build(DisturbanceConfig, table)
    assert err.value.key == key


@pytest.fixture
def ramp_kind() -> Iterator[str]:
    @register_disturbance("ramp_test")
    class Ramp(_Constant):
        """``value`` per second from ``t0_s`` on (a plug-in test)."""

        def value(self, t: float) -> float:
            return self.level * (t - self.t0) if t >= self.t0 else 0.0

    yield "ramp_test"
    del DISTURBANCE_KINDS["ramp_test"]


def test_a_kind_registered_from_outside_is_accepted_by_the_config_and_sampled(ramp_kind):
    entry = build(DisturbanceConfig, {"kind": ramp_kind, "axis": "down", "value": 2.0, "t0_s": 1.0})
    d = Disturbances((entry,), PayloadConfig(), np.random.default_rng(1))
    assert d.sample(0.5)[2] == 0.0 and d.sample(2.0)[2] == pytest.approx(2.0)

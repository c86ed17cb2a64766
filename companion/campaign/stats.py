"""Statistics of many seeded runs: order statistics and bootstrap confidence intervals (percentile
method, a seeded generator so an interval is reproducible). Pure numpy."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["summary", "paired_ratio_ci", "median_ci", "N_BOOT"]

N_BOOT = 2000


def summary(x: Sequence[float]) -> tuple[float, float, float]:
    """Median, 90th percentile (linear interpolation between order statistics) and worst (max) of ``x``."""
    v = np.asarray(x, dtype=float)
    return float(np.median(v)), float(np.percentile(v, 90)), float(v.max())


def paired_ratio_ci(a: Sequence[float], b: Sequence[float], rng: np.random.Generator,
                    n_boot: int = N_BOOT) -> tuple[float, float, float]:
    """Mean of the per-seed ratios ``a/b`` and its bootstrap 95 % interval (resampling the pairs)."""
    r = np.asarray(a, dtype=float) / np.asarray(b, dtype=float)
    idx = rng.integers(0, len(r), size=(n_boot, len(r)))
    means = r[idx].mean(axis=1)
    return float(r.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def median_ci(x: Sequence[float], rng: np.random.Generator, n_boot: int = N_BOOT) -> tuple[float, float, float]:
    """Median of ``x`` and its bootstrap 95 % interval."""
    v = np.asarray(x, dtype=float)
    idx = rng.integers(0, len(v), size=(n_boot, len(v)))
    meds = np.median(v[idx], axis=1)
    return float(np.median(v)), float(np.percentile(meds, 2.5)), float(np.percentile(meds, 97.5))

"""The B-spline gain networks' step, compiled (Numba, ``nopython``; compiled once and cached on disk).

The same arithmetic, in the same order, as the plain-Python law it replaced: the basis's closed forms of
:meth:`companion.control.bspline.UniformBSplineBasis.active` (:func:`active_into`) and the gain
networks' lookup with lazy exact leakage and their normalised learning step with the box projection
(:class:`companion.control.bsnn.GainNetworks`, whose module docstring gives the law, CONTROL.md §6).
``tests/control/test_bspline.py`` and ``tests/control/test_bsnn.py`` hold both to plain Python, bit for bit.

Why compiled: in plain Python the lookup and the learning step were 2.6 µs of each channel's update,
more than the rest of the channel's law; compiled, 0.9 µs, most of it the call from Python. Why its own
module: :class:`~companion.control.bsnn.GainNetworks` loads it when the first network is built, so a
process that flies ``pid`` or ``ladrc``, or only checks a config, does not pay Numba's import (0.3–0.9 s).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["active_into", "gains", "learn", "STATE_SIZE", "CLOCK", "LAM", "ETA", "INV_H", "INTERVALS", "ORDER",
           "PROJECT", "DECAY_DT", "DECAY", "ACTIVE", "LO", "HI", "NOM"]

# Slots of a network's state vector: one float64 array, so that a step takes three arrays and its scalars
# (each argument is unboxed on every call from Python, and the call is most of a step's cost).
CLOCK, LAM, ETA, INV_H, INTERVALS, ORDER, PROJECT, DECAY_DT, DECAY, ACTIVE = range(10)
VALS, LO, HI, NOM = 10, 14, 17, 20  # the active basis values (4), the gain box (3 + 3), the nominal gains (3)
STATE_SIZE = 23


# The signature is given, so it compiles (or loads from its cache) at import, not in a flight's first step.
@njit("i8(f8, f8, i8, i8, f8[::1])", cache=True)
def active_into(sigma: float, inv_h: float, intervals: int, order: int,
                vals: np.ndarray) -> int:  # pragma: no cover - compiled; held to plain Python
    """:meth:`~companion.control.bspline.UniformBSplineBasis.active`, compiled: writes ``N_c … N_{c+k−1}``
    into ``vals[:order]`` and returns ``c``; ``inv_h = 1/h`` and ``intervals = count − k + 1`` of the basis
    (:mod:`companion.control.bspline`'s docstring)."""
    if sigma <= -1.0:
        c, u = 0, 0.0
    elif sigma >= 1.0:
        c, u = intervals - 1, 1.0
    else:
        x = (sigma + 1.0) * inv_h
        c = int(x)
        u = x - c
        if c >= intervals:
            c, u = intervals - 1, 1.0
    if order == 3:
        v = 1.0 - u
        vals[0], vals[1], vals[2] = 0.5 * v * v, 0.5 + u * v, 0.5 * u * u
    elif order == 4:
        v = 1.0 - u
        u2 = u * u
        vals[0] = v * v * v / 6.0
        vals[1] = (3.0 * u2 * u - 6.0 * u2 + 4.0) / 6.0
        vals[2] = (-3.0 * u2 * u + 3.0 * u2 + 3.0 * u + 1.0) / 6.0
        vals[3] = u2 * u / 6.0
    else:
        vals[0], vals[1] = 1.0 - u, u
    return c


@njit("UniTuple(f8, 3)(f8[:, ::1], f8[::1], f8[::1], f8)", cache=True)
def gains(w: np.ndarray, stamp: np.ndarray, s: np.ndarray,
          sigma: float) -> tuple[float, float, float]:  # pragma: no cover - compiled; held to plain Python
    """:meth:`~companion.control.bsnn.GainNetworks.gains` on the weights ``w`` (3 × count), their stamps
    and the state ``s`` (the slots above)."""
    order = int(s[ORDER])
    c = active_into(sigma, s[INV_H], int(s[INTERVALS]), order, s[VALS:VALS + 4])
    s[ACTIVE] = c
    now, lam = s[CLOCK], s[LAM]
    kp = kd = ki = 0.0
    for i in range(order):
        j = c + i
        n_i = s[VALS + i]
        if stamp[j] != now:  # lazy, exact leakage: ρ − 1 decays by e^{−λ Δt} since last touched
            f = math.exp(-lam * (now - stamp[j]))
            w[0, j] = 1.0 + (w[0, j] - 1.0) * f
            w[1, j] = 1.0 + (w[1, j] - 1.0) * f
            w[2, j] = 1.0 + (w[2, j] - 1.0) * f
            stamp[j] = now
        kp += w[0, j] * n_i
        kd += w[1, j] * n_i
        ki += w[2, j] * n_i
    return kp * s[NOM], kd * s[NOM + 1], ki * s[NOM + 2]


@njit("void(f8[:, ::1], f8[::1], f8[::1], f8, f8, f8, f8, f8)", cache=True)
def learn(w: np.ndarray, stamp: np.ndarray, s: np.ndarray, r: float, sig_e: float, sig_de: float, sig_i: float,
          dt: float) -> None:  # pragma: no cover - compiled; held to plain Python
    """:meth:`~companion.control.bsnn.GainNetworks.learn` on the weights ``w``, their stamps and the state
    ``s``; nothing before the first :func:`gains` (no weights active)."""
    c = int(s[ACTIVE])
    if c < 0:
        return
    order = int(s[ORDER])
    if dt != s[DECAY_DT]:
        s[DECAY_DT], s[DECAY] = dt, math.exp(-s[LAM] * dt)
    f = s[DECAY]
    s[CLOCK] += dt
    now = s[CLOCK]
    norm = 0.0
    for i in range(order):
        norm += s[VALS + i] * s[VALS + i]
    step = s[ETA] * r * dt / norm
    a0, a1, a2 = step * sig_e, step * sig_de, step * sig_i
    project = s[PROJECT] != 0.0
    lo0, lo1, lo2, hi0, hi1, hi2 = s[LO], s[LO + 1], s[LO + 2], s[HI], s[HI + 1], s[HI + 2]
    for i in range(order):
        j = c + i
        n_i = s[VALS + i]
        r0 = 1.0 + (w[0, j] - 1.0) * f + a0 * n_i
        r1 = 1.0 + (w[1, j] - 1.0) * f + a1 * n_i
        r2 = 1.0 + (w[2, j] - 1.0) * f + a2 * n_i
        if project:  # clip to the gain box: the whole projection (companion.control.bsnn)
            r0 = lo0 if r0 < lo0 else (hi0 if r0 > hi0 else r0)
            r1 = lo1 if r1 < lo1 else (hi1 if r1 > hi1 else r1)
            r2 = lo2 if r2 < lo2 else (hi2 if r2 > hi2 else r2)
        w[0, j], w[1, j], w[2, j] = r0, r1, r2
        stamp[j] = now

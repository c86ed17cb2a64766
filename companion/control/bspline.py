"""Uniform B-spline basis on [−1, 1], the input layer of the B-spline networks (CONTROL.md §6).

``count`` basis functions of order ``k`` (degree ``k − 1``) on uniform knots with spacing
``h = 2 / (count − k + 1)``, placed so that ``[−1, 1]`` is covered exactly by ``count − k + 1``
knot intervals. On ``[−1, 1]`` the basis is a partition of unity, ``Σ_j N_j(σ) = 1``, every
``N_j ≥ 0``, and only ``k`` functions are non-zero at any ``σ`` (local support).

With knots ``t_j = −1 + (j − k + 1) h`` and, in knot interval ``c``, the local coordinate
``u = (σ + 1)/h − c ∈ [0, 1]``, the active functions ``j = c … c + k − 1`` follow from de Boor's
recursion for uniform knots (Brown and Harris, *Neurofuzzy Adaptive Modelling and Control*, 1994):

.. math::

    N^{d}_{i} = \\frac{(u + d − i) N^{d−1}_{i−1} + (i + 1 − u) N^{d−1}_{i}}{d},
    \\qquad \\frac{dN^{d}_{i}}{dσ} = \\frac{N^{d−1}_{i−1} − N^{d−1}_{i}}{h}

The hot path (:meth:`UniformBSplineBasis.active`) uses closed forms for orders 2–4 on plain floats; the
gain networks' compiled step uses the same closed forms (:func:`companion.control.bsnn_kernel.active_into`,
held to this one bit for bit by ``tests/control/test_bspline.py``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["UniformBSplineBasis"]


class UniformBSplineBasis:
    """Uniform B-spline basis of order 2–4 on [−1, 1].

    Parameters
    ----------
    count : int
        Number of basis functions, ``≥ order``.
    order : int
        Spline order ``k`` in 2..4 (2 piecewise linear, 3 quadratic, 4 cubic).
    """

    __slots__ = ("count", "order", "intervals", "spacing", "_inv_h")

    def __init__(self, count: int, order: int) -> None:
        if order not in (2, 3, 4):
            raise ValueError(f"order must be 2, 3 or 4, got {order}")
        if count < order:
            raise ValueError(f"count must be >= order ({order}), got {count}")
        self.count = count
        self.order = order
        self.intervals = count - order + 1
        self.spacing = 2.0 / self.intervals
        self._inv_h = self.intervals / 2.0

    def locate(self, sigma: float) -> tuple[int, float]:
        """Knot interval ``c`` and local coordinate ``u ∈ [0, 1]`` of ``σ`` (clipped to [−1, 1])."""
        if sigma <= -1.0:
            return 0, 0.0
        if sigma >= 1.0:
            return self.intervals - 1, 1.0
        x = (sigma + 1.0) * self._inv_h
        c = int(x)
        if c >= self.intervals:  # rounding at the top edge
            return self.intervals - 1, 1.0
        return c, x - c

    def active(self, sigma: float) -> tuple[int, tuple[float, ...]]:
        """The non-zero basis values at ``σ``: first index ``c`` and ``order`` values ``N_c … N_{c+k−1}``."""
        if sigma <= -1.0:
            c, u = 0, 0.0
        elif sigma >= 1.0:
            c, u = self.intervals - 1, 1.0
        else:  # locate() inlined: this is the hot path
            x = (sigma + 1.0) * self._inv_h
            c = int(x)
            u = x - c
            if c >= self.intervals:
                c, u = self.intervals - 1, 1.0
        k = self.order
        if k == 3:
            v = 1.0 - u
            return c, (0.5 * v * v, 0.5 + u * v, 0.5 * u * u)
        if k == 4:
            v = 1.0 - u
            u2 = u * u
            return c, (v * v * v / 6.0, (3.0 * u2 * u - 6.0 * u2 + 4.0) / 6.0,
                       (-3.0 * u2 * u + 3.0 * u2 + 3.0 * u + 1.0) / 6.0, u2 * u / 6.0)
        return c, (1.0 - u, u)

    def _triangle(self, u: float, degree: int) -> list[float]:
        """Local values ``N^degree_0 … N^degree_degree`` by de Boor's recursion (module docstring)."""
        vals = [1.0]
        for d in range(1, degree + 1):
            nxt = []
            for i in range(d + 1):
                left = vals[i - 1] if i >= 1 else 0.0
                right = vals[i] if i < d else 0.0
                nxt.append(((u + d - i) * left + (i + 1 - u) * right) / d)
            vals = nxt
        return vals

    def values(self, sigma: float) -> np.ndarray:
        """All ``count`` basis values at ``σ`` by the general recursion, shape ``(count,)``."""
        c, u = self.locate(sigma)
        out = np.zeros(self.count)
        out[c:c + self.order] = self._triangle(u, self.order - 1)
        return out

    def derivatives(self, sigma: float) -> np.ndarray:
        """``dN_j/dσ`` for all ``count`` functions at ``σ`` ∈ (−1, 1), shape ``(count,)``."""
        c, u = self.locate(sigma)
        low = self._triangle(u, self.order - 2)  # degree k−2 functions, indices c+1 … c+k−1
        out = np.zeros(self.count)
        for i in range(self.order):
            left = low[i - 1] if i >= 1 else 0.0
            right = low[i] if i < self.order - 1 else 0.0
            out[c + i] = (left - right) / self.spacing
        return out

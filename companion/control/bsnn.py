"""B-spline neural networks that compute a channel's PID gains on-line (CONTROL.md §6).

Each gain ``k ∈ {k_p, k_d, k_i}`` of a channel is the output of a one-input B-spline network,
written relative to its nominal value:

.. math::

    k(t) = k_\\mathrm{nom} \\sum_j ρ_j(t) N_j(σ(t)), \\qquad ρ_j(0) = 1,
    \\qquad σ = \\mathrm{clip}(e / e_\\mathrm{scale}, −1, 1)

The three networks of a channel share the input ``σ`` (the normalised tracking error; a one-input
network, not the optional two-input one), hence one basis evaluation per step. Learning is the
normalised instantaneous rule of Brown and Harris applied to gain scheduling, in relative form:

.. math::

    Δρ_j = \\Big[ η\\, r\\, σ_k \\frac{N_j(σ)}{\\sum_i N_i(σ)^2} − λ (ρ_j − 1) \\Big] Δt

with the learning signal ``r`` given by a :class:`LearningRule` and ``σ_k = σ_e, σ_ė, σ_∫`` for
``k_p, k_d, k_i``. Only the ``order`` active weights are touched per step; leakage on the others is
applied lazily and exactly (``ρ − 1`` decays by ``e^{−λ t}``) the next time they become active.
Projection is a clip of each weight to the gain box: since ``N_j ≥ 0`` and ``Σ N_j = 1``, the gain
then stays inside ``[lo, hi] · k_nom`` (the box whose corners the config checked to be Hurwitz).

The paper's own learning rule is in its missing section; this is the project's filling of it.
"""
from __future__ import annotations

import math
from types import ModuleType

import numpy as np

from companion.control.bspline import UniformBSplineBasis
from companion.control.config import BsnnConfig

__all__ = ["LearningRule", "FilteredErrorRule", "ErrorGradientRule", "GainNetworks", "make_rule"]


def _clip1(x: float) -> float:
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


class LearningRule:
    """The learning signal ``r`` of the update law; subclass to replace the rule."""

    name = "abstract"

    def signal(self, error: float, error_rate: float, error_scale: float, omega_c: float) -> float:
        """Normalised learning signal in [−1, 1] from the error (m or rad) and its rate."""
        raise NotImplementedError


class FilteredErrorRule(LearningRule):
    """``r = clip((e + ė/ω_c) / e_scale)``: zero exactly when the error decays at the designed rate."""

    name = "filtered_error"

    def signal(self, error: float, error_rate: float, error_scale: float, omega_c: float) -> float:
        return _clip1((error + error_rate / omega_c) / error_scale)


class ErrorGradientRule(LearningRule):
    """``r = clip(e / e_scale)``: the gradient of ½e² (kept for the ablation; CONTROL.md §6 says why it fails)."""

    name = "error_gradient"

    def signal(self, error: float, error_rate: float, error_scale: float, omega_c: float) -> float:
        return _clip1(error / error_scale)


def make_rule(name: str) -> LearningRule:
    """The rule called ``name`` (``filtered_error`` or ``error_gradient``)."""
    for cls in (FilteredErrorRule, ErrorGradientRule):
        if cls.name == name:
            return cls()
    raise ValueError(f"unknown learning rule {name!r}")


def _kernel() -> ModuleType:
    """The compiled step (:mod:`companion.control.bsnn_kernel`), imported when the first network is built."""
    from companion.control import bsnn_kernel

    return bsnn_kernel


class GainNetworks:
    """The three B-spline gain networks (k_p, k_d, k_i) of one channel.

    The step (:meth:`gains`, :meth:`learn`) is compiled (:mod:`companion.control.bsnn_kernel`): in plain
    Python it was 2.6 µs of a channel's update, compiled 0.9 µs, the same arithmetic in the same order,
    bit for bit (``tests/control/test_bsnn.py`` holds it to a plain-Python transcription). The state lives
    in numpy arrays the compiled step updates in place.

    Parameters
    ----------
    config : BsnnConfig
        Basis, learning rate ``η`` (1/s), leakage ``λ`` (1/s), gain box, rule, projection.
    nominal_gains : (float, float, float)
        ``(k_p, k_d, k_i)`` nominal, 1/s², 1/s, 1/s³.

    Attributes
    ----------
    weights : ndarray, shape (3, count)
        ρ of k_p, k_d, k_i per basis function, each brought up to date with leakage only when it is
        active (:meth:`snapshot` gives them all up to date).
    """

    __slots__ = ("basis", "rule", "nominal", "eta", "lam", "weights", "_stamp", "_state", "_k")

    def __init__(self, config: BsnnConfig, nominal_gains: tuple[float, float, float]) -> None:
        k = self._k = _kernel()
        self.basis = UniformBSplineBasis(config.basis_count, config.order)
        self.rule = make_rule(config.rule)
        self.nominal = tuple(float(g) for g in nominal_gains)
        self.eta = config.learning_rate_per_s
        self.lam = config.leakage_per_s
        n = config.basis_count
        self.weights = np.ones((3, n))  # ρ for k_p, k_d, k_i
        self._stamp = np.zeros(n)  # adaptation time at which each weight was last brought up to date
        st = np.zeros(k.STATE_SIZE)  # slot CLOCK, the adaptation time (s), advances only while learning
        st[k.LAM], st[k.ETA] = self.lam, self.eta
        st[k.INV_H], st[k.INTERVALS], st[k.ORDER] = self.basis._inv_h, self.basis.intervals, self.basis.order
        st[k.PROJECT] = 1.0 if config.projection == "box" else 0.0
        st[k.DECAY_DT], st[k.DECAY], st[k.ACTIVE] = -1.0, 1.0, -1.0  # no decay cached, no weights active yet
        bounds = (config.kp_bounds, config.kd_bounds, config.ki_bounds)
        st[k.LO:k.LO + 3] = [b[0] for b in bounds]
        st[k.HI:k.HI + 3] = [b[1] for b in bounds]
        st[k.NOM:k.NOM + 3] = self.nominal
        self._state = st

    def gains(self, sigma: float) -> tuple[float, float, float]:
        """Gains ``(k_p, k_d, k_i)`` at input ``σ`` ∈ [−1, 1]; brings the active weights' leakage up to date."""
        return self._k.gains(self.weights, self._stamp, self._state, sigma)  # type: ignore[no-any-return]

    def learn(self, r: float, sig_e: float, sig_de: float, sig_i: float, dt: float) -> None:
        """One learning step of length ``dt`` (s) on the weights active at the last :meth:`gains` call.

        ``r`` is the learning signal, ``sig_*`` the normalised error, error rate and error integral,
        all in [−1, 1].
        """
        self._k.learn(self.weights, self._stamp, self._state, r, sig_e, sig_de, sig_i, dt)

    def carry_from(self, old: GainNetworks) -> bool:
        """Continue with ``old``'s learnt weights ρ (factors on the nominal gains, so they carry over to
        other nominal gains); False, and nothing changed, when the bases differ."""
        if old._stamp.shape != self._stamp.shape or old.basis.order != self.basis.order:
            return False
        self.weights = old.weights.copy()
        self._stamp = old._stamp.copy()
        self._state[self._k.CLOCK] = old._state[self._k.CLOCK]
        return True

    def snapshot(self) -> list[list[float]]:
        """A copy of the weights ρ (3 × count), brought up to date with leakage."""
        now = float(self._state[self._k.CLOCK])
        decay = [math.exp(-self.lam * (now - t)) for t in self._stamp.tolist()]
        return [[1.0 + (rho - 1.0) * f for rho, f in zip(row, decay)] for row in self.weights.tolist()]

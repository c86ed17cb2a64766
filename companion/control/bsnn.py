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


class GainNetworks:
    """The three B-spline gain networks (k_p, k_d, k_i) of one channel.

    Parameters
    ----------
    config : BsnnConfig
        Basis, learning rate ``η`` (1/s), leakage ``λ`` (1/s), gain box, rule, projection.
    nominal_gains : (float, float, float)
        ``(k_p, k_d, k_i)`` nominal, 1/s², 1/s, 1/s³.
    """

    __slots__ = ("basis", "rule", "nominal", "eta", "lam", "weights", "_stamp", "_clock",
                 "_lo", "_hi", "_project", "_active", "_decay_dt", "_decay")

    def __init__(self, config: BsnnConfig, nominal_gains: tuple[float, float, float]) -> None:
        self.basis = UniformBSplineBasis(config.basis_count, config.order)
        self.rule = make_rule(config.rule)
        self.nominal = tuple(float(g) for g in nominal_gains)
        self.eta = config.learning_rate_per_s
        self.lam = config.leakage_per_s
        n = config.basis_count
        self.weights = [[1.0] * n for _ in range(3)]  # ρ for k_p, k_d, k_i
        self._stamp = [0.0] * n  # adaptation time at which each weight was last brought up to date
        self._clock = 0.0  # adaptation time (advances only while learning is enabled), s
        bounds = (config.kp_bounds, config.kd_bounds, config.ki_bounds)
        self._lo = tuple(b[0] for b in bounds)
        self._hi = tuple(b[1] for b in bounds)
        self._project = config.projection == "box"
        self._active: tuple[int, tuple[float, ...]] = (0, ())
        self._decay_dt = -1.0
        self._decay = 1.0

    def gains(self, sigma: float) -> tuple[float, float, float]:
        """Gains ``(k_p, k_d, k_i)`` at input ``σ`` ∈ [−1, 1]; brings the active weights' leakage up to date."""
        c, vals = self.basis.active(sigma)
        self._active = (c, vals)
        w0, w1, w2 = self.weights
        stamp, now = self._stamp, self._clock
        kp = kd = ki = 0.0
        j = c
        for n_i in vals:
            if stamp[j] != now:  # lazy, exact leakage: ρ − 1 decays by e^{−λ Δt} since last touched
                f = math.exp(-self.lam * (now - stamp[j]))
                w0[j] = 1.0 + (w0[j] - 1.0) * f
                w1[j] = 1.0 + (w1[j] - 1.0) * f
                w2[j] = 1.0 + (w2[j] - 1.0) * f
                stamp[j] = now
            kp += w0[j] * n_i
            kd += w1[j] * n_i
            ki += w2[j] * n_i
            j += 1
        nom = self.nominal
        return kp * nom[0], kd * nom[1], ki * nom[2]

    def learn(self, r: float, sig_e: float, sig_de: float, sig_i: float, dt: float) -> None:
        """One learning step of length ``dt`` (s) on the weights active at the last :meth:`gains` call.

        ``r`` is the learning signal, ``sig_*`` the normalised error, error rate and error integral,
        all in [−1, 1].
        """
        c, vals = self._active
        if not vals:
            return
        if dt != self._decay_dt:
            self._decay_dt, self._decay = dt, math.exp(-self.lam * dt)
        f = self._decay
        self._clock += dt
        now = self._clock
        norm = 0.0
        for n_i in vals:
            norm += n_i * n_i
        step = self.eta * r * dt / norm
        a0, a1, a2 = step * sig_e, step * sig_de, step * sig_i
        w0, w1, w2 = self.weights
        stamp = self._stamp
        project = self._project
        lo0, lo1, lo2 = self._lo
        hi0, hi1, hi2 = self._hi
        j = c
        for n_i in vals:
            r0 = 1.0 + (w0[j] - 1.0) * f + a0 * n_i
            r1 = 1.0 + (w1[j] - 1.0) * f + a1 * n_i
            r2 = 1.0 + (w2[j] - 1.0) * f + a2 * n_i
            if project:  # clip to the gain box: the whole projection (module docstring)
                r0 = lo0 if r0 < lo0 else (hi0 if r0 > hi0 else r0)
                r1 = lo1 if r1 < lo1 else (hi1 if r1 > hi1 else r1)
                r2 = lo2 if r2 < lo2 else (hi2 if r2 > hi2 else r2)
            w0[j] = r0
            w1[j] = r1
            w2[j] = r2
            stamp[j] = now
            j += 1

    def carry_from(self, old: GainNetworks) -> bool:
        """Continue with ``old``'s learnt weights ρ (factors on the nominal gains, so they carry over to
        other nominal gains); False, and nothing changed, when the bases differ."""
        if len(old._stamp) != len(self._stamp) or old.basis.order != self.basis.order:
            return False
        self.weights = [list(row) for row in old.weights]
        self._stamp = list(old._stamp)
        self._clock = old._clock
        return True

    def snapshot(self) -> list[list[float]]:
        """A copy of the weights ρ (3 × count), brought up to date with leakage."""
        out = []
        for g in range(3):
            row = []
            for j, rho in enumerate(self.weights[g]):
                row.append(1.0 + (rho - 1.0) * math.exp(-self.lam * (self._clock - self._stamp[j])))
            out.append(row)
        return out

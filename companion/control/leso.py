"""Linear extended state observer (LESO) for one channel ``γ̈ = v + ξ`` (paper eq. 12; CONTROL.md §4).

The state is extended with the lumped disturbance: extension 1 estimates ``[γ, γ̇, ξ]`` (classic
LADRC), extension 2 also ``ξ̇`` (GPI-style; tracks ramps in ξ without lag).

Discretisation, the unbiased way (Miklosovic, Radke and Gao, "Discrete implementation and
generalization of the extended state observer", ACC 2006): the *plant model*

.. math::

    \\dot x = A x + B v, \\quad y = C x, \\qquad A = \\text{shift}(n), \\; B = e_2, \\; C = e_1^T

is discretised exactly with a zero-order hold, ``Φ = e^{A dt}``, ``Γ = ∫_0^{dt} e^{Aτ} B dτ``, and the
observer runs in *current form* (predict with the last applied input, then correct with the newest
measurement):

.. math::

    \\bar x_k = Φ \\hat x_{k−1} + Γ v_{k−1}, \\qquad \\hat x_k = \\bar x_k + L (y_k − C \\bar x_k)

Its error obeys ``ε_k = (Φ − L C Φ) ε_{k−1}``; ``L`` places all ``n`` eigenvalues at
``z = e^{−ω_o dt}`` (Ackermann's formula on the pair ``(Φ, CΦ)``; scipy's ``place_poles`` refuses a
pole repeated more often than there are outputs). Because the model is exact, a coasting double
integrator (constant velocity, no disturbance) gives ``ξ̂ → 0`` exactly: no false damping, unlike the
matrix exponential of the continuous observer.

Two forms, by what is measured (CONTROL.md §4 allows the velocity as the observer's output):
``output = "position"`` measures γ and estimates ``[γ, γ̇, ξ(, ξ̇)]``; ``output = "velocity"`` measures
γ̇ (LOCAL_POSITION_NED's velocity, the gyro's body rates) and estimates ``[γ̇, ξ(, ξ̇)]`` with the same
construction one order lower. The velocity form's ξ̂ answers measurement noise with a gain of order
ω_o instead of ω_o², which is what keeps the observer usable under realistic sensor noise.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["Leso", "observer_matrices", "OUTPUTS"]

OUTPUTS = ("position", "velocity")


def observer_matrices(extension: int, omega_o: float, dt: float, output: str = "position",
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Φ, Γ, L)`` of the discrete current-form LESO.

    Parameters
    ----------
    extension : int
        1 or 2: how many disturbance states extend the chain.
    omega_o : float
        Observer bandwidth, rad/s; the discrete error poles sit at ``e^{−ω_o dt}``.
    dt : float
        Sample period, s.
    output : str
        ``"position"``: states ``[γ, γ̇, ξ(, ξ̇)]``, measured ``γ``, input into ``γ̈``.
        ``"velocity"``: states ``[γ̇, ξ(, ξ̇)]``, measured ``γ̇``, input into ``γ̈`` (one order less; ξ̂
        responds to measurement noise with gain ~ω_o instead of ~ω_o²).

    Returns
    -------
    Phi : ndarray, shape (n, n)
    Gamma : ndarray, shape (n,)
    L : ndarray, shape (n,)
    """
    if extension not in (1, 2):
        raise ValueError(f"extension must be 1 or 2, got {extension}")
    if output not in OUTPUTS:
        raise ValueError(f"output must be one of {OUTPUTS}, got {output!r}")
    if not (omega_o > 0.0 and dt > 0.0):
        raise ValueError(f"omega_o and dt must be > 0, got {omega_o}, {dt}")
    n = (2 if output == "position" else 1) + extension
    b = 1 if output == "position" else 0  # index of the state the input drives (γ̇)
    # A is nilpotent: e^{A dt} is upper-triangular Toeplitz with dt^k/k! on the k-th superdiagonal.
    phi = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            phi[i, j] = dt ** (j - i) / math.factorial(j - i)
    gamma = np.array([dt ** (b - i + 1) / math.factorial(b - i + 1) if i <= b else 0.0 for i in range(n)])
    h = phi[0, :]  # C Φ
    obs = np.vstack([h @ np.linalg.matrix_power(phi, k) for k in range(n)])
    beta = math.exp(-omega_o * dt)
    coeffs = np.poly(np.full(n, beta))  # (z − β)^n
    p_phi = sum(c * np.linalg.matrix_power(phi, n - k) for k, c in enumerate(coeffs))
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    gain = p_phi @ np.linalg.solve(obs, e_n)
    return phi, gamma, gain


class Leso:
    """Discrete current-form LESO of one channel (module docstring); plain floats in the step.

    Parameters
    ----------
    extension : int
        1 or 2.
    omega_o : float
        Bandwidth, rad/s.
    dt : float
        Nominal sample period, s (the gain is recomputed if :meth:`step` sees another one).
    output : str
        ``"position"`` (measure γ) or ``"velocity"`` (measure γ̇); see :func:`observer_matrices`.

    Attributes
    ----------
    z : list of float
        The estimate: ``[γ̂, γ̇̂, ξ̂(, ξ̇̂)]`` (position output) or ``[γ̇̂, ξ̂(, ξ̇̂)]`` (velocity output).
    """

    __slots__ = ("extension", "omega_o", "output", "z", "_dt", "_l", "_ready", "_xi")

    def __init__(self, extension: int, omega_o: float, dt: float, output: str = "position") -> None:
        self.extension = extension
        self.omega_o = omega_o
        self.output = output
        self._xi = 2 if output == "position" else 1  # index of ξ̂ in z
        self.z = [0.0] * (self._xi + extension)
        self._dt = -1.0
        self._l: tuple[float, ...] = ()
        self._ready = False
        self._set_dt(dt)

    def _set_dt(self, dt: float) -> None:
        _, _, gain = observer_matrices(self.extension, self.omega_o, dt, self.output)
        self._l = tuple(float(g) for g in gain)
        self._dt = dt

    def reset(self, y: float, y_dot: float = 0.0) -> None:
        """Start from a measured ``γ`` and ``γ̇`` with zero disturbance estimate."""
        head = [y, y_dot] if self.output == "position" else [y_dot]
        self.z = head + [0.0] * self.extension
        self._ready = True

    def carry_from(self, old: Leso, disturbance_shift: float = 0.0) -> bool:
        """Continue from ``old``'s estimates (same form and order; this observer's own bandwidth from here
        on), with ``disturbance_shift`` added to ξ̂ (the channel's acceleration unit). False, and nothing
        changed, when the forms differ."""
        if old.output != self.output or old.extension != self.extension:
            return False
        self.z = list(old.z)
        self.z[self._xi] += disturbance_shift
        self._ready = old._ready
        return True

    def step(self, y: float, v_prev: float, dt: float, y_dot: float = 0.0) -> None:
        """Predict with the input ``v_prev`` applied over the last ``dt`` s, then correct.

        The correction uses ``y`` (γ) in position form and ``y_dot`` (γ̇) in velocity form.
        """
        if not self._ready:
            self.reset(y, y_dot)
            return
        if abs(dt - self._dt) > 1e-9 * self._dt:
            self._set_dt(dt)
        z = self.z
        if self.output == "velocity":
            if self.extension == 1:
                z1, z2 = z
                p1 = z1 + dt * (z2 + v_prev)
                err = y_dot - p1
                l1, l2 = self._l
                z[0] = p1 + l1 * err
                z[1] = z2 + l2 * err
            else:
                z1, z2, z3 = z
                p1 = z1 + dt * (z2 + v_prev) + 0.5 * dt * dt * z3
                p2 = z2 + dt * z3
                err = y_dot - p1
                l1, l2, l3 = self._l
                z[0] = p1 + l1 * err
                z[1] = p2 + l2 * err
                z[2] = z3 + l3 * err
            return
        h2 = 0.5 * dt * dt
        if self.extension == 1:
            z1, z2, z3 = z
            p1 = z1 + dt * z2 + h2 * (z3 + v_prev)
            p2 = z2 + dt * (z3 + v_prev)
            err = y - p1
            l1, l2, l3 = self._l
            z[0] = p1 + l1 * err
            z[1] = p2 + l2 * err
            z[2] = z3 + l3 * err
        else:
            z1, z2, z3, z4 = z
            p1 = z1 + dt * z2 + h2 * (z3 + v_prev) + dt * h2 * z4 / 3.0
            p2 = z2 + dt * (z3 + v_prev) + h2 * z4
            p3 = z3 + dt * z4
            err = y - p1
            l1, l2, l3, l4 = self._l
            z[0] = p1 + l1 * err
            z[1] = p2 + l2 * err
            z[2] = p3 + l3 * err
            z[3] = z4 + l4 * err

    @property
    def disturbance(self) -> float:
        """ξ̂, the lumped-disturbance estimate, in the channel's acceleration unit."""
        return self.z[self._xi]

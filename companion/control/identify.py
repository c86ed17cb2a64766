"""Identification of how a vehicle answers its setpoints, from a short excited hover: pure numpy.

During the hover the companion adds two doublets to what it sends: one on the roll setpoint (±``roll``
rad, ``pulse`` s each) and, later, one on the thrust (±``thrust`` of the hover value). From what it sent
and what the telemetry showed it fits, by least squares over a grid of dead times and time constants,

- the attitude loop: measured roll = first-order lag (τ_att) of the roll setpoint delayed by d_att;
- the thrust: measured vertical acceleration = a − b · (first-order lag τ_T of the thrust delayed by
  d_T), whose b gives the normalised hover thrust ``g / b``.

The dead time seen is the round trip (setpoint delay + telemetry delay + the loop's own sampling);
it is split evenly between the two directions, which the telemetry alone cannot tell apart. Over
MAVLink the link's round trip is measured instead, by TIMESYNC (:attr:`Identified.link_round_trip_s`): the
thrust fit trades its dead time against its time constant (their sum is what it determines), and 1 cm/s
of velocity noise moved a link of 0 to 10 ms there. From the
response the bandwidths follow: the attitude reference model's ω_r from the vehicle's own attitude lag
(:func:`reference_bandwidth_for`), then the position loop's ω_c held below ``margin / T`` where ``T`` is the
loop's whole lag, with the observer at 16 ω_c (the defaults': 8 ω_c) (:func:`bandwidths_for`), and the
vertical loop's within the thrust's lag, its observer at 12 ω_c (:func:`vertical_bandwidths_for`).
A hover whose response is too small to fit is refused (:class:`IdentificationError`), and the caller
keeps its defaults. In a mission's own air (:func:`identify_in_flight`) the thrust is fitted over its
doublet's samples alone, on the measured vertical velocity, with a slow drift beside it.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import lfilter

from companion.control.config import ResponseConfig

__all__ = ["Excitation", "Identified", "IdentificationError", "ThrustNotIdentified", "identify", "identify_in_flight",
           "identify_attitude", "bandwidths_for", "corner_crossover_ratio", "crossover_rad_s",
           "reference_bandwidth_for", "vertical_bandwidths_for", "OBSERVER_RATIO"]

OBSERVER_RATIO = 2.0
"""The identified horizontal observer's ω_o over the defaults' ratio to ω_c (8): 16 ω_c
(:func:`bandwidths_for`)."""
MIN_ROLL_RAD = math.radians(0.5)
"""The smallest roll (rad) each way the doublet must take the setpoint and the vehicle to be fitted."""
DELAYS_S = tuple(0.005 * k for k in range(41))  # 0 to 200 ms
TIME_CONSTANTS_S = tuple(float(x) for x in np.geomspace(0.005, 1.0, 60))


class IdentificationError(ValueError):
    """The excited hover does not determine the response (too little excitation, or a poor fit)."""


class ThrustNotIdentified(IdentificationError):
    """The attitude loop fitted, the thrust did not: ``attitude`` is its (τ s, dead time s, R²)."""

    def __init__(self, message: str, attitude: tuple[float, float, float]) -> None:
        super().__init__(message)
        self.attitude = attitude


@dataclass(frozen=True, slots=True)
class Excitation:
    """The doublets added during the identification hover (module docstring); times from its start, s."""

    roll_rad: float = 0.05
    thrust_fraction: float = 0.06
    pulse_s: float = 0.6
    roll_start_s: float = 1.0
    thrust_start_s: float = 3.5
    duration_s: float = 6.0

    def roll_offset(self, t: float) -> float:
        """The roll setpoint's doublet at ``t`` (rad)."""
        return self._doublet(t - self.roll_start_s) * self.roll_rad

    def thrust_factor(self, t: float) -> float:
        """The thrust's doublet at ``t``, a factor on the thrust the controller asks for."""
        return 1.0 + self._doublet(t - self.thrust_start_s) * self.thrust_fraction

    def _doublet(self, tau: float) -> float:
        p = self.pulse_s
        return 1.0 if 0.0 <= tau < p else (-1.0 if p <= tau < 2 * p else 0.0)


@dataclass(frozen=True, slots=True)
class Identified:
    """What the hover showed: time constants and dead times (s), the normalised hover thrust, and the fit
    quality (R², 1 = perfect) of each part."""

    attitude_time_constant_s: float
    attitude_delay_s: float
    thrust_time_constant_s: float
    thrust_delay_s: float
    hover_thrust_normalized: float
    attitude_r2: float
    thrust_r2: float
    link_round_trip_s: float | None = None
    """The link's round trip as TIMESYNC measured it (s; a low percentile of the flight's samples), or ``None``
    (offline, or no reply): the thrust fit's dead time stands for it then."""

    def response(self) -> ResponseConfig:
        """The :class:`ResponseConfig` to fly with: the round trip split evenly both ways, measured when
        :attr:`link_round_trip_s` is known, else the thrust fit's dead time.

        With the round trip measured, the thrust's time constant takes the rest of the fit's whole lag,
        ``τ_T + d_T − round trip`` (at least 0): along the fit's valley a longer dead time buys a shorter
        time constant at nearly the same error, and their sum is the part that is well determined. On
        os4 (no link delay) with 1 cm/s velocity noise the fit read 10 ms of dead time and 19 ms of lag
        (36 ms and 0 without the noise); split as a 5 ms link each way, it shifted the reference of a
        1 m/s helix by 5 ms, 3.5 mm of error the measured 0 ms takes away (docs/controller.md)."""
        rtt = self.link_round_trip_s
        if rtt is None:
            d = 0.5 * self.thrust_delay_s
            return ResponseConfig(self.attitude_time_constant_s, self.attitude_delay_s, self.thrust_time_constant_s,
                                  d, d)
        tau_thr = max(0.0, self.thrust_time_constant_s + self.thrust_delay_s - rtt)
        return ResponseConfig(self.attitude_time_constant_s, self.attitude_delay_s, tau_thr, 0.5 * rtt, 0.5 * rtt)


def _lagged(u: np.ndarray, dt: float, delay_s: float, tau_s: float) -> np.ndarray:
    """``u`` delayed by ``delay_s`` (whole samples) then through a first-order lag ``tau_s`` (ZOH-exact),
    starting at rest at ``u[0]``."""
    y: np.ndarray = _lag_columns(_shifted_grid(u, [int(round(delay_s / dt))]), dt, tau_s)[:, 0]
    return y


def _grid_delays(dt: float) -> list[tuple[int, float]]:
    """The grid's distinct dead times in whole samples of ``dt``, each with the first of ``DELAYS_S`` that
    rounds to it (the one a scan in the grid's order keeps, and reports)."""
    out: list[tuple[int, float]] = []
    for d in DELAYS_S:
        k = int(round(d / dt))
        if not out or all(k != kk for kk, _ in out):
            out.append((k, d))
    return out


def _shifted_grid(u: np.ndarray, ks: Sequence[int]) -> np.ndarray:
    """``u`` delayed by each of ``ks`` samples (held at ``u[0]`` before it starts), as the columns of one
    (n, len(ks)) array: what :func:`_lagged` filters, for every dead time at once."""
    n = len(u)
    shifted = np.empty((n, len(ks)))
    for j, k in enumerate(ks):
        shifted[:, j] = np.concatenate([np.full(k, u[0]), u[: n - k]]) if k > 0 else u
    return shifted


def _lag_columns(shifted: np.ndarray, dt: float, tau_s: float) -> np.ndarray:
    """Every column of ``shifted`` through :func:`_lagged`'s first-order lag ``tau_s``, in one filter call
    along the columns (bit-identical to one call per column)."""
    a = math.exp(-dt / tau_s)
    y: np.ndarray = lfilter([1.0 - a], [1.0, -a], shifted, axis=0, zi=a * shifted[:1])[0]
    return y


def _sse_grid(q: np.ndarray | None, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The residual sum of squares of ``y ≈ F c + c_x · x[:, j]`` for every column ``j`` of ``x``, with the
    fixed columns ``F`` projected out through ``q``, an orthonormal basis of them (None: ``y ≈ x[:, j]``, no
    coefficient)."""
    if q is None:
        r = x - y[:, None]
        sse: np.ndarray = np.einsum("ij,ij->j", r, r)
        return sse
    yp = y - q @ (q.T @ y)
    xp = x - q @ (q.T @ x)
    xx = np.einsum("ij,ij->j", xp, xp)
    c = np.divide(xp.T @ yp, xx, out=np.zeros_like(xx), where=xx > 0.0)
    r = yp[:, None] - xp * c
    out: np.ndarray = np.einsum("ij,ij->j", r, r)
    return out


SCREEN_RTOL = 1e-9
"""The batched screen (:func:`_grid_search`) keeps every grid point whose residual is within this fraction of
the least, and decides among them exactly as a plain scan of the grid would."""


def _grid_search(screen: Callable[[np.ndarray], np.ndarray], exact: Callable[[float, float], float],
                 u: np.ndarray, dt: float, scale: float) -> tuple[float, float]:
    """The (delay s, τ s) of the grid (``TIME_CONSTANTS_S`` × ``DELAYS_S``, in that order) with the least
    residual, as a scan that keeps the first strictly smaller one finds it. ``screen(lagged)`` gives in one
    batch the residuals of the columns of ``lagged``: the input ``u`` through every dead time of the grid
    and one τ (:func:`_shifted_grid`, :func:`_lag_columns`; the residuals by :func:`_sse_grid`). That is about
    30 times faster than a least-squares solve per point: the scan took 0.7 s of one control step of
    ``fly --identify`` on this project's VM, while the vehicle flew on its last setpoint (PX4 leaves offboard
    when no setpoint has come for COM_OF_LOSS_T, 1 s by default: offboardCheck.cpp). ``exact(delay_s,
    tau)`` is the scan's own residual of one point; only the points the screen finds within ``SCREEN_RTOL``
    of its least (``scale``: the residual that counts as zero) are scanned with it, so that the batch's
    rounding, far below that, never changes what is chosen (tested against the plain scan)."""
    grid = _grid_delays(dt)
    shifted = _shifted_grid(u, [k for k, _ in grid])
    sse = np.array([screen(_lag_columns(shifted, dt, tau)) for tau in TIME_CONSTANTS_S])  # (τ, delay)
    least = float(sse.min())
    close = np.argwhere(sse <= least + SCREEN_RTOL * max(least, scale))  # row-major: the scan's order
    best = (math.inf, 0.0, 0.0)
    for i, j in close:
        tau, d = TIME_CONSTANTS_S[i], grid[j][1]
        e = exact(d, tau)
        if e < best[0]:
            best = (e, d, tau)
    return best[1], best[2]


def _fit(u: np.ndarray, y: np.ndarray, dt: float, affine: bool) -> tuple[float, float, float, np.ndarray]:
    """Best (delay, τ, R², coefficients) of ``y ≈ c0 + c1 · lag(u)`` (affine) or ``y ≈ lag(u)``, over the grid
    (:func:`_grid_search`)."""
    var = float(np.var(y)) * len(y)
    q = np.full((len(y), 1), 1.0 / math.sqrt(len(y))) if affine else None  # the intercept's unit column

    def exact(d: float, tau: float) -> tuple[float, np.ndarray]:
        x = _lagged(u, dt, d, tau)
        if affine:
            a = np.column_stack([np.ones_like(x), x])
            coef, *_ = np.linalg.lstsq(a, y, rcond=None)
            return float(np.sum((a @ coef - y) ** 2)), coef
        return float(np.sum((x - y) ** 2)), np.array([0.0, 1.0])

    d, tau = _grid_search(lambda lagged: _sse_grid(q, lagged, y), lambda d, tau: exact(d, tau)[0], u, dt,
                          1e-12 * var)
    sse, coef = exact(d, tau)
    return d, tau, 1.0 - sse / var if var > 0 else 0.0, coef


def _fit_velocity(u: np.ndarray, v: np.ndarray, dt: float, window: tuple[int, int],
                  drift_order: int) -> tuple[float, float, float, np.ndarray]:
    """Best (delay, τ, R², coefficients) of the vertical velocity over ``window`` (sample indices ``[i0, i1)``)
    as the integral of ``c0 + drift(t) + c1 · lag(u)``: an acceleration model fitted on the velocity, which
    is measured, not differentiated (a telemetry velocity with 1 cm/s of noise, differentiated at 100 Hz,
    gives 3 m/s² of noise against a 10 % doublet's 1 m/s²). ``drift`` is a polynomial in time of
    ``drift_order`` without a constant: a vertical force that changes slowly over the window (and the slow
    part of a loop's thrust against it). The lag runs over the whole record, so its state at ``i0`` is
    right. ``c0`` comes back as ``āz − c1 · mean(lag(u))`` over the window (``āz`` the velocity's change over
    the window's length), as the plain affine fit's intercept is; R² is the velocity's, over the window.
    Over the grid by :func:`_grid_search`."""
    i0, i1 = window
    n = i1 - i0
    yw = v[i0 + 1:i1 + 1] - v[i0]  # the velocity after each sample of the window, from its start
    s = np.linspace(-1.0, 1.0, n)
    drift = [np.cumsum(s ** k) * dt for k in range(1, drift_order + 1)]
    ones = np.cumsum(np.ones(n)) * dt
    q, _ = np.linalg.qr(np.column_stack([ones, *drift]))  # an orthonormal basis of the fixed columns
    mean_az = float(yw[-1]) / (n * dt)  # m/s², NED, over the window
    var = float(np.var(yw)) * n

    def exact(d: float, tau: float) -> tuple[float, np.ndarray]:
        x = _lagged(u, dt, d, tau)[i0:i1]
        a = np.column_stack([ones, *drift, np.cumsum(x) * dt])
        c, *_ = np.linalg.lstsq(a, yw, rcond=None)
        return float(np.sum((a @ c - yw) ** 2)), np.array([mean_az - c[-1] * float(np.mean(x)), c[-1]])

    def screen(lagged: np.ndarray) -> np.ndarray:
        return _sse_grid(q, np.cumsum(lagged[i0:i1], axis=0) * dt, yw)

    d, tau = _grid_search(screen, lambda d, tau: exact(d, tau)[0], u, dt, 1e-12 * var)
    sse, coef = exact(d, tau)
    return d, tau, 1.0 - sse / var if var > 0 else 0.0, coef


Samples = Sequence[float] | np.ndarray[Any, Any]


def identify(dt: float, roll_setpoint_rad: Samples, roll_measured_rad: Samples,
             thrust_normalized: Samples, vertical_accel_ned_m_s2: Samples,
             min_r2: float = 0.7, min_roll_rad: float = MIN_ROLL_RAD) -> Identified:
    """Fit the response (module docstring) from samples ``dt`` s apart: the roll setpoint sent and the
    roll measured (rad), the normalised thrust sent and the measured NED vertical acceleration (m/s²)."""
    rs, rm = np.asarray(roll_setpoint_rad, float), np.asarray(roll_measured_rad, float)
    th, az = np.asarray(thrust_normalized, float), np.asarray(vertical_accel_ned_m_s2, float)
    if not all(np.isfinite(x).all() for x in (rs, rm, th, az)) or len(rs) < 50:
        raise IdentificationError("the identification hover left too few or non-finite samples")
    _check_excitation(rs, rm, th, min_roll_rad)
    d_att, tau_att, r2_att = _fit_roll(rs, rm, dt)
    d_thr, tau_thr, r2_thr, coef = _fit(th, az, dt, affine=True)
    return _identified(tau_att, d_att, r2_att, tau_thr, d_thr, r2_thr, coef, min_r2)


def identify_in_flight(dt: float, roll_setpoint_rad: Samples, roll_measured_rad: Samples,
                       thrust_normalized: Samples, vertical_velocity_ned_m_s: Samples, thrust_window: tuple[int, int],
                       drift_order: int = 2, min_r2: float = 0.7) -> Identified:
    """:func:`identify` for the hover flown in a mission's own air (``fly --identify``,
    :mod:`companion.flight.identification`): the attitude as there, the thrust fitted on the measured vertical
    velocity (NED, m/s; one sample more than the commands) over ``thrust_window`` alone, the thrust doublet's
    samples, with a slow drift beside it (:func:`_fit_velocity`)."""
    rs, rm = np.asarray(roll_setpoint_rad, float), np.asarray(roll_measured_rad, float)
    th, vz = np.asarray(thrust_normalized, float), np.asarray(vertical_velocity_ned_m_s, float)
    i0, i1 = max(0, thrust_window[0]), min(len(th), len(vz) - 1, thrust_window[1])
    if not all(np.isfinite(x).all() for x in (rs, rm, th, vz)) or len(rs) < 50 or i1 - i0 < 20:
        raise IdentificationError("the identification hover left too few or non-finite samples")
    _check_excitation(rs, rm, th[i0:i1], MIN_ROLL_RAD)
    d_att, tau_att, r2_att = _fit_roll(rs, rm, dt)
    d_thr, tau_thr, r2_thr, coef = _fit_velocity(th, vz, dt, (i0, i1), drift_order)
    return _identified(tau_att, d_att, r2_att, tau_thr, d_thr, r2_thr, coef, min_r2)


def identify_attitude(dt: float, roll_setpoint_rad: Samples, roll_measured_rad: Samples,
                      min_r2: float = 0.7) -> tuple[float, float, float]:
    """The attitude loop alone, as :func:`identify` fits it: ``(τ s, dead time s, R²)`` of the roll measured
    (rad) against the roll setpoint sent, samples ``dt`` s apart. For a hover whose thrust doublet was cut
    short (:class:`~companion.flight.identification.IdentificationRun`); raises :class:`IdentificationError`
    when the roll did not move enough or does not fit."""
    rs, rm = np.asarray(roll_setpoint_rad, float), np.asarray(roll_measured_rad, float)
    if not (np.isfinite(rs).all() and np.isfinite(rm).all()) or len(rs) < 50:
        raise IdentificationError("the identification hover left too few or non-finite roll samples")
    if _roll_too_small(rs, rm, MIN_ROLL_RAD):
        raise IdentificationError(f"excitation too small: the roll setpoint spanned {math.degrees(np.ptp(rs)):.2f}° "
                                  f"(at least {2 * math.degrees(MIN_ROLL_RAD):.1f}° needed)")
    d, tau, r2 = _fit_roll(rs, rm, dt)
    if r2 < min_r2:
        raise IdentificationError(f"the roll does not fit a lag and a delay (R² {r2:.2f})")
    return tau, d, r2


def _fit_roll(rs: np.ndarray, rm: np.ndarray, dt: float) -> tuple[float, float, float]:
    """(delay s, τ s, R²) of the roll measured against the roll sent (rad), both about the sent roll's mean."""
    d, tau, r2, _ = _fit(rs - rs.mean(), rm - rs.mean(), dt, affine=False)
    return d, tau, r2


def _roll_too_small(rs: np.ndarray, rm: np.ndarray, min_roll_rad: float) -> bool:
    return bool(min(np.ptp(rs), np.ptp(rm)) < 2 * min_roll_rad)


def _check_excitation(rs: np.ndarray, rm: np.ndarray, th: np.ndarray, min_roll_rad: float) -> None:
    if _roll_too_small(rs, rm, min_roll_rad) or np.ptp(th) < 0.04 * max(float(np.mean(th)), 1e-3):
        raise IdentificationError(f"excitation too small: the roll setpoint spanned {math.degrees(np.ptp(rs)):.2f}° "
                                  f"(at least {2 * math.degrees(min_roll_rad):.1f}° needed), the thrust "
                                  f"{np.ptp(th):.3f}; the hover is held with the default bandwidths")


def _identified(tau_att: float, d_att: float, r2_att: float, tau_thr: float, d_thr: float, r2_thr: float,
                coef: np.ndarray, min_r2: float) -> Identified:
    if r2_att < min_r2 or r2_thr < min_r2 or not coef[1] < 0.0:
        message = (f"the response does not fit a lag and a delay (R² attitude {r2_att:.2f}, thrust {r2_thr:.2f}"
                   f"{'' if coef[1] < 0.0 else ', the thrust gain of the wrong sign'}); the hover is held with the "
                   "default bandwidths")
        if r2_att >= min_r2:
            raise ThrustNotIdentified(message, (tau_att, d_att, r2_att))
        raise IdentificationError(message)
    # a_z = c0 + c1 u (NED, down): c0 ≈ g with no thrust, c1 = −T_max/m; at hover a_z = 0
    return Identified(tau_att, d_att, tau_thr, d_thr, float(-coef[0] / coef[1]), r2_att, r2_thr)


def crossover_rad_s(kp: float, kd: float, ki: float) -> float:
    """Gain crossover (rad/s) of the position loop's PID on the double integrator,
    ``|k_p + j(k_d ω − k_i/ω)| = ω²`` (the one crossing: the left side falls as ω rises, ω² grows),
    by bisection; gains in 1/s², 1/s, 1/s³."""
    def above(w: float) -> bool:
        return w ** 4 >= kp * kp + (kd * w - ki / w) ** 2

    lo, hi = 1e-6, 1.0
    while not above(hi):
        lo, hi = hi, 2.0 * hi
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if above(mid) else (mid, hi)
    return 0.5 * (lo + hi)


def corner_crossover_ratio(gains: tuple[float, float, float], kp_bounds: tuple[float, float],
                           kd_bounds: tuple[float, float], ki_bounds: tuple[float, float]) -> float:
    """How much faster than the nominal gains' the gain networks can make the position loop: the largest
    crossover over the eight corners of the gain box (multiples of the nominal ``gains``), over the
    nominal crossover (:func:`crossover_rad_s`). 1.26 for the default box and poles (at k_p, k_d 1.25 and
    k_i 0.5: k_d sets the crossover as much as k_p, so it is not the √1.25 = 1.12 of k_p alone)."""
    kp, kd, ki = gains
    nominal = crossover_rad_s(kp, kd, ki)
    return max(crossover_rad_s(a * kp, b * kd, c * ki) for a in kp_bounds for b in kd_bounds
               for c in ki_bounds) / nominal


def reference_bandwidth_for(found: Identified, omega_r_default: float, lag_fraction: float = 0.125,
                            omega_r_max: float = 60.0) -> float:
    """ω_r (rad/s) of the attitude reference model (:class:`~companion.control.controller.ReferenceModel`)
    once the vehicle's attitude response is known: its lag ``2/ω_r`` at ``lag_fraction`` of the vehicle's
    own (τ_att + d_att), so ω_r = 16 / (τ_att + d_att) by default, never below the default (which must
    smooth the setpoint for a vehicle it does not know) and at most ``omega_r_max`` (or the default, if that
    is higher).

    The shaping is lag the companion adds itself: at the defaults' 20 rad/s its 0.1 s was half the horizontal
    loop's lag on the stiff micro_30g and two thirds on racer_250. Measured across the zoo (readme_zoo, 450
    runs, against ω_r 20 everywhere; with the SITL still applying the PX4 personality's roll and pitch rate
    feed-forward, which the fold now stands in for, docs/controller.md): bsnn's RMSE 10–51 % lower in steady
    wind and turbulence, up to 36 % in calm air and 27 % with a wrong mass (the median of the 30 cells 24 %
    lower; ladrc gains as much, pid 14 %), payload steps within 3 %; the worst cells racer_250 calm (+1 %) and
    25 % heavier (+5 %), where the 1.4× cap on ω_c already holds. Rotor saturation at worst 0.7 % (1.3 %
    before). The limits, measured: ω_r 100 on racer_250 (rate P 150 /s) put the shaped rate feed-forward's noise
    into its rotors, saturated 10 % of the time (0.1 % at 60); a uniform 40 saturated the sluggish heavy_550
    19 % of the time in one turbulent seed of three, where this rule gives it 30 (no saturation); a lag fraction
    of 1/5 was 5–16 % worse than 1/8 on px4_330, iris_450 and heavy_550 (the others reach 60 either way)."""
    own_lag = found.attitude_time_constant_s + found.attitude_delay_s
    wanted = 2.0 / (lag_fraction * own_lag) if own_lag > 0.0 else math.inf
    return min(max(omega_r_default, wanted), max(omega_r_default, omega_r_max))


def vertical_bandwidths_for(found: Identified, omega_c_default: float, omega_o_default: float,
                            corner_ratio: float = 1.0, margin: float = 0.4, raise_max: float = 1.4,
                            observer_ratio: float = 2.0) -> tuple[float, float]:
    """``(ω_c, ω_o)`` for the vertical channel: ω_c = ``margin`` / (the thrust's whole lag: the motors'
    time constant and the link's round trip) / ``corner_ratio`` (:func:`corner_crossover_ratio` of the
    vertical gains), at most ``raise_max`` × the default; ω_o at ``observer_ratio`` × the defaults' ratio to
    ω_c (6 ω_c on the defaults, so 12 ω_c: faster than the defaults for the horizontal channels' reason,
    the identified thrust response is in the observer's input).

    The defaults' ω_c 3 rad/s, ω_o 18 rad/s served every vehicle alike, though the thrust lag across the zoo
    runs from 26 ms (racer_250) to 171 ms (heavy_550: 80 ms motors, 90 ms round trip). Every zoo vehicle but
    heavy_550 (and iris_450, offline, just under it) is held at the 1.4× cap, 4.2 rad/s.

    The margin is what survives the fit's own error. It was 0.6, where ladrc and bsnn flew heavy_550's
    payload step best offline, on the dedicated hover's fit (ω_c 2.78; bsnn 0.0171 m against 0.0202 at 0.45):
    an observer-based loop there had about 20 % of ω_c to spare (at 3.5 ladrc nearly oscillated). The
    in-flight fit (``fly --identify``) reads heavy_550's thrust lag 12 % shorter in calm air (0.151 s) and up
    to 23 % shorter in turbulence (0.131 s), which put ω_c at 3.1–3.6 and ω_o at 38–43: over MAVLink the
    vertical loop limit-cycled at 1.15 Hz (the normalised thrust's std 0.3), ladrc flew the zoo's turbulent
    circle at 0.30–0.39 m in 2 seeds of 3, bsnn at 0.35–0.48 m with two landings judged impacts, and one bsnn
    payload step at 0.50 m. Offline the same 23 % short lag limit-cycles ladrc and bsnn in calm air (thrust
    std 12 N on a 27 N vehicle). Measured over MAVLink (zoo_circle_turbulence and zoo_payload_step after
    ``fly --identify``, seeds 1–3 to 5): at 0.5 bsnn still flew one turbulent seed at 0.43 m, at 0.45 at
    0.34 m; at 0.4 every flight of both kinds came in at 0.099–0.143 m in turbulence (ladrc 0.103–0.123) and
    0.031–0.034 m on the payload step, and 0.35 flew the same to 2 %: 0.4 is on the plateau, off the edge.
    The price is offline, on the dedicated fit's longer lag (ω_c 1.85): heavy_550's payload step, median of 5
    seeds, bsnn 0.0171 → 0.0234 m, ladrc 0.0184 → 0.0272, and pid, which has no observer to destabilise,
    0.036 → 0.094 (bsnn ÷ pid 0.47 → 0.25); its other cells within 5 %, iris_450's within 6 %.
    A slower observer (6 ω_c at margin 0.6) was worse over MAVLink: 8 of 20 flights over 0.3 m."""
    lag = found.thrust_time_constant_s + found.thrust_delay_s
    cap = raise_max * omega_c_default
    omega_c = min(cap, margin / lag / corner_ratio) if lag > 0.0 else cap
    return omega_c, observer_ratio * omega_o_default * omega_c / omega_c_default


def bandwidths_for(found: Identified, omega_c_default: float, omega_o_default: float,
                   reference_rad_s: float, corner_ratio: float = 1.0, margin: float = 0.79,
                   raise_max: float = 1.4, observer_ratio: float = OBSERVER_RATIO) -> tuple[float, float]:
    """``(ω_c, ω_o)`` for the horizontal channels: ω_c = ``margin`` / (the loop's whole lag: the attitude
    reference model 2/ω_r, the attitude loop's time constant, the thrust lag, and the dead time, the
    attitude's or the thrust's round trip, whichever is longer: horizontal acceleration comes from the
    tilt, so a loop that answers its setpoint later than the link's round trip adds that wait) divided by
    ``corner_ratio`` (:func:`corner_crossover_ratio`: the gain networks' fastest corner respects the margin
    too), and at most ``raise_max`` × the default (a stiff vehicle gets a faster loop than the defaults',
    which serve the whole zoo unidentified); ω_o at ``observer_ratio`` × the defaults' ratio to ω_c (16 ω_c:
    the identified response is in the observer's input, so ξ̂ can be faster than on the defaults, which
    must serve a vehicle they do not know).

    The margin 0.79 keeps the loop the earlier rule (0.7, √1.25 for the corner, the thrust's dead time)
    gave a vehicle whose attitude waits no longer than the link (the bundled SITL over MAVLink: ω_c 3.0,
    where bsnn's disturbed helix went from 0.049 m on the defaults to 0.037 m). Measured across the zoo
    (readme_zoo) against that rule: on heavy_550 (0.3 s attitude loop, 80 ms motors) in turbulence bsnn
    saturated its rotors 10–28 % of the time in 4 seeds of 5 and tilted to 45°; now never, 32°, 11 % less
    error. The vehicles whose attitude waits longer than the link (all of the zoo but racer_250) fly a
    loop up to 15 % slower for it: up to 27 % more RMSE for bsnn, 31 % for ladrc and 61 % for pid in calm
    air, wind, turbulence and with a wrong mass (the ratios to pid improve: pid loses most).
    With the 1.4 cap the stiff micro_30g and racer_250 track 30–43 % better than on the defaults.
    The observer at 12 ω_c rather than 8 ω_c (readme_zoo): bsnn 4–10 % less error in turbulence and 11–17 %
    in steady wind, calm air within 3 %, 1–3 % more with a wrong mass, no new rotor saturation; over
    MAVLink (ω_o 36 instead of 24) the disturbed helix 0.037 → 0.034 m, turbulence 0.050 → 0.045 m.
    At 16 ω_c rather than 12 (zoo_mavlink_identified on the truth; the cautious take-off config keeps 12):
    bsnn 0.88–1.00 of its one-seed error in every cell (median 0.94, calm cells within rounding), heavy_550 in
    turbulence 0.669 → 0.629× pid over three seeds, and its seed-3 flight from 2.2 % of its periods with a
    rotor clipped (35.9° of tilt) to 0.64 % (33.8°); racer_250's stiff loop in turbulence clips 0.62–0.83 %
    (0.16 %); over MAVLink on the bundled SITL (readme_mavlink_identified) bsnn's disturbed helix 0.034 →
    0.032 m, turbulence 0.058 → 0.054 m. Offline (readme_zoo, 2 seeds) 2 % less in the median cell, 4 % more
    at worst, rotor saturation at most 0.25 %. At 20 ω_c racer_250 clipped a rotor 1.65 % of the time in
    turbulence offline; at 28 ω_c calm cells lost up to 14 %."""
    lag = (2.0 / reference_rad_s + found.attitude_time_constant_s + found.thrust_time_constant_s
           + max(found.attitude_delay_s, found.thrust_delay_s))
    omega_c = min(raise_max * omega_c_default, margin / lag / corner_ratio)
    return omega_c, observer_ratio * omega_o_default * omega_c / omega_c_default

"""The metrics of a run, from its :class:`~mavlink_bridge.common.records.FlightLog`: the one definition of
``metrics.json``'s tracking, effort and observer figures (:class:`~mavlink_bridge.common.records.Metrics`),
shared by the offline simulator and the MAVLink flights' reports.
"""
from __future__ import annotations

from typing import Any, cast

import numpy as np

from mavlink_bridge.common.records import CHANNELS, FlightLog, Metrics

__all__ = ["compute_metrics", "settle_time", "mission_part", "truth_tracking", "MIN_MISSION_ROWS"]

MIN_MISSION_ROWS = 10
"""A flight whose mission has no more rows than this (it ended early) is scored on every row."""


def mission_part(log: FlightLog) -> FlightLog:
    """The rows of a flight's log that its metrics score: the mission proper (``in_mission``), or the
    whole flight when the mission has ``MIN_MISSION_ROWS`` rows or fewer."""
    keep = np.asarray(log["in_mission"], dtype=bool) if "in_mission" in log else None
    if keep is None or keep.sum() <= MIN_MISSION_ROWS:
        return log
    return cast(FlightLog, {k: np.asarray(v)[keep] for k, v in log.items()})


def truth_tracking(log: FlightLog, truth_t_s: np.ndarray, truth_position_ned_m: np.ndarray) -> dict[str, Any]:
    """A MAVLink flight scored on the simulator's truth instead of its telemetry (the offline simulator's
    ``rmse_position_m`` is on the truth already): over :func:`mission_part`, the true position at each row's
    ``vehicle_time_s`` (linear interpolation of ``truth_position_ned_m`` (n, 3), NED, m, sampled at
    ``truth_t_s`` (n,), the simulator's clock, s; ``sitl run --truth-log``) less the row's reference.

    Returns ``truth_rmse_position_m``, ``truth_max_error_position_m``, ``truth_rmse_position_axis_m`` (m), and
    ``telemetry_error_rms_m``: the RMS of the telemetry's position less the truth at the same instant (its noise
    and its delay). Raises ValueError when the log has no vehicle time or the truth does not cover the rows.
    """
    part = mission_part(log)
    if "vehicle_time_s" not in part:
        raise ValueError("the flight log has no vehicle_time_s column (a log of an older companion)")
    t = np.asarray(part["vehicle_time_s"], dtype=float)
    tt = np.asarray(truth_t_s, dtype=float)
    pt = np.asarray(truth_position_ned_m, dtype=float)
    if len(tt) < 2 or pt.shape != (len(tt), 3) or not np.all(np.diff(tt) > 0.0):
        raise ValueError(f"the truth is not a trajectory: {len(tt)} times, positions of shape {pt.shape}")
    if len(t) == 0 or t[0] < tt[0] - 1e-6 or t[-1] > tt[-1] + 1e-6:
        span = f"{t[0]:.3f}-{t[-1]:.3f} s" if len(t) else "no rows"
        raise ValueError(f"the truth ({tt[0]:.3f}-{tt[-1]:.3f} s) does not cover the flight's rows ({span})")
    true_ned_m = np.column_stack([np.interp(t, tt, pt[:, i]) for i in range(3)])
    e = true_ned_m - part["reference_ned_m"]
    en = np.linalg.norm(e, axis=1)
    telemetry_less_truth_m = np.linalg.norm(part["position_ned_m"] - true_ned_m, axis=1)
    return {"truth_rmse_position_m": float(np.sqrt(np.mean(en ** 2))),
            "truth_max_error_position_m": float(en.max()),
            "truth_rmse_position_axis_m": {a: float(np.sqrt(np.mean(e[:, i] ** 2))) for i, a in enumerate("xyz")},
            "telemetry_error_rms_m": float(np.sqrt(np.mean(telemetry_less_truth_m ** 2)))}


def settle_time(t: np.ndarray, err: np.ndarray, t_step: float | None, band_m: float) -> tuple[float | None, bool]:
    """Time after ``t_step`` from which ``err`` stays below ``band_m`` to the end; (None, True) without a step."""
    if t_step is None:
        return None, True
    after = t >= t_step
    if not after.any():
        return None, True
    e, ta = err[after], t[after]
    outside = np.nonzero(e > band_m)[0]
    if len(outside) == 0:
        return 0.0, True
    last = outside[-1]
    if last == len(e) - 1:
        return float(ta[-1] - t_step), False
    return float(ta[last + 1] - t_step), True


def compute_metrics(log: FlightLog, *, t_step: float | None, settle_band_m: float = 0.1) -> Metrics:
    """The metrics of a run from its log (the schema shared with the MAVLink flight report)."""
    t = log["t_s"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    e = log["position_ned_m"] - log["reference_ned_m"]
    en = np.linalg.norm(e, axis=1)
    d_yaw = log["euler_rad"][:, 2] - log["reference_euler_rad"][:, 2]
    yaw_err = (d_yaw + np.pi) % (2.0 * np.pi) - np.pi  # wrap_pi, on arrays
    settle, settled = settle_time(t, en, t_step, settle_band_m)
    m: Metrics = {
        "rmse_position_m": float(np.sqrt(np.mean(en ** 2))),
        "max_error_position_m": float(en.max()),
        "rmse_position_axis_m": {a: float(np.sqrt(np.mean(e[:, i] ** 2))) for i, a in enumerate("xyz")},
        "rmse_yaw_rad": float(np.sqrt(np.mean(yaw_err ** 2))),
        "settle_time_after_disturbance_s": settle,
        "settled_after_disturbance": settled,
        "settle_band_m": settle_band_m,
        "control_effort_n2s": float(np.sum(log["thrust_n"] ** 2) * dt),
        "rotor_saturation_fraction": float(np.mean(log["mixer_saturated"])) if "mixer_saturated" in log else None,
    }
    if "xi_lumped" in log:
        xi_hat, xi_true, xi_ext = log["xi_hat"], log["xi_lumped"], log["xi_external"]
        ok = np.isfinite(xi_true).all(axis=1)
        chans = CHANNELS[: xi_hat.shape[1]]  # six offline, the x, y, z channels behind an autopilot
        m["disturbance_estimate_rmse"] = {
            c: float(np.sqrt(np.mean((xi_hat[ok, i] - xi_true[ok, i]) ** 2))) for i, c in enumerate(chans)}
        m["external_disturbance_estimate_rmse"] = {
            c: float(np.sqrt(np.mean((xi_hat[ok, i] - xi_ext[ok, i]) ** 2))) for i, c in enumerate(chans)}
        m["disturbance_estimate_units"] = "m/s^2 (x, y, z), rad/s^2 (roll, pitch, yaw)"
    if "gains_rel" in log:
        g = log["gains_rel"]
        m["gain_range_rel"] = {c: [float(g[:, i, :].min()), float(g[:, i, :].max())]
                               for i, c in enumerate(CHANNELS[:g.shape[1]])}
    return m

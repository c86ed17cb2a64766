"""The metrics of a run, from its :class:`~mavlink_bridge.common.records.FlightLog`: the one definition of
``metrics.json``'s tracking, effort and observer figures (:class:`~mavlink_bridge.common.records.Metrics`),
shared by the offline simulator and the MAVLink flights' reports.
"""
from __future__ import annotations

import numpy as np

from mavlink_bridge.common.records import CHANNELS, FlightLog, Metrics

__all__ = ["compute_metrics", "settle_time"]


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

"""Flight reports: ``metrics.json``, the run's log (``log.npz``) and the PNG plots of
:mod:`mavlink_bridge.plots`; the log of a flight rebuilt from its ``.tlog``; and a flight's report scored
on the SITL's true trajectory (:func:`score_on_truth`)."""
from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np

from mavlink_bridge.common.records import FlightLog
from mavlink_bridge.plots import PLOT_FILES, plot_log

__all__ = ["write_report", "plot_log", "PLOT_FILES", "log_from_tlog", "score_on_truth"]


def score_on_truth(log_path: str | Path, truth_path: str | Path) -> dict[str, Any]:
    """A MAVLink flight's ``log.npz`` scored on the SITL's ``sitl run --truth-log`` file
    (:func:`~companion.offline.metrics.truth_tracking`: ``truth_rmse_position_m`` and the rest), or
    ``{"truth_tracking_error": why}`` when a file is missing or the two cannot be aligned."""
    from companion.offline.metrics import truth_tracking

    missing = [Path(p).name for p in (log_path, truth_path) if not Path(p).is_file()]
    if missing:
        return {"truth_tracking_error": f"no {', '.join(missing)}"}
    with np.load(log_path) as log, np.load(truth_path) as truth:
        try:
            return truth_tracking(cast(FlightLog, dict(log)), truth["t_s"], truth["position_ned_m"])
        except (KeyError, ValueError) as exc:
            return {"truth_tracking_error": str(exc)}


def write_report(log: FlightLog, metrics: Mapping[str, Any], out_dir: str | Path, title: str,
                 plots: bool = True) -> Path:
    """Write ``metrics.json``, ``log.npz`` and (unless ``plots`` is False) the plots into ``out_dir``;
    returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    np.savez_compressed(out / "log.npz", **cast(dict[str, Any], log))
    if plots:
        plot_log(log, out, title)
    return out


def log_from_tlog(path: str | Path) -> FlightLog:
    """Rebuild a flight log from a companion ``.tlog``: the vehicle's LOCAL_POSITION_NED and
    ATTITUDE_QUATERNION, the companion's SET_ATTITUDE_TARGET and its recorded reference
    (POSITION_TARGET_LOCAL_NED), joined on the vehicle's ``time_boot_ms``."""
    from mavlink_bridge.common.frames import euler_from_quat, is_unit_quaternion
    from mavlink_bridge.mavlink.tlog import read_tlog

    refs: dict[int, tuple] = {}
    sps: dict[int, tuple] = {}
    lpn: dict[int, tuple] = {}
    att: list[tuple[int, tuple]] = []
    for m in read_tlog(path, ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "SET_ATTITUDE_TARGET",
                              "POSITION_TARGET_LOCAL_NED"]):
        kind = m.get_type()
        if kind in ("SET_ATTITUDE_TARGET", "ATTITUDE_QUATERNION") and not is_unit_quaternion(
                tuple(m.q) if kind == "SET_ATTITUDE_TARGET" else (m.q1, m.q2, m.q3, m.q4)):
            continue  # a frame the companion dropped in flight (not an attitude) is not plotted either
        if kind == "POSITION_TARGET_LOCAL_NED":
            refs[m.time_boot_ms] = (m.x, m.y, m.z)
        elif kind == "SET_ATTITUDE_TARGET":
            sps[m.time_boot_ms] = (euler_from_quat(tuple(m.q)), m.thrust)
        elif kind == "LOCAL_POSITION_NED":
            lpn[m.time_boot_ms] = (m.x, m.y, m.z)
        else:
            att.append((m.time_boot_ms, euler_from_quat((m.q1, m.q2, m.q3, m.q4))))
    att_by_t = dict(att)
    times = sorted(t for t in refs if t in lpn and t in sps and t in att_by_t)
    if not times:
        raise ValueError(f"{path}: no flight found (no recorded reference joined with telemetry)")
    t0 = times[0]
    return FlightLog(t_s=np.array([(t - t0) / 1000.0 for t in times]),
                     position_ned_m=np.array([lpn[t] for t in times]),
                     reference_ned_m=np.array([refs[t] for t in times]),
                     euler_rad=np.array([att_by_t[t] for t in times]),
                     reference_euler_rad=np.array([sps[t][0] for t in times]),
                     thrust_normalized=np.array([sps[t][1] for t in times]))


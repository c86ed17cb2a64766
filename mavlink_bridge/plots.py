"""Flight plots from a run log (dict of arrays, SI units, NED): shared by the companion's reports and
the bridge's recordings (``mavlink-bridge plot``), so both draw the same figures.

Plots: position against reference per axis, the 3D path, tracking error, the adaptive gains over
time (relative to nominal), ξ̂ against the lumped and the applied external disturbance per channel
(when the log has the simulator's truth), thrust (and rotor commands with mixer saturation marked).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mavlink_bridge.common.records import FlightLog  # noqa: E402

__all__ = ["plot_log", "PLOT_FILES"]

PLOT_FILES = ("position.png", "path3d.png", "tracking_error.png", "gains.png", "disturbance.png",
              "actuators.png")
_CHANNELS = ("x", "y", "z", "roll", "pitch", "yaw")


def _mark_saturation(ax, t: np.ndarray, sat: np.ndarray) -> None:
    if sat.any():
        ax.fill_between(t, 0, 1, where=sat, transform=ax.get_xaxis_transform(), color="tab:red",
                        alpha=0.15, linewidth=0, label="mixer saturated")


def plot_log(log: FlightLog, out_dir: Path, title: str) -> list[Path]:
    """Draw the report's PNG plots from a run log into ``out_dir``; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t = log["t_s"]
    pos, ref = log["position_ned_m"], log["reference_ned_m"]
    written = []

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    for i, (ax, name) in enumerate(zip(axes, ("north", "east", "altitude"))):
        sign = -1.0 if i == 2 else 1.0
        ax.plot(t, sign * ref[:, i], "k--", lw=1, label="reference")
        ax.plot(t, sign * pos[:, i], lw=1.2, label="vehicle")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: position")
    written.append(_save(fig, out_dir / "position.png"))

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(ref[:, 1], ref[:, 0], -ref[:, 2], "k--", lw=1, label="reference")
    ax.plot(pos[:, 1], pos[:, 0], -pos[:, 2], lw=1.2, label="vehicle")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_zlabel("altitude [m]")
    ax.legend()
    ax.set_title(f"{title}: path")
    written.append(_save(fig, out_dir / "path3d.png"))

    fig, ax = plt.subplots(figsize=(9, 4))
    err = pos - ref
    for i, name in enumerate("xyz"):
        ax.plot(t, err[:, i], lw=0.9, label=f"e_{name}")
    ax.plot(t, np.linalg.norm(err, axis=1), "k", lw=1.2, label="|e|")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", ncol=4)
    ax.set_title(f"{title}: tracking error (NED)")
    written.append(_save(fig, out_dir / "tracking_error.png"))

    if "gains_rel" in log:
        g = log["gains_rel"]
        rows = 2 if g.shape[1] == 6 else 1
        fig, axes = plt.subplots(rows, 3, sharex=True, figsize=(11, 3 * rows + 0.5), squeeze=False)
        for i, ax in enumerate(axes.flat):
            for j, name in enumerate(("k_p", "k_d", "k_i")):
                ax.plot(t, g[:, i, j], lw=1, label=name)
            ax.set_title(_CHANNELS[i])
            ax.grid(alpha=0.3)
        axes[0, 0].legend()
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        for ax in axes[:, 0]:
            ax.set_ylabel("gain / nominal")
        fig.suptitle(f"{title}: gains from the B-spline networks")
        written.append(_save(fig, out_dir / "gains.png"))

    if "xi_hat" in log and "xi_lumped" in log:
        rows = 2 if log["xi_hat"].shape[1] == 6 else 1  # six offline; x, y, z behind an autopilot
        fig, axes = plt.subplots(rows, 3, sharex=True, figsize=(11, 3 * rows), squeeze=False)
        for i, ax in enumerate(axes.flat):
            ax.plot(t, log["xi_lumped"][:, i], color="0.6", lw=0.8, label="lumped ξ (truth)")
            ax.plot(t, log["xi_external"][:, i], "k--", lw=0.9, label="applied external")
            ax.plot(t, log["xi_hat"][:, i], lw=1.1, label="ξ̂ (LESO)")
            ax.set_title(_CHANNELS[i] + (" [m/s²]" if i < 3 else " [rad/s²]"))
            ax.grid(alpha=0.3)
            finite = np.isfinite(log["xi_lumped"][:, i])
            if finite.any():
                lo, hi = np.percentile(log["xi_lumped"][finite, i], [1, 99])
                pad = 0.3 * (hi - lo) + 1e-3
                ax.set_ylim(lo - pad, hi + pad)
        axes[0, 0].legend(fontsize=8)
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        fig.suptitle(f"{title}: disturbance estimate against truth")
        written.append(_save(fig, out_dir / "disturbance.png"))

    if "rotor_speed_cmd_rad_s" not in log:  # a flight over MAVLink: only the thrust the companion sent
        fig, ax = plt.subplots(figsize=(9, 3.5))
        if "thrust_cmd_n" in log:
            ax.plot(t, log["thrust_cmd_n"], lw=1.0, label="thrust setpoint")
            ax.set_ylabel("thrust [N]")
        else:
            ax.plot(t, log["thrust_normalized"], lw=1.0, label="SET_ATTITUDE_TARGET.thrust")
            ax.set_ylabel("thrust [normalised, 0–1]")
        if "xi_hat" in log:
            ax2 = ax.twinx()
            for i, name in enumerate("xyz"):
                ax2.plot(t, log["xi_hat"][:, i], lw=0.8, alpha=0.7, label=f"ξ̂_{name}")
            ax2.set_ylabel("ξ̂ [m/s²]")
            ax2.legend(loc="lower right", ncol=3)
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
        ax.set_title(f"{title}: thrust setpoint and disturbance estimate")
        written.append(_save(fig, out_dir / "actuators.png"))
        return written
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
    sat = log["mixer_saturated"].astype(bool)
    axes[0].plot(t, log["thrust_cmd_n"], lw=0.8, label="commanded")
    axes[0].plot(t, log["thrust_n"], lw=1.0, label="produced")
    axes[0].set_ylabel("thrust [N]")
    _mark_saturation(axes[0], t, sat)
    axes[0].legend(loc="upper right")
    for i in range(4):
        axes[1].plot(t, log["rotor_speed_cmd_rad_s"][:, i], lw=0.8, label=f"ω{i + 1}")
    _mark_saturation(axes[1], t, sat)
    axes[1].set_ylabel("rotor speed [rad/s]")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(loc="upper right", ncol=5)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title}: actuators")
    written.append(_save(fig, out_dir / "actuators.png"))
    return written


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path



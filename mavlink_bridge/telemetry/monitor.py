"""The live monitor: what every vehicle on Zenoh is doing, in a terminal (``mavlink-bridge monitor``).

:class:`MonitorState` is the pure part: it ingests ``(key, payload, now)`` samples, keeps per-key
rates and ages, and the latest facts per vehicle (mode, armed, position, attitude, tracking error,
gains, disturbance estimate). Malformed or foreign payloads are counted and skipped. :func:`render`
draws it with ``rich``: stale keys (no sample for 3 periods and at least 1 s) and failsafes flagged.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

from mavlink_bridge.mavlink.modes import mode_name

__all__ = ["MonitorState", "render"]

MAV_STATE_CRITICAL = 5


@dataclass
class _KeyStats:
    count: int = 0
    first: float = 0.0
    last: float = 0.0
    period: float = 0.0  # EWMA of the inter-arrival time, s

    def rate_hz(self) -> float:
        return 1.0 / self.period if self.period > 0 else 0.0


@dataclass
class MonitorState:
    keys: dict[str, _KeyStats] = field(default_factory=dict)
    vehicles: dict[str, dict] = field(default_factory=dict)
    bad_payloads: int = 0

    def ingest(self, key: str, payload: bytes, now: float) -> None:
        """One sample; ``now`` in s of the monitor's clock."""
        try:
            record = json.loads(payload)
            if not isinstance(record, dict) or "schema" not in record:
                raise ValueError("not one of ours")
        except (ValueError, UnicodeDecodeError):
            self.bad_payloads += 1
            return
        st = self.keys.setdefault(key, _KeyStats(first=now, last=now))
        if st.count:
            gap = now - st.last
            st.period = gap if st.period == 0 else 0.9 * st.period + 0.1 * gap
        st.count += 1
        st.last = now
        parts = key.split("/")
        if len(parts) < 3 or parts[0] != "uav":
            return
        v = self.vehicles.setdefault(parts[1], {})
        topic = "/".join(parts[2:])
        f = record.get("fields", {})
        if topic == "mavlink/HEARTBEAT" and record.get("component_id") == 1:
            v["mode"] = mode_name(f.get("autopilot", 0), f.get("custom_mode", 0))
            v["armed"] = bool(f.get("base_mode", 0) & 128)
            v["failsafe"] = f.get("system_status") == MAV_STATE_CRITICAL
        elif topic == "mavlink/LOCAL_POSITION_NED":
            v["position_ned_m"] = (f.get("x_m"), f.get("y_m"), f.get("z_m"))
        elif topic == "mavlink/ATTITUDE":
            v["attitude_deg"] = tuple(math.degrees(f.get(k) or 0.0) for k in ("roll_rad", "pitch_rad", "yaw_rad"))
        elif topic == "mavlink/STATUSTEXT":
            v["last_text"] = f.get("text")
        elif topic == "companion/tracking":
            v["error_m"] = record.get("error_norm_m")
            v["phase"] = record.get("phase")
        elif topic == "companion/gains":
            v["gains"] = {a: (g.get("kp_rel"), g.get("kd_rel"), g.get("ki_rel")) for a, g in record.items()
                          if isinstance(g, dict)}
        elif topic == "companion/observer":
            v["xi_hat"] = record.get("xi_hat_ned_m_s2")
        elif topic == "companion/status":
            v["companion_phase"] = record.get("phase")

    def stale(self, key: str, now: float) -> bool:
        st = self.keys[key]
        return now - st.last > max(1.0, 3.0 * st.period)


def _fmt(x, spec=".2f") -> str:
    return "—" if x is None else format(x, spec)


def render(state: MonitorState, now: float):
    """A ``rich`` renderable of the state (vehicles, then keys)."""
    from rich.console import Group
    from rich.table import Table

    vt = Table(title="vehicles", expand=True)
    for col in ("uav", "mode", "armed", "phase", "position NED [m]", "attitude [deg]", "error [m]",
                "gains k/k_nom (x)", "ξ̂ [m/s²]", "note"):
        vt.add_column(col)
    for sysid, v in sorted(state.vehicles.items()):
        pos = v.get("position_ned_m")
        att = v.get("attitude_deg")
        g = v.get("gains", {}).get("x")
        xi = v.get("xi_hat")
        note = "[bold red]FAILSAFE[/]" if v.get("failsafe") else (v.get("last_text") or "")
        vt.add_row(
            sysid,
            v.get("mode", "?"),
            "[green]armed[/]" if v.get("armed") else "disarmed",
            str(v.get("phase") or v.get("companion_phase") or "—"),
            " ".join(_fmt(p) for p in pos) if pos else "—",
            " ".join(_fmt(a, ".1f") for a in att) if att else "—",
            _fmt(v.get("error_m"), ".3f"),
            " ".join(_fmt(x) for x in g) if g else "—",
            " ".join(_fmt(x) for x in xi) if xi else "—",
            note,
        )
    kt = Table(title=f"keys ({state.bad_payloads} malformed payloads skipped)", expand=True)
    for col in ("key", "count", "rate [Hz]", "age [s]"):
        kt.add_column(col)
    for key, st in sorted(state.keys.items()):
        age = now - st.last
        flag = "[bold red]STALE[/] " if state.stale(key, now) else ""
        kt.add_row(key, str(st.count), f"{st.rate_hz():.1f}", f"{flag}{age:.2f}")
    return Group(vt, kt)

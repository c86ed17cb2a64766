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
from typing import Any

from mavlink_bridge.mavlink.modes import mode_name
from mavlink_bridge.telemetry.keys import MAX_KEYS, SCHEMA, is_scheme_key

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




def _num(x: Any) -> float | None:
    """A finite number from an untrusted payload, else None."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x) if math.isfinite(x) else None


def _int(x: Any) -> int | None:
    return x if isinstance(x, int) and not isinstance(x, bool) and 0 <= x < 2 ** 32 else None


def _vec(x: Any, n: int) -> tuple[float | None, ...] | None:
    if not isinstance(x, (list, tuple)) or len(x) != n:
        return None
    return tuple(_num(v) for v in x)


def _text(x: Any, limit: int = 80) -> str | None:
    """A string to display: escaped for rich markup (a ``[/]`` in a STATUSTEXT must not be markup)."""
    if not isinstance(x, str):
        return None
    from rich.markup import escape

    return escape(x[:limit])


@dataclass
class MonitorState:
    """The pure part of the monitor (module docstring). Every payload is untrusted: a field of the wrong
    type is dropped (``bad_fields``), a payload that is not one of ours is skipped (``bad_payloads``), a key
    outside the key scheme is ignored (``foreign_keys``); nothing raises."""

    keys: dict[str, _KeyStats] = field(default_factory=dict)
    vehicles: dict[str, dict[str, Any]] = field(default_factory=dict)
    bad_payloads: int = 0
    bad_fields: int = 0
    foreign_keys: int = 0

    def ingest(self, key: str, payload: bytes, now: float) -> None:
        """One sample; ``now`` in s of the monitor's clock."""
        full = key not in self.keys and len(self.keys) >= MAX_KEYS
        if not is_scheme_key(key) or full:
            self.foreign_keys += 1
            return
        try:
            record = json.loads(payload)
            if not isinstance(record, dict) or record.get("schema") != SCHEMA:
                raise ValueError("not one of ours")
        except (ValueError, UnicodeDecodeError, RecursionError):
            self.bad_payloads += 1
            return
        st = self.keys.setdefault(key, _KeyStats(first=now, last=now))
        if st.count:
            gap = now - st.last
            st.period = gap if st.period == 0 else 0.9 * st.period + 0.1 * gap
        st.count += 1
        st.last = now
        parts = key.split("/")
        v = self.vehicles.setdefault(parts[1], {})
        topic = "/".join(parts[2:])
        f = record.get("fields")
        f = f if isinstance(f, dict) else {}
        if topic == "mavlink/HEARTBEAT" and record.get("component_id") == 1:
            autopilot, custom, base = _int(f.get("autopilot")), _int(f.get("custom_mode")), _int(f.get("base_mode"))
            if autopilot is None or custom is None or base is None:
                self.bad_fields += 1
            else:
                v["mode"] = _text(mode_name(autopilot, custom))
                v["armed"] = bool(base & 128)
                v["failsafe"] = f.get("system_status") == MAV_STATE_CRITICAL
        elif topic == "mavlink/LOCAL_POSITION_NED":
            v["position_ned_m"] = (_num(f.get("x_m")), _num(f.get("y_m")), _num(f.get("z_m")))
        elif topic == "mavlink/ATTITUDE":
            angles = [_num(f.get(k)) for k in ("roll_rad", "pitch_rad", "yaw_rad")]
            v["attitude_deg"] = tuple(math.degrees(a) if a is not None else None for a in angles)
        elif topic == "mavlink/STATUSTEXT":
            v["last_text"] = _text(f.get("text"))
        elif topic == "companion/tracking":
            v["error_m"] = _num(record.get("error_norm_m"))
            v["phase"] = _text(record.get("phase"), 20)
        elif topic == "companion/gains":
            v["gains"] = {a: (_num(g.get("kp_rel")), _num(g.get("kd_rel")), _num(g.get("ki_rel")))
                          for a, g in record.items() if isinstance(g, dict) and a in ("x", "y", "z")}
        elif topic == "companion/observer":
            v["xi_hat"] = _vec(record.get("xi_hat_ned_m_s2"), 3)
        elif topic == "companion/status":
            v["companion_phase"] = _text(record.get("phase"), 20)

    def stale(self, key: str, now: float) -> bool:
        st = self.keys[key]
        return now - st.last > max(1.0, 3.0 * st.period)


def _fmt(x: float | None, spec: str = ".2f") -> str:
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
    kt = Table(title=f"keys ({state.bad_payloads} malformed payloads skipped, {state.bad_fields} bad fields, "
                     f"{state.foreign_keys} foreign keys ignored)", expand=True)
    for col in ("key", "count", "rate [Hz]", "age [s]"):
        kt.add_column(col)
    for key, st in sorted(state.keys.items()):
        age = now - st.last
        flag = "[bold red]STALE[/] " if state.stale(key, now) else ""
        kt.add_row(_text(key, 120) or "?", str(st.count), f"{st.rate_hz():.1f}", f"{flag}{age:.2f}")
    return Group(vt, kt)

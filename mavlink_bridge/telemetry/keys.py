"""The Zenoh key scheme and payload schemas of the project — in one place.

Keys (DESIGN.md): ``uav/<sysid>/mavlink/<MESSAGE_NAME>`` (every message from the vehicle),
``uav/<sysid>/companion/<topic>`` with topic in :data:`COMPANION_TOPICS`, ``uav/<sysid>/sitl/truth``
(ground truth and applied disturbance, for evaluation only), ``uav/<sysid>/<component>/alive``
(liveliness) and ``uav/<sysid>/<component>/stats`` (publisher drop counters).

Payloads are JSON objects with ``schema`` (:data:`SCHEMA`, a name and version), ``t_s`` (seconds: the
vehicle's time where it has one, else the publisher's monotonic clock) and fields named with their
units. Pure: no zenoh import.
"""
from __future__ import annotations

import math
import re

__all__ = ["SCHEMA", "COMPANION_TOPICS", "mavlink_key", "companion_key", "truth_key", "alive_key", "stats_key",
           "check_key_expr", "mavlink_record"]

SCHEMA = "bsnn-companion/telemetry/1"
COMPANION_TOPICS = ("setpoint", "tracking", "gains", "observer", "status", "identified")
_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$|^\*$|^\*\*$")


SCHEME_KEY = re.compile(r"^uav/(\d{1,3})/[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")
"""A concrete key of the scheme: ``uav/<sysid>/<component or kind>/...`` (what monitors and recorders accept)."""
MAX_KEYS = 500
"""How many distinct keys a monitor or recorder keeps; a flood of new keys beyond it is counted, not stored."""


def is_scheme_key(key: object) -> bool:
    """Whether ``key`` is a concrete key of this project's scheme (untrusted input: any type)."""
    return isinstance(key, str) and len(key) <= 200 and SCHEME_KEY.match(key) is not None


def mavlink_key(sysid: int, name: str) -> str:
    return f"uav/{sysid}/mavlink/{name}"


def companion_key(sysid: int, topic: str) -> str:
    if topic not in COMPANION_TOPICS:
        raise ValueError(f"unknown companion topic {topic!r}")
    return f"uav/{sysid}/companion/{topic}"


def truth_key(sysid: int) -> str:
    return f"uav/{sysid}/sitl/truth"


def alive_key(sysid: int, component: str) -> str:
    return f"uav/{sysid}/{component}/alive"


def stats_key(sysid: int, component: str) -> str:
    return f"uav/{sysid}/{component}/stats"


def check_key_expr(expr: str) -> str:
    """A key expression as the monitor/recorder accept it (slash-separated chunks, ``*``, ``**``);
    raises ``ValueError`` naming what is wrong."""
    if not expr or expr.startswith("/") or expr.endswith("/") or "//" in expr:
        raise ValueError(f"key expression {expr!r}: empty chunk or leading/trailing '/'")
    for chunk in expr.split("/"):
        if not _CHUNK.match(chunk):
            raise ValueError(f"key expression {expr!r}: chunk {chunk!r} has characters zenoh does not allow here")
    return expr


def _clean(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bytes, bytearray)):
        return value.decode(errors="replace").rstrip("\x00")
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def mavlink_record(msg, t_s: float, rx_wall_ns: int | None = None) -> dict:
    """A MAVLink message as a JSON-ready record: fields with their MAVLink units (``x_m``, ``vx_m_s``);
    ``rx_wall_ns`` (wall clock, ns) is when it was received, where known."""
    units = getattr(type(msg), "fieldunits_by_name", {}) or {}
    fields = {}
    for name in msg.get_fieldnames():
        unit = units.get(name)
        key = f"{name}_{unit.replace('/', '_').replace('*', '')}" if unit else name
        fields[key] = _clean(getattr(msg, name))
    rec = {"schema": SCHEMA, "t_s": t_s, "message": msg.get_type(), "system_id": msg.get_srcSystem(),
           "component_id": msg.get_srcComponent(), "fields": fields}
    if rx_wall_ns is not None:
        rec["rx_wall_ns"] = rx_wall_ns
    return rec

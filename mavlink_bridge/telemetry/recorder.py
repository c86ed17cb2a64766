"""The recorder: Zenoh samples into MCAP (JSON messages with a JSON schema; opens in Foxglove), and
the plots of a recording (``mavlink-bridge record`` / ``plot``).

Malformed or foreign payloads on a subscribed key are counted and skipped.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from mavlink_bridge.telemetry.keys import MAX_KEYS, SCHEMA, is_scheme_key

__all__ = ["McapRecorder", "read_mcap"]

JSON_SCHEMA = json.dumps({"title": SCHEMA, "type": "object", "required": ["schema", "t_s"],
                          "properties": {"schema": {"type": "string"}, "t_s": {"type": "number"}}}).encode()


class McapRecorder:
    """Write samples to an MCAP file, one channel per key."""

    def __init__(self, path: str | Path) -> None:
        from mcap.writer import Writer

        self.fh = Path(path).open("wb")
        self.writer = Writer(self.fh)
        self.writer.start(profile="", library="bsnn-companion")
        self.schema_id = self.writer.register_schema(SCHEMA, "jsonschema", JSON_SCHEMA)
        self.channels: dict[str, int] = {}
        self.written = 0
        self.malformed = 0
        self.foreign_keys = 0

    def add(self, key: str, payload: bytes, t_ns: int | None = None) -> bool:
        """Record one sample; a key outside the scheme (or past ``MAX_KEYS`` channels) or a payload that is
        not one of ours is counted and skipped. Returns whether it was written."""
        if not is_scheme_key(key) or (key not in self.channels and len(self.channels) >= MAX_KEYS):
            self.foreign_keys += 1
            return False
        try:
            record = json.loads(payload)
            if not isinstance(record, dict) or record.get("schema") != SCHEMA:
                raise ValueError
        except (ValueError, UnicodeDecodeError, RecursionError):
            self.malformed += 1
            return False
        ch = self.channels.get(key)
        if ch is None:
            ch = self.channels[key] = self.writer.register_channel(key, "json", self.schema_id)
        t = t_ns if t_ns is not None else time.time_ns()
        self.writer.add_message(ch, log_time=t, data=payload, publish_time=t)
        self.written += 1
        return True

    def close(self) -> None:
        self.writer.finish()
        self.fh.close()


def read_mcap(path: str | Path) -> dict[str, list[dict]]:
    """All messages of a recording, by key (topic), in order."""
    from mcap.reader import make_reader

    out: dict[str, list[dict]] = {}
    with Path(path).open("rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out

"""Telemetry logs (``.tlog``): pymavlink's format, an 8-byte big-endian µs timestamp before each frame.

Readable by pymavlink's ``mavlogdump.py`` and by :func:`read_tlog` here.
"""
from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from pathlib import Path

__all__ = ["TlogWriter", "read_tlog"]


class TlogWriter:
    """Append frames to a ``.tlog`` (``path = None``: write nothing)."""

    def __init__(self, path: str | Path | None) -> None:
        self.fh = Path(path).open("wb") if path is not None else None

    def write(self, frame: bytes) -> None:
        if self.fh is not None:
            self.fh.write(struct.pack(">Q", int(time.time() * 1e6)) + frame)

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()


def read_tlog(path: str | Path, types: list[str] | None = None) -> Iterator:
    """The decoded messages of a ``.tlog`` (only ``types`` when given), in order."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    try:
        while (m := conn.recv_match(type=types)) is not None:
            yield m
    finally:
        conn.close()

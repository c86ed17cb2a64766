"""MAVLink 2 message signing, per the MAVLink signing rules (https://mavlink.io/en/guide/message_signing.html):

- the **key** is 32 bytes, read from a file (64 hex digits, or the 32 raw bytes), never from a command line;
- the **timestamp** is in units of 10 µs since 2015-01-01 00:00 UTC, initialised from the wall clock,
  monotonic, one more for each frame sent, and never behind the clock when a frame is sent;
- a receiver keeps the last timestamp per stream (link id, system, component) and rejects one that does
  not increase; a new stream is accepted only within one minute of its own timestamp;
- the state (our timestamp and the streams' last timestamps) is **persisted** in a small JSON file, so a
  frame replayed from an earlier run, or a frame dated 2015, is rejected after a restart too.

Two departures from pymavlink's own ``check_signature``, which this replaces on each codec: the
signature is verified *before* a timestamp is accepted (pymavlink records the timestamp of a frame whose
signature then fails, so one forged frame dated far ahead locks a stream out), and the persisted streams
are loaded at start.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.common.configfile import write_json_atomic

__all__ = ["Signing", "load_key", "timestamp_now", "EPOCH_2015_S", "NEW_STREAM_WINDOW", "SigningKeyError"]

EPOCH_2015_S = 1420070400.0
"""2015-01-01 00:00:00 UTC, the signing epoch, in Unix seconds."""
NEW_STREAM_WINDOW = 6_000_000
"""One minute in 10 µs units: how far behind our clock a new stream's first timestamp may be."""
MAX_STREAMS = 256
"""Streams remembered (and persisted); the least recently heard are forgotten first."""


class SigningKeyError(ValueError):
    """A key file that cannot be used: missing, unreadable, or not 32 bytes."""


def timestamp_now(clock: Callable[[], float] = time.time) -> int:
    """The signing timestamp of the wall clock: 10 µs units since 2015-01-01 UTC."""
    return max(0, int((clock() - EPOCH_2015_S) * 100_000))


def load_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path``: 64 hex digits (whitespace ignored) or the 32 raw bytes."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(f"{p}: no such key file") from None
    except OSError as exc:
        raise SigningKeyError(f"{p}: cannot be read: {exc.strerror}") from None
    if len(raw) == 32 and not all(chr(b) in "0123456789abcdefABCDEF" for b in raw):
        return raw
    try:
        key = bytes.fromhex(raw.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        raise SigningKeyError(f"{p}: a signing key file holds 64 hex digits (or 32 raw bytes)") from None
    if len(key) != 32:
        raise SigningKeyError(f"{p}: a signing key is 32 bytes (64 hex digits), this one is {len(key)}")
    return key


class Signing:
    """The signing state of one process: its key, its timestamp and the streams it has heard.

    Parameters
    ----------
    key : bytes
        The 32-byte secret.
    state_file : path or None
        Where the timestamps are kept across runs (JSON); None keeps them in memory only.
    link_id : int
        Our link id (0-255) in the frames we sign.
    clock : callable
        Unix time in s (injected for tests).
    """

    def __init__(self, key: bytes, state_file: str | Path | None = None, link_id: int = 0,
                 clock: Callable[[], float] = time.time) -> None:
        if len(key) != 32:
            raise SigningKeyError("a MAVLink 2 signing key is 32 bytes")
        self.key = key
        self.state_file = Path(state_file) if state_file is not None else None
        self.clock = clock
        self.state = mavlink.MAVLinkSigning()
        self.state.secret_key = key
        self.state.sign_outgoing = True
        self.state.link_id = link_id
        self.state.allow_unsigned_callback = lambda _mav, _msgid: False
        self.rejected_replay = 0
        self.rejected_signature = 0
        persisted_ts, streams = self._load()
        self.state.timestamp = max(timestamp_now(clock), persisted_ts + 1)
        self.state.stream_timestamps.update(streams)

    def _load(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        if self.state_file is None or not self.state_file.is_file():
            return 0, {}
        try:
            data = json.loads(self.state_file.read_text())
            ts = int(data["timestamp"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in data.get("streams", [])}
            return ts, streams
        except (OSError, ValueError, KeyError, TypeError):
            # an unreadable state file must not open the door to replays: trust the clock, which is
            # ahead of any earlier run's timestamps unless the clock went back
            return 0, {}

    def attach(self, mav: Any) -> None:
        """Sign ``mav``'s frames and check its incoming ones with this state (shared by every codec of
        the process)."""
        mav.signing = self.state
        mav.check_signature = self._check

    def before_send(self) -> None:
        """Keep the outgoing timestamp no earlier than the clock (monotonic: never goes back)."""
        now = timestamp_now(self.clock)
        if now > self.state.timestamp:
            self.state.timestamp = now

    def _check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """Signature first, then the timestamp rules (module docstring)."""
        digest = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            self.rejected_signature += 1
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], src_system, src_component)
        streams = self.state.stream_timestamps
        last = streams.get(stream)
        if last is not None and timestamp <= last:
            self.rejected_replay += 1
            return False
        if last is None and timestamp + NEW_STREAM_WINDOW < self.state.timestamp:
            self.rejected_replay += 1
            return False
        streams.pop(stream, None)
        streams[stream] = timestamp  # most recent last: the oldest are forgotten first
        while len(streams) > MAX_STREAMS:
            streams.pop(next(iter(streams)))
        if timestamp > self.state.timestamp:
            self.state.timestamp = timestamp
        return True

    def save(self) -> None:
        """Persist the timestamps (atomically: a temporary file, then a rename). Errors are the caller's."""
        if self.state_file is None:
            return
        data = {"timestamp": self.state.timestamp,
                "streams": [[*k, t] for k, t in self.state.stream_timestamps.items()]}
        write_json_atomic(self.state_file, data)

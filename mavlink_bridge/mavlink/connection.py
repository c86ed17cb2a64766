"""Connection strings: pymavlink style (``udpin:127.0.0.1:14540``, ``udpout:…``, ``tcp:…`` connects,
``tcpin:…`` listens, a serial device) and MAVSDK style (``udp://:14540`` listens, ``udpout://host:port`` sends first).

Pure parsing; :func:`parse_connection` raises ``ValueError`` with the reason for anything else.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["ConnectionSpec", "parse_connection"]


@dataclass(frozen=True, slots=True)
class ConnectionSpec:
    """A parsed connection: ``kind`` is ``udpin``, ``udpout``, ``tcp`` (client), ``tcpin`` (server) or ``serial``."""

    kind: str
    host: str
    port: int
    device: str = ""
    baud: int = 57600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def _port(text: str, whole: str) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise ValueError(f"{whole!r}: port must be 1-65535, got {text!r}")
    return int(text)


def parse_connection(text: str) -> ConnectionSpec:
    """Parse a connection string (module docstring)."""
    s = text.strip()
    m = re.fullmatch(r"(udp|udpin|udpout|tcp)://([^:/]*):(\d+)", s)
    if m:  # MAVSDK style: udp:// listens (udpin), udpout:// sends first
        scheme, host, port = m.groups()
        kind = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp"}[scheme]
        default = "0.0.0.0" if kind == "udpin" else "127.0.0.1"
        return ConnectionSpec(kind, host or default, _port(port, s))
    m = re.fullmatch(r"(udpin|udpout|udp|tcp|tcpin):([^:]+):(\w+)", s)
    if m:
        kind, host, port = m.groups()
        kind = "udpin" if kind == "udp" else kind
        return ConnectionSpec(kind, host, _port(port, s))
    m = re.fullmatch(r"serial:(/dev/[\w./-]+|COM\d+)(?::(\d+))?", s) or \
        re.fullmatch(r"(/dev/[\w./-]+|COM\d+)(?:[:,](\d+))?", s)
    if m:
        return ConnectionSpec("serial", "", 0, m.group(1), int(m.group(2) or 57600))
    raise ValueError(f"{text!r} is not a connection string (use udpin:HOST:PORT, udpout:HOST:PORT, "
                     "tcp:HOST:PORT, udp://:PORT or serial:DEVICE:BAUD)")

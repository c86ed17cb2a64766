"""Flights of the companion against the SITL over real UDP, and a relay between them that injects faults.

Shared by the flight tests (``tests/test_flight.py``) and the fault tests (``tests/test_faults.py``).
"""
from __future__ import annotations

import heapq
import json
import random
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from tests.sitl.conftest import REPO, free_udp_port


class Flight:
    """A SITL (lockstep unless ``--speed`` is given, sending to the companion's port, plus an observer
    port) and a companion run. The SITL writes its ground truth to ``truth_path`` when it stops."""

    def __init__(self, tmp: Path, *sitl_args: str, scenario: str | None = "helix_disturbed") -> None:
        self.port, self.observer_port = free_udp_port(), free_udp_port()
        self.truth_path = tmp / f"truth-{self.port}.json"
        args = ["--mavlink", f"udpout:127.0.0.1:{self.port}", "--mavlink", f"udpin:127.0.0.1:{self.observer_port}",
                "--log-level", "WARNING", "--duration", "300", "--truth-summary", str(self.truth_path)]
        if not any(a == "--speed" for a in sitl_args):
            args += ["--speed", "lockstep"]
        if scenario:
            args += ["--scenario", str(REPO / "configs" / "scenarios" / f"{scenario}.toml")]
        self.sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", *args, *sitl_args], cwd=REPO,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.tmp = tmp

    def companion_args(self, *extra: str, report: str = "rep", mission: str = "helix", lockstep: bool = True):
        return [sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{self.port}",
                "--mission", str(REPO / "configs" / "missions" / f"{mission}.toml"),
                "--report", str(self.tmp / report), *(["--lockstep"] if lockstep else []), *extra]

    def fly(self, *extra: str, report: str = "rep", timeout: float = 240, **kw):
        r = subprocess.run(self.companion_args(*extra, report=report, **kw), cwd=REPO, capture_output=True,
                           text=True, timeout=timeout)
        path = self.tmp / report / "metrics.json"
        metrics = json.loads(path.read_text()) if path.exists() else {}
        return r, metrics

    def close(self) -> None:
        if self.sitl.poll() is None:
            self.sitl.terminate()
        self.sitl.wait(10)

    def truth(self) -> dict[str, Any]:
        """Stop the SITL and read what really happened (``sitl run --truth-summary``)."""
        self.close()
        return json.loads(self.truth_path.read_text())


Edit = Callable[[Any], Any]
"""A frame edit: gets the decoded pymavlink message, returns it (changed or not), or None to drop it."""


class Relay:
    """A UDP relay between the SITL (which sends to ``listen_port``) and the companion (``forward_port``).

    Faults, each settable while it runs: ``drop`` (probability per datagram, seeded), ``blackout`` (an
    Event: nothing from the vehicle), ``delay_s`` (added to every datagram, each way, wall time), and the
    frame edits ``to_companion`` and ``to_vehicle``. An edited frame is re-encoded with real pymavlink
    (its sender, sequence number and a fresh CRC), so the receiver sees a well-formed, plausible lie.
    Runs on its own thread and stops by itself after ``max_s``."""

    def __init__(self, listen_port: int, forward_port: int, drop: float = 0.0, seed: int = 1,
                 max_s: float = 240.0) -> None:
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", listen_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.forward = ("127.0.0.1", forward_port)
        self.drop, self.rng = drop, random.Random(seed)
        self.blackout = threading.Event()
        self.delay_s = 0.0
        self.to_companion: Edit | None = None
        self.to_vehicle: Edit | None = None
        self.stopped = threading.Event()
        self.dropped = self.passed = self.edited = 0
        self.vehicle: tuple[str, int] | None = None
        self.max_s = max_s
        self._parsers = {id(self.a): mavlink2.MAVLink(None), id(self.b): mavlink2.MAVLink(None)}
        for p in self._parsers.values():
            p.robust_parsing = True
        self._packer = mavlink2.MAVLink(None)
        self._queue: list[tuple[float, int, bytes, socket.socket, tuple[str, int]]] = []
        self._n = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _edit(self, sock: socket.socket, data: bytes, edit: Edit | None) -> bytes | None:
        if edit is None:
            return data
        out = b""
        msgs = self._parsers[id(sock)].parse_buffer(data) or []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            new = edit(msg)
            if new is None:
                continue
            if new is msg and not getattr(msg, "_edited", False):
                out += bytes(msg.get_msgbuf())
                continue
            self.edited += 1
            p = self._packer
            p.srcSystem, p.srcComponent, p.seq = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq()
            out += new.pack(p)
        return out or None

    def _run(self) -> None:
        end = time.monotonic() + self.max_s
        while not self.stopped.is_set() and time.monotonic() < end:
            now = time.monotonic()
            q = self._queue
            while q and q[0][0] <= now:
                _, _, late, late_out, late_to = heapq.heappop(q)
                self._send(late_out, late, late_to)
            ready, _, _ = select.select([self.a, self.b], [], [], 0.002 if q else 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.a:
                    self.vehicle = addr
                    lost = self.blackout.is_set() or self.rng.random() < self.drop
                    target: tuple[str, int] | None = self.forward
                    edited = self._edit(sock, data, self.to_companion)
                else:
                    lost = self.rng.random() < self.drop
                    target = self.vehicle
                    edited = self._edit(sock, data, self.to_vehicle)
                if lost or target is None or edited is None:
                    self.dropped += 1
                    continue
                out = self.b if sock is self.a else self.a
                if self.delay_s > 0.0:
                    self._n += 1
                    heapq.heappush(q, (now + self.delay_s, self._n, edited, out, target))
                else:
                    self._send(out, edited, target)

    def _send(self, out: socket.socket, data: bytes, target: tuple[str, int]) -> None:
        try:
            out.sendto(data, target)
            self.passed += 1
        except OSError:
            self.dropped += 1

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(5)
        self.a.close()
        self.b.close()


def edited(msg: Any, **fields: float) -> Any:
    """``msg`` with ``fields`` changed, marked for re-encoding by the relay."""
    for k, v in fields.items():
        setattr(msg, k, v)
    msg._edited = True
    return msg


def flight_overlay(path: Path, extra: str) -> Path:
    """An overlay on the bundled default.toml with ``extra`` tables; returns ``path``."""
    path.write_text(extra + "\n")
    return path

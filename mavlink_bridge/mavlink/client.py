"""A MAVLink client link: talk to one vehicle over any :class:`~mavlink_bridge.mavlink.endpoints.Endpoint`,
wait for messages by deadline, send commands with ACK and retry (PX4/MAVSDK timing: 0.5 s per try, 3
retries; px4-offboard-wire.md R6.8).

Used by the companion and by the tests; it never sleeps blindly: every wait polls the socket until a
deadline.
"""
from __future__ import annotations

import math
import select
import time
from collections import deque
from collections.abc import Callable

from mavlink_bridge.mavlink.commands import CommandOutcome, CommandTracker, ack_test, answers_for
from mavlink_bridge.mavlink.connection import parse_connection
from mavlink_bridge.mavlink.endpoints import Endpoint, open_endpoint
from mavlink_bridge.mavlink.signing import Signing
from mavlink_bridge.mavlink.wire import Codec, mavlink

__all__ = ["VehicleLink", "CommandError", "CommandOutcome"]


class CommandError(RuntimeError):
    """A command failed: ``result`` is the MAV_RESULT (None on timeout), ``text`` any STATUSTEXT seen."""

    def __init__(self, command: int, result: int | None, text: str = "") -> None:
        self.command, self.result, self.text = command, result, text
        what = "no ACK" if result is None else mavlink.enums["MAV_RESULT"][result].name
        super().__init__(f"command {command}: {what}" + (f" ({text})" if text else ""))


class VehicleLink:
    """One link to a vehicle. ``connection`` is a connection string (``udpout:`` sends first,
    ``udpin:`` waits for the vehicle, ``tcp:`` connects to a TCP server) or an open
    :class:`~mavlink_bridge.mavlink.endpoints.Endpoint`; ``system``/``component`` our identity (a GCS by
    default)."""

    def __init__(self, connection: str | Endpoint, system: int = 245, component: int = 190, target_system: int = 1,
                 signing_key: bytes | None = None, signing: Signing | None = None) -> None:
        self.endpoint = open_endpoint(parse_connection(connection)) if isinstance(connection, str) else connection
        self.codec = Codec(system, component, signing_key, signing)
        self.target = target_system
        self.backlog: deque = deque(maxlen=2000)  # messages not yet consumed by a wait()
        self.texts: list[str] = []
        self.listeners: list[Callable] = []

    @property
    def mav(self):
        return self.codec.mav

    def send(self, msg) -> None:
        self.endpoint.send(self.codec.encode(msg), self.codec.stats)

    def send_bytes(self, data: bytes) -> None:
        self.endpoint.send(data, self.codec.stats)

    def poll(self, timeout_s: float = 0.0) -> list:
        """Messages that arrived within ``timeout_s`` (returns at the first datagram); they also go to
        the backlog that :meth:`wait` searches first."""
        ready, _, _ = select.select(self.endpoint.selectables(), [], [], max(0.0, timeout_s))
        out = []
        if ready:
            for data, addr in self.endpoint.recv():
                for m in self.codec.decode(data, self.endpoint.stream):
                    m.link_address = addr  # where it came from (the companion routes to its vehicle's)
                    if m.get_type() == "STATUSTEXT":
                        self.texts.append(m.text)
                    for fn in self.listeners:
                        fn(m)
                    out.append(m)
        self.backlog.extend(out)
        return out

    def wait(self, predicate: Callable | str, timeout_s: float = 5.0):
        """The first message (of type ``predicate``, or for which ``predicate(msg)``) before the deadline,
        from the backlog first; the messages before it in the backlog are dropped from it."""
        test = (lambda m: m.get_type() == predicate) if isinstance(predicate, str) else predicate
        deadline = time.monotonic() + timeout_s
        while True:
            while self.backlog:
                m = self.backlog.popleft()
                if test(m):
                    return m
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.poll(min(left, 0.05))

    def drain(self) -> None:
        """Forget the backlog (so that the next wait sees only what arrives from now on)."""
        self.poll(0.0)
        self.backlog.clear()

    def command(self, command: int, *params: float, timeout_s: float = 0.5, retries: int = 3,
                target_component: int = 1, use_int: bool = False,
                on_wait: Callable[[], None] | None = None) -> CommandOutcome:
        """Send COMMAND_LONG (or COMMAND_INT) until an ACK comes; raise :class:`CommandError` unless ACCEPTED.

        The blocking form of :class:`~mavlink_bridge.mavlink.commands.CommandTracker`: it polls the link
        until the tracker has an outcome. ``on_wait`` is called while waiting (e.g. to keep a setpoint
        stream alive).
        """
        p = list(params) + [math.nan] * (7 - len(params))
        if use_int:
            msg = self.mav.command_int_encode(self.target, target_component, 0, command, 0, 0, *p[:4],
                                              int(0 if math.isnan(p[4]) else p[4]),
                                              int(0 if math.isnan(p[5]) else p[5]), p[6])
        else:
            msg = self.mav.command_long_encode(self.target, target_component, command, 0, *p)
        text_mark = len(self.texts)
        tracker = CommandTracker(self.send, timeout_s, retries)
        own = (self.codec.mav.srcSystem, self.codec.mav.srcComponent)  # the ACK is addressed to us
        tracker.start(str(command), time.monotonic(), [msg], ack_test(command))
        while True:
            if on_wait is not None:
                on_wait()
            answers = answers_for(self.poll(0.01), (self.target, target_component or 1), own)
            outcome = tracker.check(time.monotonic(), answers)
            if outcome is None:
                continue
            text = " ".join(self.texts[text_mark:])
            if outcome.reply is not None:
                self.backlog.remove(outcome.reply)
            if outcome.accepted:
                return outcome
            raise CommandError(command, outcome.result, text)

    def connect(self, timeout_s: float = 10.0, hello_period_s: float = 0.2):
        """Send GCS heartbeats until the autopilot's HEARTBEAT (component 1) arrives; returns it or None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            hb = self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1,
                           min(hello_period_s, max(0.0, deadline - time.monotonic())))
            if hb is not None:
                self.target = hb.get_srcSystem()
                return hb
        return None

    def close(self) -> None:
        if self.codec.signer is not None:
            try:
                self.codec.signer.save()
            except OSError:
                pass  # the timestamps fall back to the clock next time; the flight's result stands
        self.endpoint.close()

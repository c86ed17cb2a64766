"""Commands with ACK and retry, without blocking: one :class:`CommandTracker` for every caller.

PX4 and MAVSDK retry a COMMAND_LONG that got no COMMAND_ACK after 0.5 s, three times
(px4-offboard-wire.md R6.8). The tracker does exactly that, driven by the caller's clock and the
messages the caller received: the companion's flight loop feeds it on every tick (so the setpoint
stream never stops for a command), and :meth:`VehicleLink.command <mavlink_bridge.mavlink.client.VehicleLink.command>`
builds the blocking form on it.

A command is one or more frames and an *acceptance test* ``accept(msg) -> True | False | None``: True
(accepted), False (refused), None (not this message). :func:`ack_test` is the usual one (COMMAND_ACK
of that command, ACCEPTED or not); a PARAM_SET is confirmed by its PARAM_VALUE instead.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mavlink_bridge.mavlink.modes import MavResult

__all__ = ["CommandTracker", "CommandOutcome", "ack_test", "AcceptTest", "answers_for"]

AcceptTest = Callable[[Any], "bool | None"]
"""``accept(msg)``: True accepted, False refused, None not an answer to this command."""


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """How a command ended: ``accepted``; ``reply`` the message that decided (None: no answer in time)."""

    name: str
    accepted: bool
    tries: int
    reply: Any = None

    @property
    def result(self) -> int | None:
        """The MAV_RESULT of a COMMAND_ACK reply (None for another reply or none)."""
        r = self.reply
        return int(r.result) if r is not None and r.get_type() == "COMMAND_ACK" else None


@dataclass
class _Pending:
    name: str
    frames: Sequence[Any]
    accept: AcceptTest
    tries: int
    deadline: float


def ack_test(command: int, needed: int = 1) -> AcceptTest:
    """Accept on ``needed`` COMMAND_ACKs ACCEPTED for ``command`` (several frames of one command, e.g.
    two SET_MESSAGE_INTERVALs); refuse on the first ACK with another result."""
    seen = 0

    def test(m: Any) -> bool | None:
        nonlocal seen
        if m.get_type() != "COMMAND_ACK" or m.command != command:
            return None
        if m.result != MavResult.ACCEPTED:
            return False
        seen += 1
        return True if seen >= needed else None

    return test


def answers_for(received: Sequence[Any], vehicle: tuple[int, int], own: tuple[int, int]) -> list[Any]:
    """What in ``received`` may answer our commands: the vehicle's own frames (its system and component id),
    and of those addressed (a COMMAND_ACK's ``target_system`` and ``target_component``, MAVLink 2 extensions)
    only those to ``own`` ids or to no one (0: a MAVLink 1 sender; ArduPilot acknowledges a reboot so).

    PX4 and ArduPilot address each COMMAND_ACK to the command's sender (MavlinkReceiver::acknowledge,
    src/modules/mavlink/mavlink_receiver.cpp; GCS_MAVLINK::handle_command_long,
    libraries/GCS_MAVLink/GCS_Common.cpp). Any COMMAND_ACK of the right command was taken before: another
    system's (a second vehicle, a forged frame on the companion's port), or the vehicle's answer to a ground
    station's command seen through a router, was our command's outcome; a LAND acknowledged so ended the
    companion's hold of a vehicle that never took it."""
    v_sys, v_comp = vehicle
    o_sys, o_comp = own
    out = []
    for m in received:
        if m.get_srcSystem() != v_sys or m.get_srcComponent() != v_comp:
            continue
        if getattr(m, "target_system", 0) not in (0, o_sys) or getattr(m, "target_component", 0) not in (0, o_comp):
            continue
        out.append(m)
    return out


class CommandTracker:
    """At most one command in flight; resent on timeout, up to ``retries`` times.

    Parameters
    ----------
    send : callable
        Sends one pymavlink message (encodes, logs, writes to the link).
    timeout_s : float
        Time to wait for an answer before resending, s (0.5 s like PX4 and MAVSDK).
    retries : int
        Resends after the first try (3 like PX4 and MAVSDK).
    """

    def __init__(self, send: Callable[[Any], None], timeout_s: float = 0.5, retries: int = 3) -> None:
        self.send = send
        self.timeout_s = timeout_s
        self.retries = retries
        self.pending: _Pending | None = None
        self.total_retries = 0

    @property
    def busy(self) -> bool:
        return self.pending is not None

    def start(self, name: str, now: float, frames: Sequence[Any], accept: AcceptTest) -> None:
        """Send ``frames`` now (``now`` on the caller's clock, s) and track the answer."""
        if self.pending is not None:
            raise RuntimeError(f"command {self.pending.name!r} is still in flight")
        self.pending = _Pending(name, list(frames), accept, 1, now + self.timeout_s)
        for f in frames:
            self.send(f)

    def check(self, now: float, received: Sequence[Any]) -> CommandOutcome | None:
        """Look at what arrived; returns the outcome once the command is answered or out of tries."""
        p = self.pending
        if p is None:
            return None
        for m in received:
            verdict = p.accept(m)
            if verdict is not None:
                self.pending = None
                return CommandOutcome(p.name, verdict, p.tries, m)
        if now >= p.deadline:
            if p.tries > self.retries:
                self.pending = None
                return CommandOutcome(p.name, False, p.tries, None)
            p.tries += 1
            self.total_retries += 1
            p.deadline = now + self.timeout_s
            for f in p.frames:
                self.send(f)
        return None

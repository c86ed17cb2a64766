"""MAVLink transports behind one :class:`Endpoint` protocol, chosen by the connection string's kind.

The contract, stated once here (every transport's contract test is ``tests/mavlink/test_endpoints.py``):

- ``stream``: False for datagrams (each ``recv`` item is whole frames: UDP), True for a byte stream
  (frames may split across items: TCP, serial); the codec keeps a partial frame only for streams;
- ``selectables()``: the sockets to ``select`` on for "data waiting" (an in-memory endpoint rings a
  socketpair), so one ``select`` serves any mix of endpoints;
- ``recv()``: every ``(bytes, peer address)`` waiting now, never blocking, never raising for a peer
  that went away;
- ``send(data, stats)``: to the peer(s), never blocking, a failure counted in ``stats.send_errors``;
- ``route_to(address)``: from now on send to that peer alone (``None``: every peer again); a transport
  with one peer ignores it;
- ``close()``.

Adding a transport: write a class with that shape and decorate it with ``@register_endpoint("kind")``
for the connection-string kinds it serves (:mod:`mavlink_bridge.mavlink.connection` parses them);
:func:`open_endpoint` then opens it, with no dispatch to edit.
"""
from __future__ import annotations

import errno
import os
import socket
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

from mavlink_bridge.mavlink.connection import ConnectionSpec
from mavlink_bridge.mavlink.wire import WireStats

__all__ = ["Endpoint", "register_endpoint", "open_endpoint", "ENDPOINT_KINDS", "UdpEndpoint", "TcpEndpoint",
           "SerialEndpoint", "MemoryEndpoint", "memory_pair"]

Address = tuple[str, int]


class Endpoint(Protocol):
    """A MAVLink transport (module docstring)."""

    stream: bool

    def selectables(self) -> list[socket.socket]: ...

    def recv(self) -> list[tuple[bytes, Address]]: ...

    def send(self, data: bytes, stats: WireStats | None = None) -> None: ...

    def route_to(self, address: Address | None) -> None: ...

    def close(self) -> None: ...


ENDPOINT_KINDS: dict[str, Callable[[ConnectionSpec], Endpoint]] = {}
"""Connection-string kind → the transport that opens it."""

E = TypeVar("E")


def register_endpoint(*kinds: str) -> Callable[[E], E]:
    """Class decorator: the transport for these connection-string kinds."""

    def register(cls: E) -> E:
        for k in kinds:
            if k in ENDPOINT_KINDS:
                raise ValueError(f"a transport for {k!r} is registered already")
            ENDPOINT_KINDS[k] = cls  # type: ignore[assignment]
        return cls

    return register


def open_endpoint(spec: ConnectionSpec) -> Endpoint:
    """The endpoint for a parsed connection; ``ValueError`` with the reason for a kind with no transport."""
    factory = ENDPOINT_KINDS.get(spec.kind)
    if factory is None:
        raise ValueError(f"{spec}: {spec.kind} links are not implemented; use "
                         + ", ".join(sorted(ENDPOINT_KINDS)))
    return factory(spec)


@register_endpoint("udpin", "udpout")
class UdpEndpoint:
    """One UDP endpoint. ``udpin`` binds and answers the peers that have spoken; ``udpout`` sends to a
    fixed address from an ephemeral port and hears the replies.

    The ``udpin`` peer table is bounded: at most ``max_peers`` (the one heard from longest ago makes room
    for a new one), and a peer silent for ``peer_timeout_s`` expires (60 s: MAVLink peers send a HEARTBEAT
    every second, and a listener that sent once and then only listens still has a minute). New peers are
    rate-limited (a bucket of ``new_peers_per_s``, ``max_peers`` deep): beyond it a newcomer's datagram
    is still read, but the newcomer is not answered until the flood stops (``peers_refused``), so a flood
    of spoofed source ports cannot push the real peers out of the table.
    :meth:`route_to` sends to one peer alone (the vehicle, once the companion has locked on to it), so
    spoofed or foreign source addresses never get a copy of a setpoint. Non-blocking; :meth:`recv`
    returns ``(data, addr)`` datagrams until none is waiting. ``clock`` is injectable for tests.
    """

    stream = False

    def __init__(self, spec: ConnectionSpec, recv_buffer_bytes: int = 4 << 20, max_peers: int = 16,
                 peer_timeout_s: float = 60.0, clock: Callable[[], float] = time.monotonic,
                 new_peers_per_s: float = 4.0) -> None:
        if spec.kind not in ("udpin", "udpout"):
            raise ValueError(f"{spec}: only udpin and udpout endpoints are supported here")
        self.spec = spec
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
        except OSError:
            pass
        self.max_peers, self.peer_timeout_s, self.clock = max_peers, peer_timeout_s, clock
        self.route: Address | None = None
        self.peers_expired = 0
        self.peers_refused = 0
        self.new_peers_per_s = new_peers_per_s
        self._tokens, self._tokens_at = float(max_peers), clock()
        if spec.kind == "udpin":
            self.sock.bind((spec.host, spec.port))
            self.peers: dict[tuple[str, int], float] = {}
        else:
            self.sock.bind(("127.0.0.1" if spec.host.startswith("127.") else "0.0.0.0", 0))
            self.peers = {(spec.host, spec.port): clock()}
        self.sock.setblocking(False)

    def route_to(self, address: Address | None) -> None:
        """Send to ``address`` alone from now on (``None``: to every peer)."""
        self.route = address

    def _heard(self, addr: Address) -> None:
        now = self.clock()
        peers = self.peers
        if addr not in peers:
            self._tokens = min(float(self.max_peers), self._tokens + (now - self._tokens_at) * self.new_peers_per_s)
            self._tokens_at = now
            if self._tokens < 1.0:
                self.peers_refused += 1
                return
            self._tokens -= 1.0
        if addr not in peers and len(peers) >= self.max_peers:
            stale = [a for a, t in peers.items() if now - t > self.peer_timeout_s]
            for a in stale or [min(peers, key=peers.__getitem__)]:
                del peers[a]
                self.peers_expired += 1
        peers[addr] = now

    def selectables(self) -> list[socket.socket]:
        return [self.sock]

    def recv(self, max_datagrams: int = 256) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED from an ICMP for an earlier send
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                raise
            if self.spec.kind == "udpin":
                self._heard(addr)
            out.append((data, addr))
        return out

    def _targets(self) -> list[Address]:
        if self.route is not None:
            return [self.route]
        if self.spec.kind == "udpin":  # expire the silent ones
            now = self.clock()
            for a in [a for a, t in self.peers.items() if now - t > self.peer_timeout_s]:
                del self.peers[a]
                self.peers_expired += 1
        return list(self.peers)

    def send(self, data: bytes, stats: WireStats | None = None) -> None:
        """Send to the routed peer, else to every live peer (a ``udpin`` endpoint with none sends nowhere)."""
        for addr in self._targets():
            try:
                self.sock.sendto(data, addr)
                if stats is not None:
                    stats.sent += 1
            except OSError:
                if stats is not None:
                    stats.send_errors += 1

    def close(self) -> None:
        self.sock.close()


@register_endpoint("tcp", "tcpin")
class TcpEndpoint:
    """A MAVLink byte stream over TCP: ``tcp`` connects to a server, ``tcpin`` listens and serves one
    client at a time (a new client replaces the old one, as pymavlink's tcpin does). Same interface as
    :class:`UdpEndpoint`; ``stream`` tells the decoder to keep partial frames between chunks."""

    stream = True

    def __init__(self, spec: ConnectionSpec, connect_timeout_s: float = 5.0) -> None:
        if spec.kind not in ("tcp", "tcpin"):
            raise ValueError(f"{spec}: not a TCP connection")
        self.spec = spec
        self.listener: socket.socket | None = None
        self.conn: socket.socket | None = None
        if spec.kind == "tcpin":
            self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((spec.host, spec.port))
            self.listener.listen(1)
            self.listener.setblocking(False)
        else:
            self.conn = socket.create_connection((spec.host, spec.port), timeout=connect_timeout_s)
            self._setup(self.conn)

    @staticmethod
    def _setup(sock: socket.socket) -> None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)

    @property
    def sock(self) -> socket.socket:
        """The socket to wait on: the client connection, else the listener."""
        return self.conn if self.conn is not None else self.listener  # type: ignore[return-value]

    def selectables(self) -> list[socket.socket]:
        return [s for s in (self.listener, self.conn) if s is not None]

    @property
    def peers(self) -> dict:
        return {self.spec.host: 0.0} if self.conn is not None else {}

    def recv(self, max_chunks: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        if self.listener is not None:
            try:
                conn, _addr = self.listener.accept()
                if self.conn is not None:
                    self.conn.close()
                self.conn = conn
                self._setup(conn)
            except (BlockingIOError, InterruptedError):
                pass
        out = []
        for _ in range(max_chunks):
            if self.conn is None:
                break
            try:
                data = self.conn.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                data = b""
            if not data:  # the peer closed
                self.conn.close()
                self.conn = None
                break
            out.append((data, (self.spec.host, self.spec.port)))
        return out

    def route_to(self, address: Address | None) -> None:
        """One peer: nothing to route."""

    def send(self, data: bytes, stats: WireStats | None = None) -> None:
        if self.conn is None:
            return
        try:
            self.conn.sendall(data)
            if stats is not None:
                stats.sent += 1
        except (BlockingIOError, OSError):
            if stats is not None:
                stats.send_errors += 1

    def close(self) -> None:
        for s in self.selectables():
            s.close()


class _Fd:
    """A file descriptor with ``fileno()``, for ``select`` beside the sockets."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def fileno(self) -> int:
        return self.fd


BAUD_RATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000, 1500000,
              2000000, 3000000)


@register_endpoint("serial")
class SerialEndpoint:
    """A MAVLink byte stream over a serial device (a UART to the flight controller, or a pseudo-terminal),
    raw 8N1 at ``spec.baud``, no flow control, through :mod:`termios` (POSIX). A write that the device
    cannot take now is dropped and counted (a UART has no back-pressure: a late setpoint is worthless)."""

    stream = True

    def __init__(self, spec: ConnectionSpec) -> None:
        import termios
        import tty

        if spec.kind != "serial":
            raise ValueError(f"{spec}: not a serial connection")
        if spec.baud not in BAUD_RATES:
            raise ValueError(f"{spec}: baud must be one of {', '.join(map(str, BAUD_RATES))}")
        self.spec = spec
        self.fd = os.open(spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            speed = getattr(termios, f"B{spec.baud}")
            attrs[4] = attrs[5] = speed  # ispeed, ospeed
            attrs[2] = (attrs[2] & ~(termios.PARENB | termios.CSTOPB | termios.CSIZE | getattr(termios, "CRTSCTS", 0))
                        ) | termios.CS8 | termios.CLOCAL | termios.CREAD
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except (termios.error, OSError) as exc:
            os.close(self.fd)
            raise OSError(f"{spec.device}: not a serial device ({exc})") from None
        self._sel = _Fd(self.fd)
        self.closed = False

    def selectables(self) -> list[Any]:
        return [self._sel]

    @property
    def peers(self) -> dict:
        return {self.spec.device: 0.0}

    def recv(self, max_chunks: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        for _ in range(max_chunks):
            try:
                data = os.read(self.fd, 65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # the other end went away (a pty whose master closed): nothing to read
                break
            if not data:
                break
            out.append((data, (self.spec.device, 0)))
        return out

    def route_to(self, address: Address | None) -> None:
        """One peer: nothing to route."""

    def send(self, data: bytes, stats: WireStats | None = None) -> None:
        try:
            view = memoryview(data)
            while view:
                n = os.write(self.fd, view)
                view = view[n:]
            if stats is not None:
                stats.sent += 1
        except (BlockingIOError, InterruptedError, OSError):
            if stats is not None:
                stats.send_errors += 1

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self.fd)


class MemoryEndpoint:
    """One end of an in-memory datagram link (:func:`memory_pair`): real MAVLink bytes, no network.

    For tests of the shells' logic with real pymavlink encoding on both sides; ``select`` works on it
    (a socketpair rings while datagrams wait).
    """

    stream = False

    def __init__(self, name: str) -> None:
        self.name = name
        self.inbox: deque[bytes] = deque()
        self.peer: MemoryEndpoint | None = None
        self._bell_r, self._bell_w = socket.socketpair()
        self._bell_r.setblocking(False)
        self.closed = False

    def selectables(self) -> list[socket.socket]:
        return [self._bell_r]

    def deliver(self, data: bytes) -> None:
        """Put a datagram in this end's inbox (what the peer's :meth:`send` does)."""
        if self.closed:
            return
        self.inbox.append(bytes(data))
        self._bell_w.send(b"\0")

    def recv(self) -> list[tuple[bytes, Address]]:
        try:
            while self._bell_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass
        out = [(d, ("memory", 0)) for d in self.inbox]
        self.inbox.clear()
        return out

    def route_to(self, address: Address | None) -> None:
        """One peer: nothing to route."""

    def send(self, data: bytes, stats: WireStats | None = None) -> None:
        if self.peer is None or self.peer.closed:
            if stats is not None:
                stats.send_errors += 1
            return
        self.peer.deliver(data)
        if stats is not None:
            stats.sent += 1

    def close(self) -> None:
        self.closed = True
        self._bell_r.close()
        self._bell_w.close()


def memory_pair() -> tuple[MemoryEndpoint, MemoryEndpoint]:
    """Two joined :class:`MemoryEndpoint` ends: what one sends, the other receives."""
    a, b = MemoryEndpoint("a"), MemoryEndpoint("b")
    a.peer, b.peer = b, a
    return a, b

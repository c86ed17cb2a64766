"""MAVLink on the wire: encoding and decoding with pymavlink, counters, optional signing, UDP endpoints.

Datagrams are decoded whole (a fresh parse per datagram: a truncated frame cannot swallow the next
datagram); anything that is not a valid frame is counted by reason and dropped, never raised.
Measured (DESIGN.md): pack a SET_ATTITUDE_TARGET ≈ 4 µs, decode an ATTITUDE_QUATERNION ≈ 8 µs.
"""
from __future__ import annotations

import errno
import socket
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.mavlink.connection import ConnectionSpec

__all__ = ["mavlink", "Codec", "WireStats", "UdpEndpoint", "TcpEndpoint", "Endpoint", "open_endpoint", "free_port"]


def free_port(kind: str = "udp") -> int:
    """A port on 127.0.0.1 that was free a moment ago (``kind`` = ``udp`` or ``tcp``), for tests and demos."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class WireStats:
    """What a codec saw: frames decoded, and what it dropped, by reason."""

    datagrams: int = 0
    messages: int = 0
    bad_crc: int = 0
    unknown_id: int = 0
    malformed: int = 0
    bad_signature: int = 0
    sent: int = 0
    send_errors: int = 0

    @property
    def dropped(self) -> int:
        return self.bad_crc + self.unknown_id + self.malformed + self.bad_signature

    def summary(self) -> str:
        return (f"rx {self.messages} msgs in {self.datagrams} datagrams, dropped {self.dropped} "
                f"(crc {self.bad_crc}, unknown id {self.unknown_id}, malformed {self.malformed}, "
                f"signature {self.bad_signature}); tx {self.sent}")


class Codec:
    """A pymavlink MAVLink 2 encoder/decoder for one identity (``system``, ``component``).

    Parameters
    ----------
    system, component : int
        Our MAVLink identity.
    signing_key : bytes or None
        32-byte secret: outgoing frames are signed and incoming unsigned or wrongly signed frames are
        dropped and counted (MAVLink 2 signing).
    """

    def __init__(self, system: int, component: int, signing_key: bytes | None = None) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self.stats = WireStats()
        self.signing = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("a MAVLink 2 signing key is 32 bytes")
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.allow_unsigned_callback = lambda _mav, _msgid: False

    def encode(self, msg) -> bytes:
        """Pack a pymavlink message object with our identity (and signature)."""
        return msg.pack(self.mav)

    def decode(self, data: bytes, stream: bool = False) -> list:
        """All valid messages in one datagram (or, with ``stream``, in the next chunk of a byte stream,
        keeping a partial frame for the next chunk); everything else is counted and dropped."""
        st = self.stats
        st.datagrams += 1
        mav = self.mav
        if not stream:
            mav.buf = bytearray()
            mav.buf_index = 0
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raising on hostile input: count, never crash
            st.malformed += 1
            msgs = []
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                reason = str(getattr(m, "reason", "")).lower()
                if "crc" in reason:
                    st.bad_crc += 1
                elif "unknown" in reason:
                    st.unknown_id += 1
                elif "sign" in reason:
                    st.bad_signature += 1
                else:
                    st.malformed += 1
                continue
            out.append(m)
        if not stream and mav.buf_len() > 0:  # a truncated frame left over in a datagram
            st.malformed += 1
        if self.signing and not out and not msgs and data:
            st.bad_signature += 1  # pymavlink drops unsigned frames silently when signing is on
        st.messages += len(out)
        return out


class UdpEndpoint:
    """One UDP endpoint. ``udpin`` binds and answers every peer that has spoken (each remembered);
    ``udpout`` sends to a fixed address from an ephemeral port and hears the replies.

    Non-blocking; :meth:`recv` returns ``(data, addr)`` datagrams until none is waiting.
    """

    stream = False

    def __init__(self, spec: ConnectionSpec, recv_buffer_bytes: int = 4 << 20) -> None:
        if spec.kind not in ("udpin", "udpout"):
            raise ValueError(f"{spec}: only udpin and udpout endpoints are supported here")
        self.spec = spec
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
        except OSError:
            pass
        if spec.kind == "udpin":
            self.sock.bind((spec.host, spec.port))
            self.peers: dict[tuple[str, int], float] = {}
        else:
            self.sock.bind(("127.0.0.1" if spec.host.startswith("127.") else "0.0.0.0", 0))
            self.peers = {(spec.host, spec.port): time.monotonic()}
        self.sock.setblocking(False)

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
                self.peers[addr] = time.monotonic()
            out.append((data, addr))
        return out

    def send(self, data: bytes, stats: WireStats | None = None) -> None:
        """Send to every known peer (a ``udpin`` endpoint with no peer yet sends nowhere)."""
        for addr in self.peers:
            try:
                self.sock.sendto(data, addr)
                if stats is not None:
                    stats.sent += 1
            except OSError:
                if stats is not None:
                    stats.send_errors += 1

    def close(self) -> None:
        self.sock.close()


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


Endpoint = UdpEndpoint | TcpEndpoint


def open_endpoint(spec: ConnectionSpec) -> Endpoint:
    """The endpoint for a parsed connection (UDP or TCP; serial is not implemented)."""
    if spec.kind in ("udpin", "udpout"):
        return UdpEndpoint(spec)
    if spec.kind in ("tcp", "tcpin"):
        return TcpEndpoint(spec)
    raise ValueError(f"{spec}: serial links are not implemented; use UDP or TCP")

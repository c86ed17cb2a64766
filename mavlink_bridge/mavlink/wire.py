"""MAVLink on the wire: encoding and decoding with pymavlink, counters, optional signing (transports:
:mod:`mavlink_bridge.mavlink.endpoints`).

Datagrams are decoded whole (a fresh parse per datagram: a truncated frame cannot swallow the next
datagram); anything that is not a valid frame is counted by reason and dropped, never raised.
Measured (DESIGN.md): pack a SET_ATTITUDE_TARGET ≈ 4 µs, decode an ATTITUDE_QUATERNION ≈ 8 µs.
"""
from __future__ import annotations

import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.mavlink.signing import Signing

__all__ = ["mavlink", "Codec", "WireStats", "free_port"]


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
        dropped and counted (MAVLink 2 signing), with timestamps kept in memory.
    signing : Signing or None
        The process's signing state instead (:mod:`mavlink_bridge.mavlink.signing`: persisted
        timestamps, shared by every codec of the process).
    """

    def __init__(self, system: int, component: int, signing_key: bytes | None = None,
                 signing: Signing | None = None) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self.stats = WireStats()
        if signing is None and signing_key is not None:
            signing = Signing(signing_key)
        self.signer = signing
        self.signing = signing is not None
        if signing is not None:
            signing.attach(self.mav)
        self.signed_seen = 0  # signed frames received (a vehicle that signs, when we have no key)
        self.signed_systems: set[int] = set()  # the systems they came from (at most 256 ids)

    def encode(self, msg) -> bytes:
        """Pack a pymavlink message object with our identity (and signature)."""
        if self.signer is not None:
            self.signer.before_send()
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
            if not self.signing and len(m.get_msgbuf()) > 13 and m.get_msgbuf()[0] == 0xFD and \
                    m.get_msgbuf()[2] & 0x01:
                self.signed_seen += 1
                self.signed_systems.add(m.get_srcSystem())
            out.append(m)
        if not stream and mav.buf_len() > 0:  # a truncated frame left over in a datagram
            st.malformed += 1
        if self.signing and not out and not msgs and data:
            st.bad_signature += 1  # pymavlink drops unsigned frames silently when signing is on
        st.messages += len(out)
        return out

"""Telemetry over Zenoh that never sits in the control path (DESIGN.md, Zenoh section).

:class:`TelemetryPublisher` takes records from the control loop with :meth:`~TelemetryPublisher.publish`
(an append to a bounded deque: when full the oldest is dropped and counted) and does everything else
on its own thread: JSON encoding, declaring publishers once per key, ``put()`` with congestion
control DROP, drop counters on ``uav/<sysid>/<component>/stats`` once a second, and a liveliness token
``uav/<sysid>/<component>/alive``. A Zenoh that is absent, slow or misconfigured costs the loop one
append; a session that cannot open is a warning and the flight goes on without telemetry.

Defaults keep every byte on this machine: multicast scouting off, peer mode, connecting to
``tcp/127.0.0.1:7447``. Only the telemetry modules import zenoh.
"""
from __future__ import annotations

import collections
import json
import logging
import threading
import time
from dataclasses import dataclass

from mavlink_bridge.common.schema import ConfigError, param
from mavlink_bridge.telemetry.keys import SCHEMA, alive_key, mavlink_key, mavlink_record, stats_key

__all__ = ["ZenohConfig", "TelemetryPublisher", "open_session", "zenoh_config"]

log = logging.getLogger("telemetry")


@dataclass(frozen=True, slots=True)
class ZenohConfig:
    """How a program meets the others on Zenoh."""

    enabled: bool = param(True)
    mode: str = param("peer", choices=("peer", "client", "router"))
    connect: tuple[str, ...] = param(("tcp/127.0.0.1:7447",), doc="endpoints to connect to")
    listen: tuple[str, ...] = param((), doc="endpoints to listen on (a peer that others reach: tcp/127.0.0.1:0)")
    multicast_scouting: bool = param(False, doc="off: nothing leaves this machine by default")
    queue_size: int = param(2000, min=10, max=1_000_000, doc="records buffered before the oldest is dropped")

    def check(self) -> None:
        for key in ("connect", "listen"):
            for ep in getattr(self, key):
                if "/" not in ep or ep.split("/", 1)[0] not in ("tcp", "udp", "quic", "tls", "unixsock-stream"):
                    raise ConfigError(key, f"endpoint {ep!r} must look like tcp/127.0.0.1:7447")


def zenoh_config(cfg: ZenohConfig):
    """A ``zenoh.Config`` from the few knobs of :class:`ZenohConfig` (built at the edge)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    # a peer that listens nowhere cannot be reached by the peers it learns of by gossip, and Zenoh's peers do
    # not route for one another: every peer listens at least on an ephemeral loopback port, so the local
    # programs form their full mesh (the demo's SITL reaches a recorder that met it only through the companion)
    listen = list(cfg.listen) or (["tcp/127.0.0.1:0"] if cfg.mode == "peer" else [])
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    # a peer that started before the one it connects to retries every second at most (Zenoh's default backs
    # off to 4 s, and a lockstep flight is over in a few): monitors and recorders join within a second
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 200, "period_max_ms": 1000,
                                                    "period_increase_factor": 1.5}))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    return conf


def open_session(cfg: ZenohConfig):
    import zenoh

    return zenoh.open(zenoh_config(cfg))


class TelemetryPublisher:
    """The bounded, non-blocking publisher of one component (module docstring).

    Parameters
    ----------
    config : ZenohConfig
    system_id : int
    component : str
        ``companion``, ``sitl`` or ``bridge``: names the liveliness and stats keys.
    """

    def __init__(self, config: ZenohConfig, system_id: int, component: str) -> None:
        self.config = config
        self.sysid = system_id
        self.component = component
        self.queue: collections.deque = collections.deque(maxlen=config.queue_size)
        self.enqueued = 0
        self.dropped = 0
        self.published = 0
        self.errors = 0
        self.error: str | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"zenoh-{component}", daemon=True)
        if config.enabled:
            self._thread.start()

    def publish(self, key: str, record, *args) -> None:
        """Queue one record for ``key``: a dict, or a function and its arguments that build the dict on
        the publisher's thread (so the control loop pays one append, not the formatting)."""
        if not self.config.enabled or self.error is not None:
            return
        q = self.queue
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append((key, record, args))
        self.enqueued += 1
        self._wake.set()

    def publish_mavlink(self, msg, t_s: float) -> None:
        """Fan out one received MAVLink message on ``uav/<sysid>/mavlink/<NAME>`` (decoded on the thread).
        The record carries ``rx_wall_ns``, when it was received: end-to-end latency for any subscriber."""
        self.publish(mavlink_key(msg.get_srcSystem(), msg.get_type()), mavlink_record, msg, t_s, time.time_ns())

    def wait_ready(self, timeout_s: float) -> bool:
        """Block until the session is open (or failed); True when it is usable."""
        self._ready.wait(timeout_s)
        return self._ready.is_set() and self.error is None

    def _run(self) -> None:
        import zenoh

        try:
            session = open_session(self.config)
        except Exception as exc:  # zenoh raises ZError: report and stay out of the way
            self.error = f"zenoh session could not open ({exc}); telemetry disabled"
            log.warning("%s", self.error)
            self._ready.set()
            return
        publishers: dict = {}
        encoding = zenoh.Encoding.APPLICATION_JSON.with_schema(SCHEMA)
        token = None
        try:
            token = session.liveliness().declare_token(alive_key(self.sysid, self.component))
            self._ready.set()
            next_stats = time.monotonic()
            while not self._stop.is_set() or self.queue:
                self._wake.wait(0.2)
                self._wake.clear()
                while self.queue:
                    key, record, args = self.queue.popleft()
                    try:
                        payload = record(*args) if callable(record) else record
                    except Exception:
                        self.errors += 1
                        continue
                    self._put(session, publishers, encoding, key, payload)
                now = time.monotonic()
                if now >= next_stats:
                    next_stats = now + 1.0
                    self._put(
                        session,
                        publishers,
                        encoding,
                        stats_key(self.sysid, self.component),
                        {
                            "schema": SCHEMA,
                            "t_s": now,
                            "enqueued": self.enqueued,
                            "dropped": self.dropped,
                            "published": self.published,
                            "errors": self.errors,
                            "queue_size": self.config.queue_size,
                        },
                    )
        finally:
            if token is not None:
                token.undeclare()
            for pub in publishers.values():
                pub.undeclare()
            session.close()

    def _put(self, session, publishers: dict, encoding, key: str, record: dict) -> None:
        import zenoh

        try:
            pub = publishers.get(key)
            if pub is None:
                pub = publishers[key] = session.declare_publisher(
                    key, encoding=encoding, congestion_control=zenoh.CongestionControl.DROP)
            pub.put(json.dumps(record, separators=(",", ":")).encode())
            self.published += 1
        except Exception:  # a bad key or a closed session: count, never raise into the loop
            self.errors += 1

    def close(self, timeout_s: float = 5.0) -> None:
        """Flush what is queued (bounded by ``timeout_s``) and close the session."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

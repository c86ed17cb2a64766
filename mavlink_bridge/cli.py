"""``mavlink-bridge``: fan a vehicle's MAVLink out over Zenoh (the only bridge module reading argv).

``mavlink-bridge run --connect udpin:127.0.0.1:14550`` listens where a PX4-style vehicle (our SITL or
a real autopilot's ground-station port) sends, and publishes every message on
``uav/<sysid>/mavlink/<NAME>`` with no companion running. It says hello (a GCS HEARTBEAT at 1 Hz) so a
``udpout:`` connection works too. Ctrl-C or SIGTERM stops it; ``--duration`` bounds it.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import time

from .client import VehicleLink
from .connection import parse_connection
from .schema import ConfigError
from .telemetry import TelemetryPublisher, ZenohConfig
from .wire import mavlink as M

log = logging.getLogger("bridge")


def cmd_run(args) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s bridge %(levelname)s %(message)s")
    try:
        spec = parse_connection(args.connect)
    except ValueError as exc:
        raise ConfigError("--connect", str(exc)) from None
    if spec.kind not in ("udpin", "udpout"):
        raise ConfigError("--connect", f"{spec}: the bridge speaks UDP (udpin:, udpout:, udp://)")
    zc = ZenohConfig(mode=args.zenoh_mode, connect=tuple(args.zenoh_connect or ("tcp/127.0.0.1:7447",)),
                     listen=tuple(args.zenoh_listen or ()))
    try:
        zc.check()
    except ConfigError as exc:
        raise ConfigError("--zenoh-" + exc.key, exc.reason) from None
    link = VehicleLink(str(spec), system=args.sysid, component=args.compid)
    pub = TelemetryPublisher(zc, args.vehicle_sysid, "bridge")
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    t0 = time.monotonic()
    next_hello = 0.0
    fanned = 0
    try:
        if not pub.wait_ready(10.0):
            log.warning("%s", pub.error or "zenoh session not ready after 10 s")
        while not stopping and time.monotonic() - t0 < args.duration:
            now = time.monotonic()
            if now >= next_hello:
                next_hello = now + 1.0
                link.send(link.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            for m in link.poll(0.1):
                pub.publish_mavlink(m, now - t0)
                fanned += 1
            link.backlog.clear()
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
        pub.close()
        log.info("fanned out %d messages; published %d, dropped %d, errors %d; %s", fanned, pub.published,
                 pub.dropped, pub.errors, link.codec.stats.summary())
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mavlink-bridge", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fan a vehicle's MAVLink stream out over Zenoh")
    r.add_argument("--connect", default="udpin:127.0.0.1:14550", help="the vehicle's MAVLink (default: its GCS port)")
    r.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="default tcp/127.0.0.1:7447")
    r.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT")
    r.add_argument("--zenoh-mode", default="peer", choices=("peer", "client", "router"))
    r.add_argument("--vehicle-sysid", type=int, default=1, help="names the bridge's alive/stats keys")
    r.add_argument("--sysid", type=int, default=245, help="our MAVLink identity (a GCS)")
    r.add_argument("--compid", type=int, default=190)
    r.add_argument("--duration", type=float, default=float("inf"), help="stop after this many seconds")
    r.add_argument("--log-level", default="INFO")
    r.set_defaults(func=cmd_run)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"mavlink-bridge: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""``mavlink-bridge``: fan-out, live monitor, recorder and plots of the Zenoh telemetry (the only bridge
module reading argv).

``mavlink-bridge run --connect udpin:127.0.0.1:14550`` listens where a PX4-style vehicle (our SITL or
a real autopilot's ground-station port) sends, and publishes every message on
``uav/<sysid>/mavlink/<NAME>`` with no companion running. It says hello (a GCS HEARTBEAT at 1 Hz) so a
``udpout:`` connection works too, and asks the vehicle for the streams it fans out (module
:data:`STREAMS_HZ`). ``monitor ['uav/**']`` is a live terminal view, ``record ['uav/**'] -o F.mcap``
writes MCAP, ``plot F.mcap -o DIR`` draws the flight plots of a recording.

Where the programs meet: ``--zenoh-endpoint`` (default ``tcp/127.0.0.1:7447``). ``run`` *listens* there
when the port is free (it is the hub the monitors and recorders reach, whenever they start) and connects
to it when something else (a companion's ``--zenoh-listen``) already listens; it says which. ``monitor``
and ``record`` connect there and keep retrying until a peer answers. Explicit ``--zenoh-connect`` /
``--zenoh-listen`` replace the default. Ctrl-C or SIGTERM stops them; ``--duration``
bounds them. Zenoh callbacks only append to a queue; everything else runs on the main thread.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from pathlib import Path
from typing import cast

from mavlink_bridge.cliargs import bounded_float, log_level, output_dir, output_file
from mavlink_bridge.common.records import FlightLog
from mavlink_bridge.common.schema import ConfigError
from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.connection import parse_connection
from mavlink_bridge.mavlink.wire import mavlink as M
from mavlink_bridge.telemetry.publisher import TelemetryPublisher, ZenohConfig

log = logging.getLogger("bridge")


STREAMS_HZ = {M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
              M.MAVLINK_MSG_ID_ATTITUDE: 10.0, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
              M.MAVLINK_MSG_ID_SYS_STATUS: 2.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0}
"""What ``run`` asks the vehicle for. ArduPilot sends almost nothing on a link until asked
(https://ardupilot.org/dev/docs/mavlink-requesting-data.html: REQUEST_DATA_STREAM for groups, and
SET_MESSAGE_INTERVAL per message from 4.0 on); PX4 streams a default set and takes SET_MESSAGE_INTERVAL."""
STREAM_REQUEST_PERIOD_S = 5.0
STREAM_REQUEST_TRIES = 3


def _request_streams(link: VehicleLink, target: int, ardupilot: bool) -> None:
    """Ask ``target`` for :data:`STREAMS_HZ` (idempotent: sent again until acknowledged, a few times)."""
    if ardupilot:
        link.send(link.mav.request_data_stream_encode(target, 1, M.MAV_DATA_STREAM_ALL, 10, 1))
    for mid, hz in STREAMS_HZ.items():
        link.send(link.mav.command_long_encode(target, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz,
                                               0, 0, 0, 0, 0))


def cmd_run(args) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s bridge %(levelname)s %(message)s")
    zc = _zenoh_cfg(args, hub=True)
    try:
        spec = parse_connection(args.connect)
    except ValueError as exc:
        raise ConfigError("--connect", str(exc)) from None
    if spec.kind not in ("udpin", "udpout", "tcp", "serial"):
        raise ConfigError("--connect", f"{spec}: the bridge speaks UDP (udpin:, udpout:, udp://), TCP (tcp:HOST:PORT) "
                          "or serial (serial:DEVICE:BAUD)")
    try:
        link = VehicleLink(str(spec), system=args.sysid, component=args.compid)
    except OSError as exc:
        print(f"mavlink-bridge: error: cannot open {spec}: {exc.strerror or exc}", file=sys.stderr)
        return 4
    pub = TelemetryPublisher(zc, args.vehicle_sysid, "bridge")
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    t0 = time.monotonic()
    next_hello = 0.0
    fanned = 0
    vehicle: tuple[int, int] | None = None  # (sysid, autopilot) of the first autopilot heartbeat
    requests_left, next_request = STREAM_REQUEST_TRIES, 0.0
    acked: set[int] = set()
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
                kind = m.get_type()
                if vehicle is None and kind == "HEARTBEAT" and m.get_srcComponent() == 1 and \
                        m.autopilot != M.MAV_AUTOPILOT_INVALID:
                    vehicle = (m.get_srcSystem(), m.autopilot)
                    log.info("vehicle %d (autopilot %d): requesting its streams", *vehicle)
                elif kind == "COMMAND_ACK" and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and m.result == 0:
                    acked.add(m.command)
            if vehicle is not None and requests_left and now >= next_request and not acked:
                _request_streams(link, vehicle[0], vehicle[1] == M.MAV_AUTOPILOT_ARDUPILOTMEGA)
                requests_left -= 1
                next_request = now + STREAM_REQUEST_PERIOD_S
            link.backlog.clear()
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
        pub.close()
        log.info("fanned out %d messages; published %d, dropped %d, errors %d; %s", fanned, pub.published,
                 pub.dropped, pub.errors, link.codec.stats.summary())
    return 0


def _port_free(endpoint: str) -> bool:
    """Whether a ``tcp/HOST:PORT`` endpoint could be listened on now."""
    import socket

    host, _, port = endpoint.split("/", 1)[1].rpartition(":")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host.strip("[]"), int(port)))
        return True
    except (OSError, ValueError):
        return False


def _zenoh_cfg(args, hub: bool = False) -> ZenohConfig:
    """The Zenoh endpoints (module docstring): explicit ones, else the meeting point ``--zenoh-endpoint``,
    which a ``hub`` (``run``) listens on when it is free."""
    connect, listen = tuple(args.zenoh_connect or ()), tuple(args.zenoh_listen or ())
    if not connect and not listen:
        meet = args.zenoh_endpoint
        if not meet.startswith("tcp/") or ":" not in meet:
            raise ConfigError("--zenoh-endpoint", f"endpoint {meet!r} must look like tcp/127.0.0.1:7447")
        if hub and _port_free(meet):
            listen = (meet,)
            log.info("zenoh: listening on %s: monitors and recorders reach the bridge there", meet)
        else:
            connect = (meet,)
            if hub:
                log.info("zenoh: %s is taken (a companion listening?): connecting to it", meet)
            else:
                print(f"mavlink-bridge: waiting for a peer at {meet} (mavlink-bridge run, or a companion with "
                      "--zenoh-listen)", file=sys.stderr, flush=True)
    zc = ZenohConfig(mode=args.zenoh_mode, connect=connect, listen=listen)
    try:
        zc.check()
    except ConfigError as exc:
        raise ConfigError("--zenoh-" + exc.key, exc.reason) from None
    return zc


def _subscribe(args, on_sample):
    """Open a session and subscribe ``args.key_expr`` (validated); returns the session and subscriber."""
    from mavlink_bridge.telemetry.keys import check_key_expr
    from mavlink_bridge.telemetry.publisher import open_session

    try:
        expr = check_key_expr(args.key_expr)
    except ValueError as exc:
        raise ConfigError("KEY_EXPR", str(exc)) from None
    try:
        session = open_session(_zenoh_cfg(args))
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError("--zenoh-connect", f"cannot open a zenoh session: {exc}") from None
    sub = session.declare_subscriber(expr, on_sample)
    print(f"mavlink-bridge: subscribed to {expr}", file=sys.stderr, flush=True)  # scripts can wait for this
    return session, sub


def _drain_loop(args, handle) -> None:
    """Pull samples from the callbacks' queue on the main thread until stopped or out of time."""
    import collections
    import threading

    queue: collections.deque = collections.deque(maxlen=100_000)
    wake = threading.Event()

    def on_sample(sample) -> None:  # zenoh's thread: hand off, nothing else
        queue.append((str(sample.key_expr), sample.payload.to_bytes()))
        wake.set()

    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    session, sub = _subscribe(args, on_sample)
    t_end = time.monotonic() + args.duration
    try:
        while not stopping and time.monotonic() < t_end:
            wake.wait(0.1)
            wake.clear()
            handle(queue, time.monotonic())
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
        handle(queue, time.monotonic())


def cmd_monitor(args) -> int:
    from rich.console import Console
    from rich.live import Live

    from mavlink_bridge.telemetry.monitor import MonitorState, render

    state = MonitorState()
    console = Console()

    def ingest(queue, now) -> None:
        while queue:
            key, payload = queue.popleft()
            state.ingest(key, payload, now)

    if args.once is not None:  # collect for a while, print one frame (scripts, tests)
        args.duration = args.once
        _drain_loop(args, ingest)
        console.print(render(state, time.monotonic()))
        return 0
    with Live(render(state, time.monotonic()), console=console, refresh_per_second=4) as live:
        def update(queue, now) -> None:
            ingest(queue, now)
            live.update(render(state, now))
        _drain_loop(args, update)
    return 0


def cmd_record(args) -> int:
    from mavlink_bridge.telemetry.recorder import McapRecorder

    rec = McapRecorder(output_file(args.out, "--out"))

    def write(queue, _now) -> None:
        while queue:
            key, payload = queue.popleft()
            rec.add(key, payload)

    try:
        _drain_loop(args, write)
    finally:
        rec.close()
    print(f"recorded {rec.written} messages on {len(rec.channels)} keys to {args.out}; "
          f"{rec.malformed} malformed payloads skipped, {rec.foreign_keys} keys outside the scheme ignored")
    return 0


def cmd_plot(args) -> int:
    import numpy as np

    from mavlink_bridge.plots import plot_log
    from mavlink_bridge.telemetry.recorder import read_mcap

    path = Path(args.mcap)
    if not path.is_file():
        raise ConfigError("", "file not found", str(path))
    try:
        data = read_mcap(path)
    except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes the MCAP reader raise
        raise ConfigError("", f"not a readable MCAP recording: {type(exc).__name__}: {exc}", str(path)) from None
    tracking = next((v for k, v in data.items() if k.endswith("/companion/tracking")), None)
    if not tracking:
        print(f"mavlink-bridge: error: {path}: no uav/*/companion/tracking in the recording", file=sys.stderr)
        return 2
    log = {"t_s": np.array([r["t_s"] for r in tracking]) - tracking[0]["t_s"],
           "position_ned_m": np.array([r["position_ned_m"] for r in tracking]),
           "reference_ned_m": np.array([r["reference_ned_m"] for r in tracking])}
    setpoints = {r["t_s"]: r for k, v in data.items() if k.endswith("/companion/setpoint") for r in v}
    gains = {r["t_s"]: r for k, v in data.items() if k.endswith("/companion/gains") for r in v}
    ts = [r["t_s"] for r in tracking]
    if all(t in setpoints for t in ts):
        log["thrust_normalized"] = np.array([setpoints[t]["thrust_normalized"] for t in ts])
    if all(t in gains for t in ts):
        log["gains_rel"] = np.array([[[gains[t][a][k] for k in ("kp_rel", "kd_rel", "ki_rel")] for a in "xyz"]
                                     for t in ts])
    out = output_dir(args.out or path.with_suffix(""), "--out")
    files = plot_log(cast(FlightLog, log), out, f"{path.stem} (from the recording)")
    print(f"{len(files)} plots in {out}/")
    return 0


def cmd_bench(args) -> int:
    from mavlink_bridge.bench import run

    print(run(args.out))
    return 0


def _zenoh_args(p) -> None:
    p.add_argument("--zenoh-endpoint", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                   help="where the programs meet (default tcp/127.0.0.1:7447): run listens there if it is free, "
                   "the others connect")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", help="connect here instead")
    p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", help="listen here instead")
    p.add_argument("--zenoh-mode", default="peer", choices=("peer", "client", "router"))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mavlink-bridge", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fan a vehicle's MAVLink stream out over Zenoh")
    r.add_argument("--connect", default="udpin:127.0.0.1:14550", help="the vehicle's MAVLink (default: its GCS port)")
    _zenoh_args(r)
    r.add_argument("--vehicle-sysid", type=int, default=1, help="names the bridge's alive/stats keys")
    r.add_argument("--sysid", type=int, default=245, help="our MAVLink identity (a GCS)")
    r.add_argument("--compid", type=int, default=190)
    r.add_argument("--duration", type=bounded_float("--duration", 0.0, 86400.0, allow_inf=True), default=float("inf"),
                   help="stop after this many seconds")
    r.add_argument("--log-level", type=log_level, default="INFO", help="DEBUG, INFO, WARNING, ERROR or CRITICAL")
    r.set_defaults(func=cmd_run)
    m = sub.add_parser("monitor", help="live terminal view of the vehicles and keys on Zenoh")
    m.add_argument("key_expr", nargs="?", default="uav/**")
    _zenoh_args(m)
    m.add_argument("--duration", type=bounded_float("--duration", 0.0, 86400.0, allow_inf=True), default=float("inf"))
    m.add_argument("--once", type=float, metavar="SECONDS", help="collect this long, print one frame, exit")
    m.set_defaults(func=cmd_monitor)
    rc = sub.add_parser("record", help="record Zenoh telemetry to MCAP (JSON with schemas; opens in Foxglove)")
    rc.add_argument("key_expr", nargs="?", default="uav/**")
    rc.add_argument("-o", "--out", required=True, help="the .mcap file")
    _zenoh_args(rc)
    rc.add_argument("--duration", type=bounded_float("--duration", 0.0, 86400.0, allow_inf=True), default=float("inf"))
    rc.set_defaults(func=cmd_record)
    pl = sub.add_parser("plot", help="draw the flight plots of an MCAP recording")
    pl.add_argument("mcap")
    pl.add_argument("-o", "--out", help="output folder (default: next to the recording)")
    pl.set_defaults(func=cmd_plot)
    bb = sub.add_parser("bench", help="publish cost, fan-out throughput, end-to-end latency")
    bb.add_argument("--out", default="out/bench")
    bb.set_defaults(func=cmd_bench)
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

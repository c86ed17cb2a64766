"""Zenoh telemetry benchmarks (``mavlink-bridge bench``): cost per publish in the control loop, fan-out
throughput, and end-to-end latency from MAVLink receipt to a subscriber in another process.

The latency run: the SITL streams at the demo's rates (LOCAL_POSITION_NED and ATTITUDE_QUATERNION at
100 Hz, the rest at their defaults) in real time; this process receives it and fans it out like the
companion does; a subscriber process computes ``now − rx_wall_ns`` for every record (one clock: the
same machine).
"""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.wire import free_port
from mavlink_bridge.mavlink.wire import mavlink as M
from mavlink_bridge.telemetry.keys import SCHEMA
from mavlink_bridge.telemetry.publisher import TelemetryPublisher, ZenohConfig

REPO = Path(__file__).resolve().parent.parent

__all__ = ["run", "sink"]


def sink(port: int, seconds: float) -> None:
    """The subscriber process: listen on ``port``, count records, latency of those with ``rx_wall_ns``;
    prints one JSON line at the end."""
    import threading

    from mavlink_bridge.telemetry.publisher import open_session

    lock = threading.Lock()
    lat_ms: list[float] = []
    times: list[float] = []

    def on(sample) -> None:
        now_ns = time.time_ns()
        rec = json.loads(sample.payload.to_bytes())
        with lock:
            times.append(time.monotonic())
            if "rx_wall_ns" in rec:
                lat_ms.append((now_ns - rec["rx_wall_ns"]) / 1e6)

    with open_session(ZenohConfig(connect=(), listen=(f"tcp/127.0.0.1:{port}",))) as session:
        sub = session.declare_subscriber("uav/**", on)
        print("ready", flush=True)
        done = threading.Event()
        done.wait(seconds)  # the subscriber's own lifetime
        sub.undeclare()
    with lock:
        print(json.dumps({"received": len(times), "span_s": (times[-1] - times[0]) if len(times) > 1 else 0.0,
                          "latency_ms": sorted(lat_ms)}), flush=True)


def _start_sink(seconds: float) -> tuple[subprocess.Popen, int]:
    port = free_port("tcp")
    proc = subprocess.Popen([sys.executable, "-c", f"from mavlink_bridge.bench import sink; sink({port}, {seconds})"],
                            cwd=REPO, stdout=subprocess.PIPE, text=True)
    if proc.stdout is None or proc.stdout.readline().strip() != "ready":
        raise RuntimeError("the benchmark's Zenoh sink did not start")
    return proc, port


def publish_cost_us(n: int = 20000) -> dict:
    """µs per call in the loop: publish() of a record and publish_mavlink(), with a live session."""
    pub = TelemetryPublisher(ZenohConfig(connect=(), listen=()), 1, "bench")
    pub.wait_ready(10)
    mav = M.MAVLink(None, 1, 1)
    msg = mav.local_position_ned_encode(1, 0.1, 0.2, -2.0, 0.0, 0.0, 0.0)
    msg.pack(mav)
    out = {}
    try:
        for name, fn in (("publish(record builder)", lambda: pub.publish("uav/1/companion/setpoint", dict, ())),
                         ("publish_mavlink(msg)", lambda: pub.publish_mavlink(msg, 1.0))):
            samples = []
            for _ in range(5):
                t0 = time.perf_counter()
                for _ in range(n):
                    fn()
                samples.append((time.perf_counter() - t0) / n * 1e6)
            out[name] = statistics.median(samples)
    finally:
        pub.close()
    out["dropped_by_the_bounded_queue"] = pub.dropped
    return out


def throughput(n: int = 30000) -> dict:
    """Records/s from a flood of small records to a subscriber in another process."""
    proc, port = _start_sink(12.0)
    pub = TelemetryPublisher(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",), queue_size=100_000), 1, "bench")
    try:
        pub.wait_ready(10)
        t0 = time.perf_counter()
        for i in range(n):
            pub.publish("uav/1/companion/setpoint", {"schema": SCHEMA, "t_s": i * 0.01, "thrust_normalized": 0.3})
        pub.close(30)
        t_pub = time.perf_counter() - t0
    finally:
        out = json.loads(proc.communicate(timeout=60)[0].strip().splitlines()[-1])
    return {"sent": n, "published": pub.published, "publish_rate_per_s": pub.published / t_pub,
            "received": out["received"], "received_fraction": out["received"] / n,
            "receive_rate_per_s": out["received"] / out["span_s"] if out["span_s"] else None}


def latency(seconds: float = 6.0) -> dict:
    proc, port = _start_sink(seconds + 8.0)
    udp = free_port("udp")
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpin:127.0.0.1:{udp}",
                             "--log-level", "WARNING", "--duration", str(seconds + 10)], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = VehicleLink(f"udpout:127.0.0.1:{udp}")
    pub = TelemetryPublisher(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",)), 1, "bench")
    fanned = 0
    try:
        if link.connect(20) is None:
            raise RuntimeError("the benchmark's SITL sent no HEARTBEAT within 20 s")
        pub.wait_ready(10)
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 10_000)
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            for m in link.poll(0.05):
                pub.publish_mavlink(m, 0.0)
                fanned += 1
            link.backlog.clear()
    finally:
        link.close()
        pub.close()
        sitl.terminate()
        sitl.wait(10)
        out = json.loads(proc.communicate(timeout=60)[0].strip().splitlines()[-1])
    lat = out["latency_ms"]
    pick = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))] if lat else float("nan")  # noqa: E731
    return {"fanned_out": fanned, "rate_per_s": fanned / seconds, "received": len(lat), "p50_ms": pick(0.5),
            "p99_ms": pick(0.99)}


def run(out_dir: str | Path = "out/bench") -> str:
    cost = publish_cost_us()
    thr = throughput()
    lat = latency()
    lines = ["# Zenoh telemetry", "", "| measure | value |", "|---|---|"]
    for name, v in cost.items():
        if name.startswith("publish"):
            lines.append(f"| cost per {name} in the control loop | {v:.2f} µs |")
    lines += [
        f"| flood of {thr['sent']:,} records to a subscriber process | published {thr['publish_rate_per_s']:,.0f}/s; "
        f"received {thr['received']:,} ({100 * thr['received_fraction']:.0f} %) "
        f"at {thr['receive_rate_per_s'] or 0:,.0f}/s |",
        f"| fan-out at the demo's rates (SITL in real time) | {lat['rate_per_s']:,.0f} msgs/s; MAVLink receipt → "
        f"subscriber p50 {lat['p50_ms']:.2f} ms, p99 {lat['p99_ms']:.2f} ms ({lat['received']:,} samples) |",
        "",
    ]
    text = "\n".join(lines)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "zenoh.md").write_text(text)
    return text

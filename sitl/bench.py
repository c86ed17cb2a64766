"""SITL benchmarks: lockstep speed against a bare ping-pong in the same run, real-time telemetry jitter.

- *Lockstep*: a minimal client arms, enters OFFBOARD and answers every LOCAL_POSITION_NED with a hover
  setpoint at a 250 Hz control period (4 ms of simulated time per setpoint, 1 kHz physics).
  Reported as simulated seconds per wall second, beside the round-trip rate of a bare pymavlink
  ping-pong between two processes (what any lockstep over this link could reach at best).
- *Jitter*: the vehicle in real time streams ATTITUDE_QUATERNION at 100 Hz; the client records arrival
  times; p50/p99 of the intervals (this VM deschedules processes for tens of ms now and then, so
  percentiles, not maxima).
"""
from __future__ import annotations

import socket
import statistics
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.wire import free_port
from mavlink_bridge.mavlink.wire import mavlink as M

REPO = Path(__file__).resolve().parent.parent


def echo_server(port: int, idle_timeout_s: float = 5.0) -> None:
    """The bare ping-pong's other end: answer every valid frame with one LOCAL_POSITION_NED."""
    from mavlink_bridge.mavlink.wire import Codec

    codec = Codec(1, 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    reply = codec.encode(codec.mav.local_position_ned_encode(0, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0))
    sock.settimeout(idle_timeout_s)
    try:
        while True:
            data, addr = sock.recvfrom(2048)
            if codec.decode(data):
                sock.sendto(reply, addr)
    except TimeoutError:
        pass
    finally:
        sock.close()


@contextmanager
def _sitl_link(*args: str):
    """A SITL subprocess on a free loopback port and a connected client link; both closed after."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpin:127.0.0.1:{port}",
                             "--log-level", "WARNING", "--duration", "120", *args], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = VehicleLink(f"udpout:127.0.0.1:{port}")
    try:
        if link.connect(20) is None:
            raise RuntimeError("no heartbeat from the SITL")
        yield link
    finally:
        link.close()
        proc.terminate()
        proc.wait(10)


def ping_pong_rate(n: int = 5000) -> float:
    """Round trips per second of a bare pymavlink exchange between two processes."""
    port = free_port()
    echo = subprocess.Popen([sys.executable, "-c", f"from sitl.bench import echo_server; echo_server({port})"],
                            cwd=REPO)
    link = VehicleLink(f"udpout:127.0.0.1:{port}")
    msg = link.mav.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.3)
    try:
        for _ in range(200):  # until the echo is up
            link.send(msg)
            if link.poll(0.05):
                break
        t0 = time.perf_counter()
        for _ in range(n):
            link.send(msg)
            while not link.poll(1.0):
                link.send(msg)
        return n / (time.perf_counter() - t0)
    finally:
        link.close()
        echo.terminate()
        echo.wait(5)


def lockstep_speed(sim_seconds: float = 10.0, period_s: float = 0.004) -> dict:
    """Simulated s per wall s of a lockstep flight answered at ``1/period_s`` Hz."""
    with _sitl_link("--speed", "lockstep", "--lockstep-period", str(period_s)) as link:
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
            link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, period_s * 1e6)
        hover = 0.65 * 9.81 / (4 * 3.13e-5 * 400.0 ** 2)
        sp = link.mav.set_attitude_target_encode(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, hover)
        last = [0]

        def step() -> None:
            link.send(sp)
            m = link.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > last[0], 5.0)
            if m is None:
                raise RuntimeError("lockstep stalled")
            last[0] = m.time_boot_ms
            link.backlog.clear()

        for _ in range(50):
            step()
        link.command(M.MAV_CMD_DO_SET_MODE, 1, 6, on_wait=lambda: link.send(sp))
        link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on_wait=lambda: link.send(sp))
        n = int(sim_seconds / period_s)
        t_sim0 = last[0]
        t0 = time.perf_counter()
        for _ in range(n):
            step()
        wall = time.perf_counter() - t0
        return {"sim_s": (last[0] - t_sim0) / 1000.0, "wall_s": wall, "speed_x": (last[0] - t_sim0) / 1000.0 / wall,
                "steps_per_s": n / wall}


def telemetry_jitter(seconds: float = 5.0, rate_hz: float = 100.0) -> dict:
    """Inter-arrival times of ATTITUDE_QUATERNION at ``rate_hz`` in real time: p50, p99 (ms)."""
    with _sitl_link("--speed", "1") as link:
        link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 1e6 / rate_hz)
        arrivals = []
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            for m in link.poll(0.05):
                if m.get_type() == "ATTITUDE_QUATERNION":
                    arrivals.append(time.perf_counter())
        gaps = sorted(1000.0 * (b - a) for a, b in zip(arrivals, arrivals[1:]))
        pick = lambda q: gaps[min(len(gaps) - 1, int(q * len(gaps)))]  # noqa: E731
        return {"messages": len(arrivals), "rate_hz": (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]),
                "p50_ms": statistics.median(gaps), "p99_ms": pick(0.99), "max_ms": gaps[-1]}


def run(out_dir: str | Path = "out/bench") -> str:
    pp = ping_pong_rate()
    ls = lockstep_speed()
    jit = telemetry_jitter()
    bare_x = pp * 0.004  # sim s per wall s if each 4 ms step cost exactly one bare round trip
    lines = [
        "# SITL benchmark",
        "",
        "| measure | value |",
        "|---|---|",
        f"| bare pymavlink ping-pong between two processes | {pp:,.0f} round trips/s "
        f"(= {bare_x:.1f}× real time at 250 Hz) |",
        f"| lockstep flight, 250 Hz client, 1 kHz physics, armed in OFFBOARD | {ls['speed_x']:.1f}× real time "
        f"({ls['steps_per_s']:,.0f} steps/s; {ls['speed_x'] / bare_x:.2f} of the bare ping-pong) |",
        f"| lockstep target ≥ 10× | {'met' if ls['speed_x'] >= 10 else 'NOT met'} |",
        f"| ATTITUDE_QUATERNION at 100 Hz in real time | {jit['rate_hz']:.1f} Hz measured; interval p50 "
        f"{jit['p50_ms']:.2f} ms, p99 {jit['p99_ms']:.2f} ms, max {jit['max_ms']:.1f} ms ({jit['messages']} msgs) |",
        "",
    ]
    text = "\n".join(lines)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sitl.md").write_text(text)
    return text


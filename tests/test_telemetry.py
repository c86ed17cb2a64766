"""Telemetry over real Zenoh sessions on loopback (explicit tcp/127.0.0.1 endpoints, multicast off)."""
from __future__ import annotations

import json
import select
import subprocess
import sys
from pathlib import Path

import pytest

from mavlink_bridge.mavlink.wire import free_port
from tests.sitl.conftest import REPO, free_udp_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]  # flights with Zenoh subscribers in other processes


def free_tcp_port() -> int:
    return free_port("tcp")


class Subscriber:
    def __init__(self, tmp: Path, slow_ms: float = 0.0) -> None:
        self.port = free_tcp_port()
        self.summary = tmp / "summary.json"
        self.proc = subprocess.Popen([sys.executable, str(REPO / "tests" / "zenoh_subscriber.py"), str(self.port),
                                      str(self.summary), str(slow_ms)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True)
        assert self.proc.stdout is not None and self.proc.stdin is not None
        self.stdin, self.stdout = self.proc.stdin, self.proc.stdout
        ready, _, _ = select.select([self.stdout], [], [], 30)
        assert ready and self.stdout.readline().strip() == "ready"

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def stop(self) -> dict:
        self.stdin.close()
        self.proc.wait(30)
        return json.loads(self.summary.read_text())


def _fly(tmp: Path, zenoh_endpoint: str | None, report: str, lockstep: bool = True,
         ) -> tuple[subprocess.CompletedProcess, dict]:
    port = free_udp_port()
    sitl = [sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{port}",
            "--speed", "lockstep" if lockstep else "1",
            "--scenario", str(REPO / "configs" / "scenarios" / "step_wind.toml"), "--log-level", "WARNING",
            "--duration", "200"] + (["--zenoh-connect", zenoh_endpoint] if zenoh_endpoint else [])
    proc = subprocess.Popen(sitl, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        fly = [
            sys.executable,
            "-m",
            "companion.cli",
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            *(["--lockstep"] if lockstep else []),
            "--controller",
            "bsnn",
            "--mission",
            str(REPO / "configs" / "missions" / "hover.toml"),
            "--report",
            str(tmp / report),
            "--quiet",
        ] + (["--zenoh-connect", zenoh_endpoint] if zenoh_endpoint else [])
        r = subprocess.run(fly, cwd=REPO, capture_output=True, text=True, timeout=180)
        return r, json.loads((tmp / report / "metrics.json").read_text())
    finally:
        proc.terminate()
        proc.wait(20)


def test_a_subscriber_in_another_process_receives_every_key_of_a_lockstep_flight(tmp_path):
    sub = Subscriber(tmp_path)
    r, m = _fly(tmp_path, sub.endpoint, "rep")
    s = sub.stop()
    assert r.returncode == 0, r.stdout + r.stderr
    counts = s["counts"]
    for key in ("uav/1/mavlink/HEARTBEAT", "uav/1/mavlink/LOCAL_POSITION_NED", "uav/1/mavlink/ATTITUDE_QUATERNION",
                "uav/1/mavlink/EXTENDED_SYS_STATE", "uav/1/mavlink/COMMAND_ACK", "uav/1/companion/setpoint",
                "uav/1/companion/tracking", "uav/1/companion/gains", "uav/1/companion/observer",
                "uav/1/companion/status", "uav/1/sitl/truth", "uav/1/companion/stats", "uav/1/sitl/stats"):
        assert counts.get(key, 0) > 0, (key, sorted(counts))
    # at the expected rates once the subscription matched (what was published before it reached no one):
    # one setpoint record per 10 ms of vehicle time, LOCAL_POSITION_NED at the 100 Hz loop rate
    for key in ("uav/1/companion/setpoint", "uav/1/mavlink/LOCAL_POSITION_NED"):
        first, last = s["samples"][key][0]["t_s"], s["samples"][key][-1]["t_s"]
        assert last - first > 0.5 * m["flight_time_s"], key  # matched early in the flight
        assert counts[key] >= 0.95 * (last - first) * 100.0, (key, counts[key], first, last)
    assert {"uav/1/companion/alive", "uav/1/sitl/alive"} <= set(s["alive"])
    # payloads parse, carry the schema, a timestamp and units in the field names
    for key, payloads in s["samples"].items():
        assert all(p is not None and p["schema"] == "bsnn-companion/telemetry/1" and "t_s" in p for p in payloads), key
        assert "application/json" in s["encodings"][key] and "bsnn-companion/telemetry/1" in s["encodings"][key]
    lpn = s["samples"]["uav/1/mavlink/LOCAL_POSITION_NED"][-1]["fields"]
    assert {"x_m", "vz_m_s", "time_boot_ms_ms"} <= set(lpn)
    # ground truth and observer estimate join by timestamp (both in the vehicle's simulated time)
    truth_t = sorted(s["truth_t"])
    import bisect
    joined = 0
    for o in s["observer"]:
        i = bisect.bisect_left(truth_t, o["t_s"])
        near = [abs(truth_t[j] - o["t_s"]) for j in (i - 1, i) if 0 <= j < len(truth_t)]
        joined += bool(near) and min(near) <= 0.02
    assert joined >= 0.9 * len(s["observer"])


def test_no_zenoh_peer_at_all_the_flight_is_unchanged(tmp_path):
    nobody = f"tcp/127.0.0.1:{free_tcp_port()}"  # nothing listens there
    r0, m0 = _fly(tmp_path, None, "plain")
    r1, m1 = _fly(tmp_path, nobody, "with_zenoh")
    assert r0.returncode == 0 and r1.returncode == 0, r1.stdout + r1.stderr
    assert m1["rmse_position_m"] == pytest.approx(m0["rmse_position_m"], rel=0.05)
    assert m1["setpoints_sent"] == pytest.approx(m0["setpoints_sent"], rel=0.05)


def test_an_invalid_zenoh_endpoint_is_refused_with_the_setting_named(tmp_path):
    r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--zenoh-connect", "127.0.0.1:7447", "--quiet",
                        "--report", str(tmp_path / "r")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--zenoh-connect" in r.stderr and "tcp/127.0.0.1:7447" in r.stderr


def test_standalone_bridge_fans_out_a_vehicle_with_no_companion(tmp_path):
    sub = Subscriber(tmp_path)
    port = free_udp_port()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{port}",
                             "--speed", "4", "--log-level", "WARNING", "--duration", "60"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run([sys.executable, "-m", "mavlink_bridge.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                            "--zenoh-connect", sub.endpoint, "--duration", "4"], cwd=REPO, capture_output=True,
                           text=True, timeout=60)
    finally:
        sitl.terminate()
        sitl.wait(20)
    s = sub.stop()
    assert r.returncode == 0, r.stderr
    c = s["counts"]
    assert c.get("uav/1/mavlink/HEARTBEAT", 0) >= 3 and c.get("uav/1/mavlink/ATTITUDE_QUATERNION", 0) > 100
    assert c.get("uav/1/mavlink/GLOBAL_POSITION_INT", 0) > 20 and "uav/1/bridge/alive" in s["alive"]
    hb = s["samples"]["uav/1/mavlink/HEARTBEAT"][-1]["fields"]
    assert hb["autopilot"] == 12 and hb["custom_mode"] == (4 << 16 | 3 << 24)


def test_bridge_refuses_a_bad_endpoint_naming_the_setting():
    r = subprocess.run([sys.executable, "-m", "mavlink_bridge.cli", "run", "--zenoh-connect", "localhost", "--duration",
                        "1"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--zenoh-connect" in r.stderr and "tcp/127.0.0.1:7447" in r.stderr


def test_a_slow_subscriber_does_not_slow_the_control_loop(tmp_path):
    """Real time, 100 Hz: the loop's wall-clock period p99 with a subscriber that blocks 5 ms per sample
    (it can take 200 samples/s of the ~1500/s published) stays within 1.3x + 2 ms of the p99 without."""
    r0, m0 = _fly(tmp_path, None, "alone", lockstep=False)
    sub = Subscriber(tmp_path, slow_ms=5.0)
    r1, m1 = _fly(tmp_path, sub.endpoint, "slow_sub", lockstep=False)
    s = sub.stop()
    assert r0.returncode == 0 and r1.returncode == 0, r1.stdout + r1.stderr
    assert sum(s["counts"].values()) > 100  # the subscriber really was there, and slow
    p99_alone, p99_slow = m0["loop_period_wall_p99_s"], m1["loop_period_wall_p99_s"]
    assert p99_slow <= 1.3 * p99_alone + 0.002, (p99_alone, p99_slow)
    assert m1["achieved_loop_rate_hz"] == pytest.approx(100.0, rel=0.03)


def _bridge_cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "mavlink_bridge.cli", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kw)


def _put_garbage(endpoint: str, key: str) -> None:
    """A foreign publisher: one malformed payload on a subscribed key (a real session, closed after)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        pub = session.declare_publisher(key)
        for _ in range(3):
            pub.put(b"\x00not json at all")
        session.get(key, timeout=0.5)  # a round trip: the puts have left this process (no wait-by-sleep)
        pub.undeclare()


def test_recorder_writes_mcap_that_reads_back_and_plots(tmp_path):
    port = free_tcp_port()
    mcap_path = tmp_path / "flight.mcap"
    rec = _bridge_cli("record", "uav/**", "-o", str(mcap_path), "--zenoh-listen", f"tcp/127.0.0.1:{port}",
                      "--duration", "150")
    try:
        r, m = _fly(tmp_path, f"tcp/127.0.0.1:{port}", "rep")
        assert r.returncode == 0, r.stdout + r.stderr
        _put_garbage(f"tcp/127.0.0.1:{port}", "uav/1/companion/status")
    finally:
        rec.send_signal(__import__("signal").SIGTERM)
        out, _ = rec.communicate(timeout=60)
    assert rec.returncode == 0, out
    assert "malformed payloads skipped" in out and " 0 malformed" not in out
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with mcap_path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name for s in summary.schemas.values()}
        setpoint_t: list[float] = []
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            record = json.loads(message.data)
            assert record["schema"] == "bsnn-companion/telemetry/1"
            if channel.topic == "uav/1/companion/setpoint":
                setpoint_t.append(record["t_s"])
    assert "bsnn-companion/telemetry/1" in schemas
    # every setpoint record once the recorder's subscription matched (10 ms of vehicle time apart)
    span = max(setpoint_t) - min(setpoint_t)
    assert span > 0.5 * m["flight_time_s"] and counts["uav/1/companion/setpoint"] >= 0.95 * span * 100.0
    assert counts["uav/1/sitl/truth"] > 100 and counts["uav/1/mavlink/HEARTBEAT"] > 5
    plots = tmp_path / "plots"
    p = subprocess.run([sys.executable, "-m", "mavlink_bridge.cli", "plot", str(mcap_path), "-o", str(plots)],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    for name in ("position.png", "path3d.png", "tracking_error.png", "gains.png", "actuators.png"):
        assert (plots / name).read_bytes()[:4] == b"\x89PNG", name


def test_monitor_renders_a_frame_with_the_expected_fields(tmp_path):
    port = free_tcp_port()
    mon = _bridge_cli("monitor", "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--once", "8",
                      env={**__import__("os").environ, "COLUMNS": "200"})
    udp = free_udp_port()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{udp}",
                             "--speed", "2", "--log-level", "WARNING", "--duration", "60"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        bridge = subprocess.run([sys.executable, "-m", "mavlink_bridge.cli", "run",
                                 "--connect", f"udpin:127.0.0.1:{udp}",
                                 "--zenoh-connect", f"tcp/127.0.0.1:{port}", "--duration", "4"], cwd=REPO,
                                capture_output=True, text=True, timeout=60)
        _put_garbage(f"tcp/127.0.0.1:{port}", "uav/1/mavlink/HEARTBEAT")
        out, _ = mon.communicate(timeout=60)
    finally:
        sitl.terminate()
        sitl.wait(20)
        if mon.poll() is None:
            mon.kill()
    assert bridge.returncode == 0 and mon.returncode == 0, out
    for text in ("vehicles", "HOLD", "disarmed", "uav/1/mavlink/ATTITUDE_QUATERNION", "uav/1/mavlink/HEARTBEAT",
                 "rate [Hz]", "malformed payloads skipped"):
        assert text in out, (text, out)
    assert "(0 malformed" not in out  # the garbage was counted


def _sitl_sending_to(udp: int) -> subprocess.Popen:
    """A SITL at 2x real time sending to 127.0.0.1:``udp`` (stopped by the test)."""
    return subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{udp}",
                             "--speed", "2", "--log-level", "WARNING", "--duration", "60"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_the_bridge_alone_is_the_hub_a_monitor_started_after_it_reaches(tmp_path):
    """`mavlink-bridge run` with the defaults listens on the meeting point; a `monitor` with the defaults,
    started later, connects there and shows the vehicle. The bridge asked the vehicle for its streams."""
    meet = f"tcp/127.0.0.1:{free_tcp_port()}"
    udp = free_udp_port()
    sitl = _sitl_sending_to(udp)
    bridge = _bridge_cli("run", "--connect", f"udpin:127.0.0.1:{udp}", "--zenoh-endpoint", meet, "--duration", "12",
                         "--log-level", "INFO")
    try:
        mon = subprocess.run([sys.executable, "-m", "mavlink_bridge.cli", "monitor", "--zenoh-endpoint", meet,
                              "--once", "5"], cwd=REPO, capture_output=True, text=True, timeout=60,
                             env={**__import__("os").environ, "COLUMNS": "200"})
        out, _ = bridge.communicate(timeout=60)
    finally:
        sitl.terminate()
        sitl.wait(20)
        if bridge.poll() is None:
            bridge.kill()
    assert mon.returncode == 0, mon.stderr
    assert "waiting for a peer at " + meet in mon.stderr
    assert "uav/1/mavlink/HEARTBEAT" in mon.stdout and "HOLD" in mon.stdout, mon.stdout
    assert f"listening on {meet}" in out, out
    assert "requesting its streams" in out, out


def test_the_bridge_connects_to_a_meeting_point_someone_already_listens_on(tmp_path):
    """The demo's topology: something (here a monitor; in the demo the companion) listens on the meeting
    point; the bridge finds the port taken, connects, and its fan-out reaches the listener."""
    meet = f"tcp/127.0.0.1:{free_tcp_port()}"
    mon = _bridge_cli("monitor", "--zenoh-listen", meet, "--once", "12", env={**__import__("os").environ,
                                                                              "COLUMNS": "200"})
    import time

    assert mon.stdout is not None
    deadline = time.monotonic() + 20.0  # until the monitor says it is subscribed (its own line, no sleep)
    head = ""
    while "subscribed to" not in head:
        ready, _, _ = select.select([mon.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            raise AssertionError(f"the monitor never subscribed: {head!r}")
        head += mon.stdout.readline()
    udp = free_udp_port()
    sitl = _sitl_sending_to(udp)
    try:
        bridge = subprocess.run([sys.executable, "-m", "mavlink_bridge.cli", "run", "--connect",
                                 f"udpin:127.0.0.1:{udp}", "--zenoh-endpoint", meet, "--duration", "5",
                                 "--log-level", "INFO"], cwd=REPO, capture_output=True, text=True, timeout=60)
        out, _ = mon.communicate(timeout=60)
        out = head + out
    finally:
        sitl.terminate()
        sitl.wait(20)
        if mon.poll() is None:
            mon.kill()
    assert bridge.returncode == 0 and "is taken" in bridge.stderr, bridge.stderr
    assert "uav/1/mavlink/HEARTBEAT" in out and "HOLD" in out, out


def test_the_identification_hover_flown_over_mavlink_finds_the_vehicle_and_publishes_it(tmp_path):
    """`companion identify --connect`: take off, hover, the doublets, land; against the bundled SITL's truth
    (attitude P 6.5 /s: τ 0.15 s; hover thrust m g / T_max), in the report folder and on Zenoh."""
    from companion.offline.configs import load_vehicle

    sub = Subscriber(tmp_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[zenoh]\nenabled = true\nconnect = ["{sub.endpoint}"]\n')
    udp = free_udp_port()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{udp}",
                             "--speed", "lockstep", "--log-level", "WARNING", "--duration", "200"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run([sys.executable, "-m", "companion.cli", "identify", "--connect", f"udpin:127.0.0.1:{udp}",
                            "--lockstep", "--config", str(cfg), "--report", str(tmp_path / "id"), "--quiet"],
                           cwd=REPO, capture_output=True, text=True, timeout=180)
    finally:
        sitl.terminate()
        sitl.wait(20)
    s = sub.stop()
    assert r.returncode == 0, r.stdout + r.stderr
    found = json.loads((tmp_path / "id" / "identified.json").read_text())["identified"]
    v = load_vehicle(REPO / "configs" / "vehicles" / "os4_plus.toml")
    hover_truth = v.mass_kg * v.gravity_m_s2 / v.max_thrust_n
    assert abs(found["hover_thrust_normalized"] - hover_truth) < 0.05 * hover_truth, found
    # the attitude loop as offline: 1/P (plus its rate loop) within 25 %, a clean fit (the recorded roll is
    # the one sent, the PX4 fold included; the steps on the vehicle's clock)
    att = found["attitude_time_constant_s"] + found["attitude_delay_s"]
    assert att == pytest.approx(1.0 / 6.5, rel=0.25) and found["attitude_r2"] > 0.95, found
    assert found["thrust_r2"] > 0.8, found
    assert "omega_c_rad_s" in (tmp_path / "id" / "overlay.toml").read_text()
    assert s["counts"]["uav/1/companion/identified"] == 1  # once, at the end
    record = s["samples"]["uav/1/companion/identified"][0]
    assert record["identified"] == pytest.approx(found) and record["error"] is None


def test_the_demo_topology_delivers_truth_and_companion_records_to_every_recorder(tmp_path):
    """`make demo`'s topology: the companion listens, the SITL and the recorders connect to it; the
    SITL's ground truth must reach every recorder through the companion, and the companion's records too."""
    meet_port = free_tcp_port()
    meet = f"tcp/127.0.0.1:{meet_port}"
    recorders = [_bridge_cli("record", "uav/**", "-o", str(tmp_path / f"r{i}.mcap"), "--zenoh-connect", meet,
                             "--duration", "150") for i in range(2)]
    udp = free_udp_port()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{udp}",
                             "--speed", "lockstep", "--log-level", "WARNING", "--duration", "200",
                             "--zenoh-connect", meet], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run([sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{udp}",
                            "--lockstep", "--controller", "pid", "--mission",
                            str(REPO / "configs" / "missions" / "hover.toml"), "--report", str(tmp_path / "rep"),
                            "--quiet", "--zenoh-listen", meet], cwd=REPO, capture_output=True, text=True, timeout=180)
    finally:
        sitl.terminate()
        sitl.wait(20)
        for rec in recorders:
            rec.send_signal(__import__("signal").SIGTERM)
            rec.communicate(timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    from mavlink_bridge.telemetry.recorder import read_mcap

    for i in range(2):
        data = read_mcap(tmp_path / f"r{i}.mcap")
        assert len(data.get("uav/1/sitl/truth", [])) > 100, (i, [k for k in sorted(data) if "sitl" in k])
        assert len(data.get("uav/1/companion/setpoint", [])) > 100 and data.get("uav/1/mavlink/HEARTBEAT"), \
            (i, {k: len(v) for k, v in data.items()})


def test_the_live_monitor_under_a_terminal_survives_garbage_and_markup_and_keeps_updating(tmp_path):
    """`mavlink-bridge monitor` in its live view, in a pseudo-terminal: malformed payloads and a STATUSTEXT
    full of rich markup arrive, then a later text; the screen read back shows the markup as text, the later
    text (it kept updating) and the rejects counted."""
    import os
    import pty
    import re
    import select as sel
    import time

    import zenoh

    port = free_tcp_port()
    meet = f"tcp/127.0.0.1:{port}"
    master, slave = pty.openpty()
    env = {**os.environ, "TERM": "xterm", "COLUMNS": "160", "LINES": "60"}
    mon = subprocess.Popen([sys.executable, "-m", "mavlink_bridge.cli", "monitor", "--zenoh-listen", meet,
                            "--duration", "12"], cwd=REPO, stdin=slave, stdout=slave, stderr=slave, env=env)
    os.close(slave)
    screen = b""

    def read_for(seconds: float) -> None:
        nonlocal screen
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ready, _, _ = sel.select([master], [], [], 0.1)
            if ready:
                try:
                    screen += os.read(master, 65536)
                except OSError:
                    return

    def shown(text: str) -> bool:
        return text in re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", screen.decode(errors="replace"))

    def record(**kw: object) -> bytes:
        return json.dumps({"schema": "bsnn-companion/telemetry/1", "t_s": 1.0, **kw}).encode()

    markup = "[/] [bold red]x[/bold red]"
    try:
        read_for(1.0)  # the monitor is up
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([meet]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf) as session:
            hb = record(component_id=1, fields={"autopilot": 12, "custom_mode": 4 << 16 | 3 << 24, "base_mode": 1})
            deadline = time.monotonic() + 8.0  # until the monitor shows it: the subscription may match late
            while not shown(markup) and time.monotonic() < deadline:
                session.put("uav/1/mavlink/HEARTBEAT", hb)
                for bad in (b"\x00\xff", b"[" * 50_000, record(component_id=1, fields={"custom_mode": "OFFBOARD"})):
                    session.put("uav/1/mavlink/HEARTBEAT", bad)
                session.put("uav/1/mavlink/STATUSTEXT", record(fields={"text": markup}))
                read_for(0.5)
            deadline = time.monotonic() + 5.0
            while not shown("after-the-garbage") and time.monotonic() < deadline:
                session.put("uav/1/mavlink/STATUSTEXT", record(fields={"text": "after-the-garbage"}))
                read_for(0.5)
    finally:
        mon.terminate()
        mon.wait(20)
        os.close(master)
    assert shown(markup)  # markup shown as text, not interpreted (nor fatal)
    assert shown("after-the-garbage")  # the screen went on updating after the garbage
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", screen.decode(errors="replace"))
    assert "HOLD" in text and "malformed" in text

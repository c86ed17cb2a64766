"""Unmodified third-party clients drive the SITL: MAVSDK 4.x (its native core) and MAVProxy."""
import contextlib
import math
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.wire import mavlink as M
from tests.sitl.conftest import REPO, free_udp_port

pytestmark = pytest.mark.slow  # MAVSDK and MAVProxy against the SITL process


class Events:
    """Wakes waiters whenever MAVSDK delivers a telemetry update (its callbacks run on its own thread)."""

    def __init__(self, telemetry) -> None:
        self.cond = threading.Condition()
        for name in ("flight_mode", "armed", "position_velocity_ned", "landed_state", "health", "in_air",
                     "attitude_euler"):
            getattr(telemetry, f"subscribe_{name}")(self._notify)

    def _notify(self, _data, _user_data=None) -> None:
        with self.cond:
            self.cond.notify_all()

    def until(self, predicate, timeout_s):
        """Block until ``predicate()`` is truthy (re-checked at each update) or the deadline passes."""
        with self.cond:
            return self.cond.wait_for(predicate, timeout_s)


def _read_until(proc, buffer: list[str], predicate, timeout_s: float) -> bool:
    """Read ``proc``'s stdout as it comes (select with a deadline) until ``predicate(text)``."""
    deadline = time.monotonic() + timeout_s
    fd = proc.stdout.fileno()
    while not predicate("".join(buffer)):
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                return predicate("".join(buffer))
            buffer.append(chunk.decode(errors="replace"))
    return True


@pytest.fixture
def sitl_sending_to():
    procs = []

    def start(*links, args: tuple[str, ...] = ()):
        p = subprocess.Popen(
            [sys.executable, "-m", "sitl.cli", "run", *sum((["--mavlink", x] for x in links), []), "--duration", "120",
             *args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.terminate()
        p.wait(10)


def test_mavsdk_connects_arms_flies_offboard_attitude_and_rates_and_lands(sitl_sending_to):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, AttitudeRate, Offboard
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

    port = free_udp_port()
    sitl_sending_to(f"udpout:127.0.0.1:{port}")  # like PX4 SITL: the vehicle sends to MAVSDK's port
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(m.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
        system = m.first_autopilot(15.0)
        assert system is not None
        tel, act, off = Telemetry(system), Action(system), Offboard(system)
        _until = Events(tel).until
        health = _until(lambda: (h := tel.health()) and h.is_armable and h.is_global_position_ok
                        and h.is_local_position_ok and h.is_home_position_ok and h, 10)
        assert health, tel.health()
        assert _until(lambda: tel.flight_mode() == FlightMode.HOLD, 5)
        act.arm()
        assert _until(lambda: tel.armed(), 3)
        off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.40))  # hover is 0.32: climb
        off.start()
        assert _until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 4)
        climbed = _until(lambda: tel.position_velocity_ned().position.down_m < -1.5, 6)
        assert climbed, tel.position_velocity_ned()
        assert tel.in_air()
        # set_attitude_rate: SET_ATTITUDE_TARGET with the attitude ignored (type_mask bit 7) and q = 0, PX4's rate
        # setpoint; 30°/s of yaw turns the vehicle, still in OFFBOARD (the SITL refused the zero quaternion: LAND)
        yaw0 = tel.attitude_euler().yaw_deg
        off.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, 0.33))
        turned = _until(lambda: abs((tel.attitude_euler().yaw_deg - yaw0 + 180.0) % 360.0 - 180.0) > 45.0, 6)
        assert turned and tel.flight_mode() == FlightMode.OFFBOARD, (tel.attitude_euler(), tel.flight_mode())
        off.set_attitude(Attitude(0.0, 0.0, tel.attitude_euler().yaw_deg, 0.32))
        off.stop()  # → HOLD
        assert _until(lambda: tel.flight_mode() == FlightMode.HOLD, 4)
        act.land()
        assert _until(lambda: tel.flight_mode() == FlightMode.LAND, 4)
        assert _until(lambda: tel.landed_state() == LandedState.LANDING, 4)
        assert _until(lambda: not tel.armed(), 30), tel.position_velocity_ned()
        assert tel.landed_state() == LandedState.ON_GROUND
        assert abs(tel.position_velocity_ned().position.down_m) < 0.05
    finally:
        m.destroy()


def _mavproxy(port: int, tmp_path: Path) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("mavproxy.py")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, str(exe), f"--master=udpin:127.0.0.1:{port}", "--daemon",
                             "--non-interactive", f"--state-basedir={tmp_path}"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


@contextlib.contextmanager
def _mavproxy_watching(sitl_sending_to, tmp_path: Path, first_mode: str, args: tuple[str, ...] = ()):
    """A SITL sending to MAVProxy and to a link of ours; yields ``(mavproxy, its output so far, our link)`` once
    MAVProxy has the vehicle online in ``first_mode``."""
    mp_port, our_port = free_udp_port(), free_udp_port()
    sitl_sending_to(f"udpout:127.0.0.1:{mp_port}", f"udpin:127.0.0.1:{our_port}", args=args)
    mp = _mavproxy(mp_port, tmp_path)
    out: list[str] = []
    try:
        assert _read_until(mp, out, lambda t: "online system 1" in t and first_mode in t, 20), "".join(out)
        link = VehicleLink(f"udpout:127.0.0.1:{our_port}")
        assert link.connect(10) is not None
        yield mp, out, link
        link.close()
    finally:
        _stop(mp)


def test_mavproxy_sees_the_vehicle_its_mode_a_takeoff_asked_disarmed_and_the_arming(sitl_sending_to, tmp_path):
    """PX4's order as QGroundControl sends it: NAV_TAKEOFF disarmed (AUTO.TAKEOFF, and Navigator's "Using minimum
    takeoff altitude" for param7 NaN), then the arming; MAVProxy sees each."""
    with _mavproxy_watching(sitl_sending_to, tmp_path, "LOITER") as (mp, out, link):
        nan = math.nan
        assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, nan, nan).accepted
        assert _read_until(mp, out, lambda t: "TAKEOFF" in t and "Using minimum takeoff altitude" in t, 10), \
            "".join(out)
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).accepted
        assert _read_until(mp, out, lambda t: "ARMED" in t, 10), "".join(out)


def test_mavproxy_sees_arducopters_guided_kept_through_a_takeoff_and_no_fence_breach(sitl_sending_to, tmp_path):
    """MAVProxy names an ArduCopter's modes from the HEARTBEAT (pymavlink's mode mapping): GUIDED asked is GUIDED
    seen, and a NAV_TAKEOFF in GUIDED climbs in it and holds there, GUIDED throughout (ModeGuided::takeoff_run), up
    to the LAND asked next; the SITL mapped GUIDED to its position hold, whose HEARTBEAT said LOITER. ArduPilot's
    SYS_STATUS keeps the geofence's health bit with no fence (update_sensor_status_flags); without it MAVProxy
    announced a "fence breach"."""
    with _mavproxy_watching(sitl_sending_to, tmp_path, "STABILIZE",
                            ("--personality", "ardupilot", "--imu-warmup", "0")) as (mp, out, link):
        assert link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).accepted
        assert _read_until(mp, out, lambda t: "Mode GUIDED" in t, 10), "".join(out)
        assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).accepted
        assert _read_until(mp, out, lambda t: "ARMED" in t, 10), "".join(out)
        assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).accepted
        assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000).accepted
        up = link.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -1.85 and abs(m.vz) < 0.1, 20)
        assert up is not None
        assert link.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0).accepted
        assert _read_until(mp, out, lambda t: "Mode LAND" in t, 10), "".join(out)
        text = "".join(out)
        between = text[text.index("Mode GUIDED"):text.index("Mode LAND")]
        assert "LOITER" not in between and "fence breach" not in text, text

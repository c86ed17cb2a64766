"""A SITL vehicle in a subprocess on free loopback ports, and a pymavlink client talking to it."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.wire import free_port

REPO = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    return free_port("udp")


class Sitl:
    """``python -m sitl.cli run`` listening on ``udpin:127.0.0.1:<port>``, stopped at teardown."""

    def __init__(self, *args: str) -> None:
        self.port = free_udp_port()
        self.args = ["--mavlink", f"udpin:127.0.0.1:{self.port}", *args]
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl.cli", "run", *self.args, "--duration", "300"],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def link(self, connect: bool = True, **kw) -> VehicleLink:
        """A client link; with ``connect`` it says hello until the vehicle's first HEARTBEAT."""
        link = VehicleLink(f"udpout:127.0.0.1:{self.port}", **kw)
        if connect:
            self.first_heartbeat = link.connect(20.0)
            assert self.first_heartbeat is not None, "no HEARTBEAT from the SITL"
        return link

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.stdout.read() if self.proc.stdout else ""


@pytest.fixture
def sitl_factory():
    started: list[Sitl] = []

    def start(*args: str) -> Sitl:
        s = Sitl(*args)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()

"""The Endpoint contract, run for every transport (UDP, TCP, in-memory), and the command tracker."""
from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterator

import pytest

from mavlink_bridge.mavlink.commands import CommandTracker, ack_test, answers_for
from mavlink_bridge.mavlink.connection import parse_connection
from mavlink_bridge.mavlink.endpoints import ENDPOINT_KINDS, Endpoint, UdpEndpoint, memory_pair, open_endpoint
from mavlink_bridge.mavlink.modes import MavCmd, MavResult
from mavlink_bridge.mavlink.wire import Codec, WireStats, free_port


def _udp() -> tuple[Endpoint, Endpoint]:
    port = free_port("udp")
    server = open_endpoint(parse_connection(f"udpin:127.0.0.1:{port}"))
    client = open_endpoint(parse_connection(f"udpout:127.0.0.1:{port}"))
    return client, server


def _tcp() -> tuple[Endpoint, Endpoint]:
    port = free_port("tcp")
    server = open_endpoint(parse_connection(f"tcpin:127.0.0.1:{port}"))
    client = open_endpoint(parse_connection(f"tcp:127.0.0.1:{port}"))
    return client, server


PAIRS = {"udp": _udp, "tcp": _tcp, "memory": memory_pair}


@pytest.fixture(params=list(PAIRS))
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[Endpoint, Endpoint]]:
    a, b = PAIRS[request.param]()
    yield a, b
    a.close()
    b.close()


def _receive(ep: Endpoint, codec: Codec, want: int, timeout_s: float = 5.0) -> list:
    got: list = []
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        ready, _, _ = select.select(ep.selectables(), [], [], 0.05)
        if ready:
            for data, _ in ep.recv():
                got += codec.decode(data, ep.stream)
    return got


def test_frames_cross_both_ways_and_select_sees_them(pair):
    a, b = pair
    ca, cb = Codec(1, 1), Codec(2, 191)
    stats = WireStats()
    a.send(ca.encode(ca.mav.heartbeat_encode(2, 12, 0, 0, 4)), stats)  # the client speaks first (udpin learns it)
    got = _receive(b, cb, 1)
    assert [m.get_type() for m in got] == ["HEARTBEAT"] and got[0].get_srcSystem() == 1 and stats.sent == 1
    for k in range(20):
        b.send(cb.encode(cb.mav.ping_encode(k, k, 0, 0)))
    got = _receive(a, ca, 20)
    assert [m.seq for m in got] == list(range(20))


def test_recv_with_nothing_waiting_returns_nothing_at_once(pair):
    a, _ = pair
    t0 = time.monotonic()
    assert a.recv() == [] and time.monotonic() - t0 < 0.05


def test_sending_to_a_peer_that_went_away_never_raises(pair):
    a, b = pair
    ca = Codec(1, 1)
    a.send(ca.encode(ca.mav.heartbeat_encode(2, 12, 0, 0, 4)))
    _receive(b, Codec(2, 1), 1)
    b.close()
    stats = WireStats()
    for _ in range(5):
        a.send(ca.encode(ca.mav.heartbeat_encode(2, 12, 0, 0, 4)), stats)
    a.recv()  # an ICMP port-unreachable or a reset is swallowed here
    assert stats.sent + stats.send_errors == 5


def test_every_kind_has_a_transport_and_a_bad_serial_device_is_refused_with_the_reason():
    assert {"udpin", "udpout", "tcp", "tcpin", "serial"} <= set(ENDPOINT_KINDS)
    assert parse_connection("serial:/dev/ttyACM0:921600") == parse_connection("/dev/ttyACM0:921600")
    with pytest.raises(ValueError, match="baud must be one of"):
        open_endpoint(parse_connection("serial:/dev/null:12345"))
    with pytest.raises(OSError, match="not a serial device"):
        open_endpoint(parse_connection("serial:/dev/null:57600"))
    with pytest.raises(FileNotFoundError):
        open_endpoint(parse_connection("serial:/dev/no-such-tty:57600"))


def test_a_serial_link_through_a_pseudo_terminal_carries_frames_both_ways_in_pieces():
    import os

    master, slave = os.openpty()
    ep = open_endpoint(parse_connection(f"serial:{os.ttyname(slave)}:921600"))
    try:
        tx, rx = Codec(1, 1), Codec(2, 1)
        frame = tx.encode(tx.mav.heartbeat_encode(2, 12, 0, 0, 4))
        os.write(master, frame[:5])  # a frame split across reads, as a UART delivers it
        got = [m for d, _ in ep.recv() for m in rx.decode(d, stream=True)]
        os.write(master, frame[5:] + frame)
        got += [m for d, _ in ep.recv() for m in rx.decode(d, stream=True)]
        assert [m.get_type() for m in got] == ["HEARTBEAT", "HEARTBEAT"]
        ep.send(frame)
        assert os.read(master, 4096) == frame
    finally:
        ep.close()
        os.close(master)
        os.close(slave)


class _Recorder:
    def __init__(self) -> None:
        self.sent: list = []

    def __call__(self, msg: object) -> None:
        self.sent.append(msg)


def _ack(codec: Codec, command: int, result: int):
    return codec.decode(codec.encode(codec.mav.command_ack_encode(command, result)))[0]


def test_the_tracker_resends_on_timeout_and_gives_up_after_its_retries():
    send = _Recorder()
    tr = CommandTracker(send, timeout_s=0.5, retries=3)
    tr.start("arm", 0.0, ["frame"], ack_test(MavCmd.COMPONENT_ARM_DISARM))
    outcomes = [tr.check(t / 10, []) for t in range(1, 25)]
    done = [o for o in outcomes if o is not None]
    assert len(send.sent) == 4 and tr.total_retries == 3  # first try and three resends
    assert len(done) == 1 and not done[0].accepted and done[0].reply is None and done[0].tries == 4
    assert not tr.busy


def test_the_tracker_reports_accept_and_refusal_from_the_ack():
    c = Codec(1, 1)
    tr = CommandTracker(_Recorder())
    tr.start("mode", 0.0, ["f"], ack_test(MavCmd.DO_SET_MODE))
    assert tr.check(0.1, [_ack(c, MavCmd.NAV_LAND, MavResult.ACCEPTED)]) is None  # another command's ACK
    out = tr.check(0.2, [_ack(c, MavCmd.DO_SET_MODE, MavResult.TEMPORARILY_REJECTED)])
    assert out is not None and not out.accepted and out.result == MavResult.TEMPORARILY_REJECTED
    tr.start("intervals", 1.0, ["f", "g"], ack_test(MavCmd.SET_MESSAGE_INTERVAL, needed=2))
    assert tr.check(1.1, [_ack(c, MavCmd.SET_MESSAGE_INTERVAL, MavResult.ACCEPTED)]) is None
    out = tr.check(1.2, [_ack(c, MavCmd.SET_MESSAGE_INTERVAL, MavResult.ACCEPTED)])
    assert out is not None and out.accepted and out.tries == 1
    with pytest.raises(RuntimeError):
        tr.start("a", 2.0, ["f"], ack_test(1))
        tr.start("b", 2.0, ["f"], ack_test(2))


def test_only_the_vehicles_own_frames_addressed_to_us_or_to_no_one_may_answer_a_command():
    """PX4 and ArduPilot address a COMMAND_ACK to the command's sender; another system's ACK, or the
    vehicle's ACK to a ground station, is not ours (a PARAM_VALUE, addressed to no one, may be)."""
    vehicle, stranger = Codec(1, 1), Codec(2, 1)
    camera = Codec(1, 100)  # the vehicle's system, another component

    def ack(codec: Codec, target: tuple[int, int]):
        m = codec.mav.command_ack_encode(MavCmd.NAV_LAND, MavResult.ACCEPTED, 0, 0, *target)
        return codec.decode(codec.encode(m))[0]

    ours, unaddressed = ack(vehicle, (245, 191)), ack(vehicle, (0, 0))
    to_gcs, to_other_component = ack(vehicle, (255, 190)), ack(vehicle, (245, 100))
    param = vehicle.decode(vehicle.encode(vehicle.mav.param_value_encode(b"GUID_OPTIONS", 8.0, 6, 1, 0)))[0]
    received = [ack(stranger, (245, 191)), ack(camera, (245, 191)), to_gcs, to_other_component, ours, unaddressed,
                param]
    assert answers_for(received, (1, 1), (245, 191)) == [ours, unaddressed, param]
    tr = CommandTracker(_Recorder())
    tr.start("land", 0.0, ["f"], ack_test(MavCmd.NAV_LAND))
    assert tr.check(0.1, answers_for(received[:4], (1, 1), (245, 191))) is None  # none of them answers it


def test_a_flood_of_new_peers_does_not_push_out_the_real_one():
    port = free_port("udp")
    now = [0.0]
    server = UdpEndpoint(parse_connection(f"udpin:127.0.0.1:{port}"), max_peers=16, clock=lambda: now[0])
    real = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    real.bind(("127.0.0.1", 0))
    try:
        real.sendto(b"hello", ("127.0.0.1", port))
        _drain(server)
        seen = {real.getsockname()[1]}
        for k in range(2500):  # 2,500 spoofed source ports over 25 s of the server's clock
            if k % 100 == 0:
                now[0] += 1.0
                real.sendto(b"still here", ("127.0.0.1", port))
            c = _socket_on_a_new_port(seen)
            c.sendto(b"x", ("127.0.0.1", port))
            c.close()
            if k % 50 == 49:
                _drain(server)
        _drain(server)
        assert real.getsockname() in server.peers and len(server.peers) <= 16
        assert server.peers_refused >= 2500 - 16 - 4 * 25  # the bucket admits at most 16 + 4/s × 25 s
    finally:
        server.close()
        real.close()


def test_the_udp_peer_table_stays_bounded_and_silent_peers_expire():
    now = [0.0]
    port = free_port("udp")
    server = UdpEndpoint(parse_connection(f"udpin:127.0.0.1:{port}"), max_peers=16, peer_timeout_s=5.0,
                         clock=lambda: now[0])
    clients = []
    try:
        for k in range(300):  # 300 source ports (spoofed peers, as far as the table can tell)
            c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            c.bind(("127.0.0.1", 0))
            c.sendto(b"x", ("127.0.0.1", port))
            clients.append(c)
            if k % 50 == 49:
                _drain(server)
        _drain(server)
        assert len(server.peers) <= 16
        # the flood came in one instant: 16 newcomers admitted (the bucket's depth), the rest refused
        assert server.peers_refused == 300 - 16 and server.peers_expired == 0
        now[0] = 10.0  # every peer silent for longer than the timeout
        server.send(b"y")
        assert server.peers == {}
    finally:
        server.close()
        for c in clients:
            c.close()


def test_a_routed_udp_endpoint_sends_to_its_vehicle_alone():
    port = free_port("udp")
    server = UdpEndpoint(parse_connection(f"udpin:127.0.0.1:{port}"))
    vehicle, gcs = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (vehicle, gcs):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            s.sendto(b"hello", ("127.0.0.1", port))
        _drain(server, want=2)
        server.route_to(vehicle.getsockname())
        server.send(b"setpoint")
        assert _recv_within(vehicle) == b"setpoint"
        assert _recv_within(gcs, 0.2) is None
    finally:
        server.close()
        vehicle.close()
        gcs.close()


def _socket_on_a_new_port(seen: set[int]) -> socket.socket:
    """A UDP socket on a loopback port not in ``seen`` (added to it). The OS hands a closed socket's port out
    again (about 1 in 12 of 5,000 here), and a datagram from a port still in the peer table is neither a new
    peer nor refused: the flood test missed its bound by 2 so."""
    for _ in range(1000):
        c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c.bind(("127.0.0.1", 0))
        p = c.getsockname()[1]
        if p not in seen:
            seen.add(p)
            return c
        c.close()
    raise AssertionError(f"no new loopback port in 1000 binds ({len(seen)} seen)")


def _drain(ep: UdpEndpoint, want: int = 0, timeout_s: float = 2.0) -> int:
    got, deadline = 0, time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select(ep.selectables(), [], [], 0.02)
        if ready:
            got += len(ep.recv())
        elif got >= want:
            break
    return got


def _recv_within(sock: socket.socket, timeout_s: float = 2.0) -> bytes | None:
    ready, _, _ = select.select([sock], [], [], timeout_s)
    return sock.recv(100) if ready else None

"""The setpoint echo (companion/flight/echo.py): what the vehicle says it flies against what was sent."""
from __future__ import annotations

import struct

from companion.flight.echo import (
    ECHO_GRACE_S,
    ECHO_SILENT_S,
    ECHO_WINDOW_S,
    FOREIGN_ECHOES,
    FOREIGN_WINDOW_S,
    SetpointEcho,
)

LEVEL = (1.0, 0.0, 0.0, 0.0)
TILTED = (0.9848077530122080, 0.1736481776669303, 0.0, 0.0)  # 20° of roll


def _float32(*values: float) -> tuple[float, ...]:
    return struct.unpack(f"<{len(values)}f", struct.pack(f"<{len(values)}f", *values))


def _watched(t_s: float = 0.0) -> SetpointEcho:
    echo = SetpointEcho()
    echo.watch(t_s, True)
    return echo


def test_an_echo_of_a_setpoint_sent_is_ours_to_float32_rounding_and_anything_else_is_foreign():
    echo = _watched()
    t = ECHO_GRACE_S
    echo.sent(t, TILTED, 0.4321)
    *q, thrust = _float32(*TILTED, 0.4321)
    assert not echo.echo(t + 0.05, (q[0], q[1], q[2], q[3]), thrust)
    assert echo.echo(t + 0.05, TILTED, 0.4331)  # a thousandth of thrust off: not ours
    assert echo.echo(t + 0.05, LEVEL, 0.4321)
    assert echo.echo(t + 0.05, (float("nan"), 0.0, 0.0, 0.0), 0.4321)
    assert (echo.echoes, echo.foreign_echoes) == (4, 3)


def test_a_setpoint_older_than_the_window_is_no_longer_an_echo():
    echo = _watched()
    echo.sent(1.0, LEVEL, 0.5)
    echo.sent(1.0 + ECHO_WINDOW_S + 0.01, TILTED, 0.5)  # what is sent later pushes the old one out
    assert not echo.echo(1.0 + ECHO_WINDOW_S + 0.02, TILTED, 0.5)
    assert echo.echo(1.0 + ECHO_WINDOW_S + 0.02, LEVEL, 0.5)


def test_echoes_count_only_while_watched_and_past_the_grace_each_time_the_watch_begins():
    echo = SetpointEcho()
    assert not echo.echo(0.0, TILTED, 0.9) and echo.echoes == 0  # not watched
    echo.watch(1.0, True)
    assert not echo.echo(1.0 + ECHO_GRACE_S - 0.01, TILTED, 0.9)  # in the grace
    assert echo.echo(1.0 + ECHO_GRACE_S, TILTED, 0.9)
    echo.watch(2.0, False)
    echo.watch(3.0, True)
    assert not echo.echo(3.1, TILTED, 0.9)  # a new grace
    assert echo.foreign_echoes == 1


def test_another_source_is_enough_foreign_echoes_within_the_window_and_never_one():
    echo = _watched()
    t = 1.0
    for k in range(FOREIGN_ECHOES - 1):
        echo.echo(t + k * 0.1, TILTED, 0.9, heartbeats=1)
        assert not echo.intruded(t + k * 0.1, heartbeats=2)
    # the next comes after the first has left the window: still not enough
    late = t + FOREIGN_WINDOW_S + 0.05
    echo.echo(late, TILTED, 0.9, heartbeats=3)
    assert not echo.intruded(late, heartbeats=4)
    echo.echo(late + 0.03, TILTED, 0.9, heartbeats=4)  # with the second, still within the window
    assert not echo.intruded(late + 0.03, heartbeats=4)  # no HEARTBEAT since the newest yet
    assert echo.intruded(late + 0.04, heartbeats=5)  # one came, and the watch goes on: still OFFBOARD
    assert echo.last_foreign == (*TILTED, 0.9)


def test_a_vehicle_leaving_offboard_echoes_its_own_loop_and_that_is_no_other_source():
    """A pilot's HOLD: the vehicle's own loop's setpoints are echoed before its HEARTBEAT says HOLD. The watch
    ends on that HEARTBEAT and forgets them; a verdict needed a HEARTBEAT after the newest of them."""
    echo = _watched()
    for k in range(5):
        echo.echo(1.0 + 0.1 * k, LEVEL, 0.35, heartbeats=7)
    assert not echo.intruded(1.45, heartbeats=7)
    echo.watch(1.5, False)  # the next HEARTBEAT (the 8th) says HOLD
    assert not echo.intruded(1.5, heartbeats=8)
    echo.watch(1.6, True)  # back in OFFBOARD: a new grace, nothing remembered
    assert not echo.intruded(1.6 + ECHO_GRACE_S, heartbeats=9) and echo.foreign_echoes == 5


def test_the_companions_attitude_at_another_thrust_is_its_stream_altered_and_needs_no_heartbeat():
    """No mode of the vehicle's flies the companion's attitude to float32: that at another thrust is its own
    setpoint rewritten on the way, and the verdict comes without waiting for a HEARTBEAT."""
    echo = _watched()
    t = ECHO_GRACE_S
    for k in range(FOREIGN_ECHOES):
        t = ECHO_GRACE_S + 0.1 * k
        echo.sent(t, TILTED, 0.45)
        assert echo.echo(t + 0.02, TILTED, 1.0, heartbeats=3)
    assert echo.intruded(t + 0.02, heartbeats=3) and echo.altered
    other = _watched()
    for k in range(FOREIGN_ECHOES):
        other.sent(ECHO_GRACE_S + 0.1 * k, TILTED, 0.45)
        other.echo(ECHO_GRACE_S + 0.1 * k + 0.02, LEVEL, 0.45, heartbeats=3)  # another attitude: not ours
    assert not other.intruded(ECHO_GRACE_S + 0.3, heartbeats=3) and not other.altered
    assert other.intruded(ECHO_GRACE_S + 0.3, heartbeats=4)


def test_arducopters_echo_is_the_thrust_alone_and_its_own_zero_throttle_is_not_compared():
    """ArduCopter's ATTITUDE_TARGET carries its attitude controller's shaped target with the thrust received:
    its own attitude at the thrust sent is ours, another thrust is foreign whatever the attitude, a zero
    thrust (the mode's own, on the ground and spooling up) is not compared at all, and the companion's
    attitude at another thrust is another source's (the attitude that would tell it is not echoed)."""
    echo = SetpointEcho(thrust_only=True)
    echo.watch(0.0, True)
    t = ECHO_GRACE_S
    echo.sent(t, TILTED, 0.4321)
    (thrust,) = _float32(0.4321)
    shaped = (0.9961946980917455, 0.0871557427476582, 0.0, 0.0)  # 10° of roll on the way to the 20° sent
    assert not echo.echo(t + 0.05, shaped, thrust)
    assert not echo.echo(t + 0.05, LEVEL, 0.0) and echo.echoes == 1  # not compared, not counted
    for k in range(FOREIGN_ECHOES):
        assert echo.echo(t + 0.1 * (k + 1), TILTED, 0.6)
    assert echo.intruded(t + 0.3, heartbeats=1) and not echo.altered
    assert echo.echo(t + 0.4, shaped, float("nan"))
    assert (echo.echoes, echo.foreign_echoes) == (FOREIGN_ECHOES + 2, FOREIGN_ECHOES + 1)


def test_a_watch_that_compares_no_echo_for_a_while_is_silent_and_one_echo_ends_that():
    """A vehicle that sends no ATTITUDE_TARGET (an ArduCopter that refused the interval asked): once the watch
    has run ECHO_SILENT_S past its grace with nothing compared, the check says it sees nothing; not before,
    not unwatched, and not after one echo compared."""
    echo = SetpointEcho()
    assert not echo.silent(100.0)  # never watched
    echo.watch(1.0, True)
    assert not echo.silent(1.0 + ECHO_GRACE_S + ECHO_SILENT_S - 0.01)
    assert echo.silent(1.0 + ECHO_GRACE_S + ECHO_SILENT_S)
    echo.sent(7.0, LEVEL, 0.5)
    echo.echo(7.0, LEVEL, 0.5)
    assert not echo.silent(8.0)

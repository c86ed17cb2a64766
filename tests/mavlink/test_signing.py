"""MAVLink 2 signing per the signing rules: keys from files, timestamps from the clock, monotonic and
persisted, replays rejected (within a run and from an earlier one), a forged frame cannot lock a stream."""
from __future__ import annotations

import pytest

from mavlink_bridge.mavlink.signing import EPOCH_2015_S, Signing, SigningKeyError, load_key, timestamp_now
from mavlink_bridge.mavlink.wire import Codec

KEY = bytes(range(32))


def _frame(codec: Codec, seq: int = 0) -> bytes:
    return codec.encode(codec.mav.ping_encode(seq, seq, 0, 0))


def _received(codec: Codec, data: bytes) -> list:
    return [m for m in codec.decode(data) if m.get_type() == "PING"]


def test_timestamps_start_at_the_clock_and_never_go_back():
    t = [EPOCH_2015_S + 10 * 365 * 86400.0]
    s = Signing(KEY, clock=lambda: t[0])
    assert s.state.timestamp == timestamp_now(lambda: t[0]) > 3e13  # ~2025 in 10 µs units, not 2015
    c = Codec(1, 1, signing=s)
    _frame(c)
    first = s.state.timestamp
    t[0] -= 3600.0  # the clock goes back an hour: the timestamp does not
    _frame(c)
    assert s.state.timestamp == first + 1
    t[0] += 7200.0
    _frame(c)
    assert s.state.timestamp == timestamp_now(lambda: t[0]) + 1


def test_a_replay_within_a_run_is_rejected():
    tx, rx = Codec(1, 1, signing=Signing(KEY)), Codec(2, 1, signing=Signing(KEY))
    f = _frame(tx)
    assert len(_received(rx, f)) == 1
    assert _received(rx, f) == []  # the same bytes again: the timestamp did not increase
    assert rx.signer is not None and rx.signer.rejected_replay == 1
    assert len(_received(rx, _frame(tx, 1))) == 1


def test_a_replay_from_an_earlier_run_is_rejected_after_a_restart(tmp_path):
    state = tmp_path / "state.json"
    tx = Codec(1, 1, signing=Signing(KEY))
    rx = Signing(KEY, state)
    old = [_frame(tx, i) for i in range(3)]
    first_run = Codec(2, 1, signing=rx)
    assert [len(_received(first_run, f)) for f in old] == [1, 1, 1]
    rx.save()
    again = Codec(2, 1, signing=Signing(KEY, state))  # the next run, same state file
    assert [_received(again, f) for f in old] == [[], [], []]  # each seen in the earlier run
    assert len(_received(again, _frame(tx, 9))) == 1


def test_a_frame_dated_2015_or_a_minute_behind_is_refused_as_a_new_stream():
    rx = Codec(2, 1, signing=Signing(KEY))
    stale = Codec(1, 1, signing=Signing(KEY, clock=lambda: EPOCH_2015_S + 1.0))
    assert _received(rx, _frame(stale)) == []
    late = Codec(3, 1, signing=Signing(KEY, clock=lambda: __import__("time").time() - 120.0))
    assert _received(rx, _frame(late)) == []
    fresh = Codec(4, 1, signing=Signing(KEY, clock=lambda: __import__("time").time() - 30.0))
    assert len(_received(rx, _frame(fresh))) == 1  # within the minute the rules allow


def test_a_forged_frame_dated_far_ahead_does_not_lock_the_stream_out():
    tx, rx = Codec(1, 1, signing=Signing(KEY)), Codec(2, 1, signing=Signing(KEY))
    assert len(_received(rx, _frame(tx))) == 1
    ahead = Codec(1, 1, signing=Signing(bytes(32), clock=lambda: 4e9))  # wrong key, timestamp in 2096
    assert _received(rx, _frame(ahead)) == []
    assert len(_received(rx, _frame(tx, 1))) == 1  # pymavlink's own check would refuse this one
    assert rx.signer is not None and rx.signer.rejected_signature == 1


def test_unsigned_and_wrongly_signed_frames_are_dropped_and_counted():
    rx = Codec(2, 1, signing=Signing(KEY))
    assert _received(rx, _frame(Codec(1, 1))) == []
    assert _received(rx, _frame(Codec(1, 1, signing=Signing(bytes(32))))) == []
    assert rx.stats.bad_signature == 2
    plain = Codec(3, 1)
    assert len(_received(plain, _frame(Codec(1, 1, signing=Signing(KEY))))) == 1
    assert plain.signed_seen == 1  # a vehicle that signs, heard without a key
    assert plain.signed_systems == {1}, plain.signed_systems  # and which system signs


def test_key_files(tmp_path):
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "raw").write_bytes(KEY)
    assert load_key(tmp_path / "hex") == KEY == load_key(tmp_path / "raw")
    (tmp_path / "short").write_text("abcd")
    (tmp_path / "junk").write_bytes(b"\xff" * 40)
    for name, reason in (("short", "is 2"), ("junk", "64 hex digits"), ("none", "no such key file")):
        with pytest.raises(SigningKeyError, match=reason):
            load_key(tmp_path / name)


def test_a_damaged_state_file_falls_back_to_the_clock(tmp_path):
    state = tmp_path / "state.json"
    state.write_text("{not json")
    s = Signing(KEY, state)
    assert s.state.timestamp >= timestamp_now() - 100
    s.save()
    assert Signing(KEY, state).state.timestamp > s.state.timestamp - 1

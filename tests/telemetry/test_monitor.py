"""The monitor treats the network as untrusted: malformed payloads, wrong field types, rich markup in
text and keys outside the scheme are counted and never raise; the screen still renders."""
from __future__ import annotations

import json

import pytest
from rich.console import Console

from mavlink_bridge.telemetry.keys import SCHEMA
from mavlink_bridge.telemetry.monitor import MonitorState, render

HB = "uav/1/mavlink/HEARTBEAT"


def _rec(**kw: object) -> bytes:
    return json.dumps({"schema": SCHEMA, "t_s": 1.0, **kw}).encode()


MALFORMED = [
    (HB, b"\x00\xff not json"),
    (HB, b"[1, 2, 3]"),
    (HB, b'"a string"'),
    (HB, json.dumps({"t_s": 1.0}).encode()),  # no schema
    (HB, json.dumps({"schema": "someone/else/1"}).encode()),
    (HB, _rec(component_id=1, fields={"autopilot": 12, "custom_mode": "OFFBOARD", "base_mode": 129})),
    (HB, _rec(component_id=1, fields={"autopilot": None, "custom_mode": 1e300, "base_mode": -5})),
    (HB, _rec(component_id=1, fields="not a table")),
    ("uav/1/mavlink/LOCAL_POSITION_NED", _rec(fields={"x_m": "1", "y_m": [1], "z_m": {"a": 1}})),
    ("uav/1/mavlink/ATTITUDE", _rec(fields={"roll_rad": 1e308 * 10, "pitch_rad": True, "yaw_rad": None})),
    ("uav/1/mavlink/STATUSTEXT", _rec(fields={"text": 12345})),
    ("uav/1/companion/gains", _rec(x=[1, 2], y={"kp_rel": "big"}, z=None)),
    ("uav/1/companion/observer", _rec(xi_hat_ned_m_s2=[1.0, "x"])),
    ("uav/1/companion/tracking", _rec(error_norm_m=[0.1], phase={"p": 1})),
    ("uav/1/companion/status", b"[" * 100_000),  # deep nesting
]


def test_every_malformed_payload_is_counted_and_nothing_raises():
    s = MonitorState()
    for k, (key, payload) in enumerate(MALFORMED):
        s.ingest(key, payload, float(k))
    assert s.bad_payloads >= 6 and s.bad_fields >= 2
    Console(record=True, width=200).print(render(s, 20.0))  # the screen still renders


def test_markup_in_a_statustext_is_shown_as_text():
    s = MonitorState()
    s.ingest("uav/1/mavlink/STATUSTEXT", _rec(fields={"text": "[/] [bold red]x[/bold red] [link=file:///etc]"}), 0.0)
    c = Console(record=True, width=300)
    c.print(render(s, 0.0))
    screen = c.export_text()
    assert "[/] [bold red]x[/bold red]" in screen


@pytest.mark.parametrize("key", ["uav/[red]x[/red]/mavlink/HEARTBEAT", "uav/1", "other/1/mavlink/HEARTBEAT",
                                 "uav/99999/mavlink/HEARTBEAT", "uav/1/../../etc"])
def test_keys_outside_the_scheme_are_ignored_and_counted(key):
    s = MonitorState()
    s.ingest(key, _rec(component_id=1, fields={"autopilot": 12, "custom_mode": 0, "base_mode": 0}), 0.0)
    assert s.foreign_keys == 1 and s.keys == {} and s.vehicles == {}


def test_a_flood_of_new_keys_is_bounded():
    s = MonitorState()
    for k in range(2000):
        s.ingest(f"uav/1/junk/k{k}", _rec(), float(k))
    assert len(s.keys) == 500 and s.foreign_keys == 1500


def test_a_good_heartbeat_still_shows_the_mode():
    s = MonitorState()
    s.ingest(HB, _rec(component_id=1, fields={"autopilot": 12, "custom_mode": 6 << 16, "base_mode": 129}), 0.0)
    assert s.vehicles["1"]["mode"] == "OFFBOARD" and s.vehicles["1"]["armed"]


def test_the_recorder_keeps_only_scheme_keys_and_our_payloads(tmp_path):
    from mavlink_bridge.telemetry.recorder import McapRecorder, read_mcap

    rec = McapRecorder(tmp_path / "r.mcap")
    assert rec.add("uav/1/companion/status", _rec(phase="mission"), 1)
    assert not rec.add("uav/[red]x[/red]/companion/status", _rec(), 2)
    assert not rec.add("uav/1/companion/status", b"[" * 100_000, 3)
    for k in range(600):
        rec.add(f"uav/1/junk/k{k}", _rec(), 4 + k)
    rec.close()
    assert rec.foreign_keys == 1 + 101 and rec.malformed == 1 and len(rec.channels) == 500
    assert list(read_mcap(tmp_path / "r.mcap"))[0] == "uav/1/companion/status"

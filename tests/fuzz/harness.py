"""Fuzz targets, deterministic with a seed and bounded in count: what `tests/fuzz/test_fuzz.py` runs at a
few thousand inputs and `make fuzz` (``python -m tests.fuzz``) at 10⁵ per target.

Inputs:

- **frames**: garbage datagrams, valid MAVLink 2 frames of random type with random field values (NaN,
  ±inf, huge, tiny, negative, ordinary) from random system ids, and valid frames whose payload bytes
  were mutated and whose CRC was recomputed (so they pass the CRC and reach the handlers);
- **payloads**: random bytes and random JSON (nesting, rich markup, huge numbers, wrong types) under keys
  inside and outside the Zenoh key scheme.

Targets, each with the properties checked:

- ``sitl``: the SITL's MAVLink shell in process (lockstep, an in-memory link): it never raises, every
  datagram that holds no valid frame is counted as dropped, everything it sends is finite, and its
  physics stays on time (simulated time = accepted setpoints × the lockstep period);
- ``companion``: a whole hover mission of the companion's flight loop against that SITL, frames injected
  between ticks. From foreign systems the mission must still end in exit 0; claiming to be the vehicle
  (its system id, random fields) it must end with a documented exit code. Either way it never raises and
  every setpoint it sends is finite, a unit quaternion, thrust in [0, 1];
- ``monitor``: :class:`MonitorState` and the MCAP recorder: never raise, the screen renders, and every
  sample is accounted for (kept, bad payload or foreign key).
"""
from __future__ import annotations

import dataclasses
import json
import math
import random
import struct
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as M
from pymavlink.generator.mavcrc import x25crc

from mavlink_bridge.mavlink.wire import Codec

__all__ = ["FuzzReport", "frames", "payloads", "fuzz_sitl", "fuzz_companion", "fuzz_monitor", "TARGETS", "run_target"]

FLOATS = (math.nan, math.inf, -math.inf, 3e38, -3e38, 1e-40, 0.0, -0.0, 1.0, -1.0, 0.5, 100.0, 1e9)
# what the targets handle (so that fuzzing reaches them), and a share of everything else
FOCUS = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE", "EXTENDED_SYS_STATE",
         "COMMAND_ACK", "COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET", "PARAM_SET", "PARAM_REQUEST_READ",
         "PARAM_REQUEST_LIST", "PARAM_VALUE", "STATUSTEXT", "PING", "TIMESYNC", "SYS_STATUS", "HIGHRES_IMU",
         "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED", "SCALED_IMU", "RAW_IMU", "AUTOPILOT_VERSION")
ALL_TYPES = sorted((cls for cls in M.mavlink_map.values() if cls.msgname != "BAD_DATA"), key=lambda c: c.msgname)


@dataclass
class FuzzReport:
    """What one target took and how it held."""

    target: str
    inputs: int
    rejected: int  # counted by the target as dropped, rejected or foreign
    expected_invalid: int  # inputs an independent decoder finds no valid frame in
    wall_s: float
    outcome: str

    @property
    def rate(self) -> float:
        return self.inputs / self.wall_s if self.wall_s > 0 else 0.0


def _value(rng: random.Random, fmt: str) -> Any:
    if fmt in "fd":
        return rng.choice(FLOATS) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)
    if fmt == "c":
        return bytes([rng.randrange(256)])
    limits = {"b": (-128, 127), "B": (0, 255), "h": (-2**15, 2**15 - 1), "H": (0, 2**16 - 1),
              "i": (-2**31, 2**31 - 1), "I": (0, 2**32 - 1), "q": (-2**63, 2**63 - 1), "Q": (0, 2**64 - 1)}
    lo, hi = limits[fmt]
    return rng.choice((lo, hi, 0, 1, rng.randint(lo, hi)))


def random_message(rng: random.Random, target_system: int | None = None) -> Any:
    """A message of a random type (mostly one the targets handle) with random field values."""
    if rng.random() < 0.8:
        cls = getattr(M, f"MAVLink_{rng.choice(FOCUS).lower()}_message")
    else:
        cls = rng.choice(ALL_TYPES)
    fmt = cls.native_format  # b"<..." over ordered_fieldnames; the constructor takes fieldnames' order
    args: list[Any] = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        j = cls.ordered_fieldnames.index(name)
        code, n = chr(fmt[j + 1]), cls.array_lengths[j]
        if name == "target_system" and target_system is not None and rng.random() < 0.7:
            args.append(target_system)
        elif ftype == "char":
            args.append(bytes(rng.randrange(32, 127) for _ in range(max(1, n) if rng.random() < 0.9 else 1)))
        elif n:
            args.append([_value(rng, code) for _ in range(n)])
        else:
            args.append(_value(rng, code))
    return cls(*args)


def _encode(rng: random.Random, codec: Codec, msg: Any) -> bytes | None:
    try:
        return codec.encode(msg)
    except (struct.error, TypeError, ValueError, OverflowError):
        return None


def _recrc(frame: bytearray) -> bytes:
    """Recompute a MAVLink 2 frame's CRC (header after the magic, payload, the message's CRC extra)."""
    if frame[0] != 0xFD or len(frame) < 12:
        return bytes(frame)
    plen = frame[1]
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    extra = M.mavlink_map[msgid].crc_extra if msgid in M.mavlink_map else 0
    crc = x25crc(bytes(frame[1:10 + plen]))
    crc.accumulate(bytes([extra]))
    frame[10 + plen:12 + plen] = struct.pack("<H", crc.crc)
    return bytes(frame[:12 + plen])


def frames(seed: int, n: int, target_system: int = 1, sysids: tuple[int, ...] | None = None) -> Iterator[bytes]:
    """``n`` fuzz datagrams (module docstring), deterministic in ``seed``; senders drawn from ``sysids``
    (default: any 1-255)."""
    rng = random.Random(seed)
    codecs: dict[int, Codec] = {}
    produced = 0
    while produced < n:
        roll = rng.random()
        if roll < 0.15:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        else:
            sysid = rng.choice(sysids) if sysids else rng.randrange(1, 256)
            codec = codecs.setdefault(sysid, Codec(sysid, rng.choice((1, 190, 191))))
            encoded = _encode(rng, codec, random_message(rng, target_system))
            if encoded is None:
                continue
            if roll < 0.45:  # mutate payload bytes, keep the CRC valid
                b = bytearray(encoded)
                for _ in range(rng.randrange(1, 6)):
                    if len(b) > 12:
                        b[rng.randrange(10, len(b) - 2)] = rng.randrange(256)
                data = _recrc(b)
            elif roll < 0.5:  # truncated
                data = encoded[:rng.randrange(1, len(encoded))]
            else:
                data = encoded
        produced += 1
        yield data


def _invalid(data: bytes) -> bool:
    return not Codec(250, 1).decode(data)


def _finite_fields(msg: Any) -> bool:
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        for x in (v if isinstance(v, list) else [v]):
            if isinstance(x, float) and not math.isfinite(x):
                return False
    return True


# -- the SITL ------------------------------------------------------------------------------------------

def _sitl(lockstep_period_s: float = 0.01) -> tuple[Any, Any, Any]:
    from mavlink_bridge.common.schema import build
    from mavlink_bridge.mavlink.endpoints import memory_pair
    from sitl.autopilot.modes import AutopilotConfig
    from sitl.physics.airframe import VehicleConfig
    from sitl.scenario import ScenarioConfig
    from sitl.shell import LOCKSTEP, MavlinkShell
    from sitl.simulation import SimulatedVehicle

    sim = SimulatedVehicle(build(VehicleConfig, {}), build(AutopilotConfig, {}), build(ScenarioConfig, {}))
    ours, theirs = memory_pair()
    shell = MavlinkShell(sim, [theirs], 1, LOCKSTEP, lockstep_period_s, stats_period_s=1e9)
    return shell, ours, theirs


def fuzz_sitl(seed: int, n: int) -> FuzzReport:
    """Fuzz frames into the SITL's shell (module docstring); raises AssertionError on a broken property."""
    shell, ours, _ = _sitl()
    t0 = time.perf_counter()
    expected = 0
    sent_bad = 0
    batch: list[bytes] = []
    companion = Codec(245, 191)  # a well-behaved client among the fuzz: level hover setpoints step the physics
    for k, data in enumerate(frames(seed, n)):
        expected += _invalid(data)
        ours.send(data)
        batch.append(data)
        if k % 10 == 0:
            ours.send(companion.encode(companion.mav.set_attitude_target_encode(k, 1, 1, 7, [1.0, 0.0, 0.0, 0.0],
                                                                                 0.0, 0.0, 0.0, 0.5)))
        if len(batch) >= 50:
            shell.poll(0.0)
            batch.clear()
            for reply, _ in ours.recv():
                sent_bad += sum(not _finite_fields(m) for m in Codec(250, 1).decode(reply))
    shell.poll(0.0)
    wall = time.perf_counter() - t0
    drops = shell.frames_dropped()
    st = shell.stats
    period = shell.lockstep_period_s
    assert drops >= expected, f"{expected} datagrams held no valid frame, {drops} counted as dropped"
    assert sent_bad == 0, f"{sent_bad} frames sent with a non-finite field"
    assert all(math.isfinite(x) for x in shell.sim.plant.x), "the plant's state went non-finite"
    assert abs(shell.sim.t - st.lockstep_steps * period) < 1e-6 * max(1, st.lockstep_steps), "physics off time"
    return FuzzReport("sitl", n, drops + st.foreign_target + st.bad_setpoints, expected, wall,
                      f"held: {st.setpoints} setpoints accepted, {st.bad_setpoints} refused; sim time "
                      f"{shell.sim.t:.2f} s = steps × period")


# -- the companion ----------------------------------------------------------------------------------------

def fuzz_companion(seed: int, n: int, spoof: bool = False, max_flight_s: float = 120.0) -> FuzzReport:
    """A hover mission against the in-process SITL with ``n`` fuzz frames injected while it flies (all
    within the first ~15 s of flight). ``spoof``: frames claim the vehicle's system id."""
    from companion.config import load_companion, load_mission
    from companion.flight.loop import FlightLoop, LockstepClock
    from companion.flight.offboard import EXIT_OK
    from companion.flight.recorder import FlightRecorder
    from mavlink_bridge.common.configfile import builtin_config
    from mavlink_bridge.mavlink.client import VehicleLink

    cfg = load_companion(None)
    cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, lockstep=True))
    shell, ours, theirs = _sitl()
    link = VehicleLink(ours, cfg.link.system_id, cfg.link.component_id)
    wall = [1000.0]
    clock = LockstepClock(lambda: wall[0])
    recorder = FlightRecorder(None, (cfg.link.system_id, cfg.link.component_id))
    loop = FlightLoop(cfg, load_mission(builtin_config("missions/hover.toml")), link, clock, recorder,
                      wall_timeout_s=max_flight_s * 10)
    sysids = (1,) if spoof else tuple(i for i in range(2, 256))
    fuzz = frames(seed, n, target_system=cfg.link.system_id, sysids=sysids)
    per_tick = max(1, n // 1500)  # spread over ~15 s of flight at 100 Hz
    expected = injected = 0
    bad_setpoints = setpoints = 0
    tap = _Tap(theirs)
    result = None
    t0 = time.perf_counter()
    steps = 0
    while result is None and steps < max_flight_s * 100:
        steps += 1
        before = shell.stats.setpoints
        shell.poll(0.0)  # the companion's setpoints: lockstep steps (and the telemetry they bring)
        if shell.stats.setpoints == before:  # none yet (or lost): the vehicle's time runs on by itself
            shell.sim.advance(0.01)
            shell._after_advance()
        for data in (next(fuzz, None) for _ in range(per_tick)):
            if data is not None and injected < n:
                expected += _invalid(data)
                theirs.send(data)  # to the companion, as if from the network
                injected += 1
        wall[0] += 0.01
        result = loop.tick(link.poll(0.0))
        for m in tap.setpoints():
            setpoints += 1
            q, thrust = tuple(m.q), m.thrust
            unit = abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-3
            if not (all(math.isfinite(c) for c in q) and unit and 0.0 <= thrust <= 1.0):
                bad_setpoints += 1
    wall_s = time.perf_counter() - t0
    assert result is not None, "the mission did not end"
    assert bad_setpoints == 0, f"{bad_setpoints} of {setpoints} setpoints were not finite unit attitudes"
    tel, codec = loop.telemetry.counters, link.codec.stats
    rejected = codec.dropped + tel.foreign_messages + tel.rejected_messages
    assert rejected >= expected, f"{expected} invalid datagrams, {rejected} counted"
    documented = {0, 2, 3, 4, 5, 6, 7}
    if spoof:
        assert result.exit_code in documented, result
    else:
        assert result.exit_code == EXIT_OK, f"foreign frames changed the flight: {result.exit_code} {result.message}"
        assert tel.foreign_messages >= injected - expected - codec.dropped, "foreign frames were not counted"
    return FuzzReport("companion (spoofed vehicle id)" if spoof else "companion (foreign systems)", injected,
                      rejected, expected, wall_s, f"exit {result.exit_code}: {result.message[:60]}; "
                      f"{setpoints} setpoints, all finite")


class _Tap:
    """A copy of every datagram delivered to an in-memory end: what the companion sent the SITL."""

    def __init__(self, end: Any) -> None:
        self.log: list[bytes] = []
        self.seen = 0
        self.codec = Codec(250, 1)
        original = end.deliver

        def deliver(data: bytes) -> None:
            self.log.append(bytes(data))
            original(data)
        end.deliver = deliver

    def setpoints(self) -> list[Any]:
        """The SET_ATTITUDE_TARGETs since the last call."""
        new, self.seen = self.log[self.seen:], len(self.log)
        return [m for d in new for m in self.codec.decode(d) if m.get_type() == "SET_ATTITUDE_TARGET"]


# -- the monitor and recorder -----------------------------------------------------------------------------

MARKUP = ("[/]", "[bold red]x[/bold red]", "[link=file:///etc/passwd]x[/link]", "\x1b[2J", "\u202e", "%s%n", "")


def _json_value(rng: random.Random, depth: int = 0) -> Any:
    roll = rng.random()
    if depth > 3 or roll < 0.3:
        return rng.choice((None, True, 1, -1, 2**70, 1e308, -1e308, 0.5, rng.choice(MARKUP), "x" * rng.randrange(300)))
    if roll < 0.65:
        keys = ("schema", "t_s", "fields", "component_id", "autopilot", "custom_mode", "base_mode", "text",
                "x_m", "roll_rad", "error_norm_m", "phase", "kp_rel", "xi_hat_ned_m_s2", "x", rng.choice(MARKUP))
        return {rng.choice(keys): _json_value(rng, depth + 1) for _ in range(rng.randrange(6))}
    return [_json_value(rng, depth + 1) for _ in range(rng.randrange(5))]


def payloads(seed: int, n: int) -> Iterator[tuple[str, bytes]]:
    """``n`` (key, payload) pairs for the monitor and recorder."""
    from mavlink_bridge.telemetry.keys import SCHEMA

    rng = random.Random(seed)
    topics = ("mavlink/HEARTBEAT", "mavlink/LOCAL_POSITION_NED", "mavlink/ATTITUDE", "mavlink/STATUSTEXT",
              "companion/tracking", "companion/gains", "companion/observer", "companion/status", "truth/state")
    for _ in range(n):
        if rng.random() < 0.15:
            key = rng.choice(("uav/[red]x[/red]/mavlink/HEARTBEAT", "uav/1", "x/1/mavlink/A", "uav/1/../../etc",
                              f"uav/{rng.randrange(10**6)}/mavlink/HEARTBEAT", "", "uav/1/" + "a/" * 40))
        else:
            key = f"uav/{rng.randrange(1, 4)}/{rng.choice(topics)}"
        roll = rng.random()
        if roll < 0.2:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(200)))
        elif roll < 0.25:
            data = b"[" * rng.randrange(1, 200_000)
        else:
            record = _json_value(rng)
            if isinstance(record, dict) and rng.random() < 0.7:
                record = {"schema": SCHEMA, "t_s": 1.0, **record}
            data = json.dumps(record, allow_nan=True).encode()
        yield key, data


def fuzz_monitor(seed: int, n: int) -> FuzzReport:
    """Random payloads into the monitor's state, its screen and the MCAP recorder (module docstring)."""
    from rich.console import Console

    from mavlink_bridge.telemetry.monitor import MonitorState, render
    from mavlink_bridge.telemetry.recorder import McapRecorder

    state = MonitorState()
    console = Console(record=True, width=160, file=open("/dev/null", "w"))  # noqa: SIM115 - closed below
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        rec = McapRecorder(Path(tmp) / "fuzz.mcap")
        kept = 0
        for k, (key, data) in enumerate(payloads(seed, n)):
            before = state.bad_payloads + state.foreign_keys
            state.ingest(key, data, float(k) * 0.01)
            if state.bad_payloads + state.foreign_keys == before:
                kept += 1
            rec.add(key, data, k)
            if k % 500 == 0:
                console.print(render(state, float(k) * 0.01))
        console.print(render(state, n * 0.01))
        rec.close()
    console.file.close()
    wall = time.perf_counter() - t0
    assert kept + state.bad_payloads + state.foreign_keys == n, "a sample was neither kept nor counted"
    assert len(state.keys) <= 500
    return FuzzReport("monitor + recorder", n, state.bad_payloads + state.foreign_keys, 0, wall,
                      f"held: {kept} kept, {state.bad_payloads} bad payloads, {state.foreign_keys} foreign keys, "
                      f"{state.bad_fields} bad fields; recorder {rec.malformed} malformed, {rec.foreign_keys} "
                      "foreign")


TARGETS = ("sitl", "companion", "companion-spoof", "monitor")


def run_target(name: str, seed: int, n: int) -> FuzzReport:
    if name == "sitl":
        return fuzz_sitl(seed, n)
    if name == "companion":
        return fuzz_companion(seed, n)
    if name == "companion-spoof":
        return fuzz_companion(seed, n, spoof=True)
    if name == "monitor":
        return fuzz_monitor(seed, n)
    raise ValueError(name)

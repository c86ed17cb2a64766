"""The fuzz suite at test size: bounded, seeded, in process (no sockets), each property asserted by the
harness (tests/fuzz/harness.py). `make fuzz` runs the same targets at 10⁵ inputs each."""
from __future__ import annotations

import copy
import math
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.harness import fuzz_companion, fuzz_monitor, fuzz_sitl


@pytest.mark.parametrize("seed", [1, 2])
def test_frames_into_the_sitl(seed):
    r = fuzz_sitl(seed, 3000)
    assert r.rejected >= r.expected_invalid > 0


@pytest.mark.slow  # a whole mission (in process), like the other flights
def test_frames_from_foreign_systems_never_change_the_companions_flight():
    r = fuzz_companion(3, 1500)  # the harness asserts exit 0, finite setpoints and every frame counted
    assert r.inputs == 1500 and "exit 0" in r.outcome


@pytest.mark.slow
def test_frames_claiming_the_vehicles_id_never_crash_the_companion():
    r = fuzz_companion(4, 1500, spoof=True)  # a documented exit code, finite setpoints, rejects counted
    assert r.inputs > 100 and r.rejected >= r.expected_invalid


def test_payloads_into_the_monitor_and_the_recorder():
    r = fuzz_monitor(5, 3000)
    assert r.rejected > 1000  # most random payloads are not ours, and were counted


# -- generated bad configs, for every schema ------------------------------------------------------------

def _schemas() -> list[tuple[str, type]]:
    from companion.config import CompanionConfig
    from companion.guidance.mission import MissionConfig
    from companion.guidance.trajectory import TrajectoryConfig
    from sitl.autopilot.modes import AutopilotConfig
    from sitl.physics.airframe import VehicleConfig
    from sitl.scenario import ScenarioConfig
    from sitl.simulation import TransportConfig
    from sitl.zoo import ZooVehicle

    return [("companion", CompanionConfig), ("vehicle", VehicleConfig), ("scenario", ScenarioConfig),
            ("trajectory", TrajectoryConfig), ("mission", MissionConfig), ("autopilot", AutopilotConfig),
            ("transport", TransportConfig), ("zoo", ZooVehicle)]


SCHEMAS = _schemas()
JUNK = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
                 st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
                 st.dictionaries(st.text(max_size=5), st.integers(), max_size=3))


def _paths(table: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(table, dict):
        for k, v in table.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(table, list):
        for i, v in enumerate(table):
            out += _paths(v, prefix + (i,))
    return out


def _valid_table(cls: type) -> dict:
    from companion.campaign.spec import config_table
    from mavlink_bridge.common.schema import build

    if cls.__name__ == "MissionConfig":
        from companion.config import load_mission
        from mavlink_bridge.common.configfile import builtin_config

        return config_table(load_mission(builtin_config("missions/helix.toml")))
    return config_table(build(cls, {}))


@pytest.mark.parametrize("name, cls", SCHEMAS, ids=[n for n, _ in SCHEMAS])
@settings(max_examples=80, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_generated_bad_configs_get_a_config_error_naming_a_key(name, cls, data):
    from mavlink_bridge.common.schema import ConfigError, build

    table = _valid_table(cls)
    paths = _paths(table)
    for _ in range(data.draw(st.integers(1, 4))):
        mutated = copy.deepcopy(table)
        if paths and data.draw(st.booleans()):
            path = data.draw(st.sampled_from(paths))
            node = mutated
            for p in path[:-1]:
                node = node[p]
            node[path[-1]] = data.draw(JUNK)
        else:  # an unknown key at the top
            mutated[data.draw(st.text(min_size=1, max_size=8))] = data.draw(JUNK)
        try:
            obj = build(cls, mutated)
        except ConfigError as exc:  # names the key (a real one of the table) and says why
            assert exc.reason and exc.key, exc
            assert any(exc.key == k or exc.key.startswith((f"{k}.", f"{k}[")) for k in mutated), exc
            continue
        # accepted: then every number in it is finite (the schema refuses NaN and inf everywhere)
        from companion.campaign.spec import config_table

        built = config_table(obj)
        for path in _paths(built):
            node = built
            for p in path:
                node = node[p]
            assert not (isinstance(node, float) and not math.isfinite(node)), (name, path, node)


@settings(max_examples=100, derandomize=True, deadline=None)
@given(blob=st.binary(max_size=300))
def test_random_bytes_as_a_config_file_get_a_config_error(tmp_path_factory, blob):
    from companion.config import load_companion
    from mavlink_bridge.common.schema import ConfigError

    p = tmp_path_factory.mktemp("cfg") / "c.toml"
    p.write_bytes(blob)
    try:
        load_companion(p)
    except ConfigError as exc:
        assert str(p) in str(exc)

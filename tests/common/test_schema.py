"""The config schema: types, bounds, unknown keys, key paths, nested defaults, callable choices, overlays."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from companion.config import CompanionConfig, load_companion
from mavlink_bridge.common.configfile import builtin_config_dir, load, merge_tables
from mavlink_bridge.common.schema import ConfigError, build, param


@dataclasses.dataclass(frozen=True, slots=True)
class Inner:
    gain: float = param(1.0, gt=0.0, max=10.0, unit="1/s")
    axes: tuple[float, float] = param((0.0, 0.0))


@dataclasses.dataclass(frozen=True, slots=True)
class Outer:
    name: str = param("x", choices=lambda: ("x", "y"))
    count: int = param(1, min=0)
    flag: bool = param(False)
    inner: Inner = param(default_factory=Inner)

    def check(self) -> None:
        if self.count > 5 and self.flag:
            raise ConfigError("count", "must be <= 5 with flag set")


@pytest.mark.parametrize("table,key,reason", [
    ({"inner": {"gain": 0.0}}, "cfg.inner.gain", "must be > 0"),
    ({"inner": {"gain": 11.0}}, "cfg.inner.gain", "must be <= 10.0 1/s"),
    ({"inner": {"gain": float("nan")}}, "cfg.inner.gain", "finite"),
    ({"inner": {"axes": [1.0]}}, "cfg.inner.axes", "2 elements"),
    ({"count": 1.5}, "cfg.count", "integer"),
    ({"count": True}, "cfg.count", "integer"),
    ({"flag": 1}, "cfg.flag", "true or false"),
    ({"name": "z"}, "cfg.name", "one of x, y"),
    ({"bogus": 1}, "cfg.bogus", "unknown key"),
    ({"inner": 3}, "cfg.inner", "table"),
    ({"count": 6, "flag": True}, "cfg.count", "<= 5"),
])
def test_bad_values_are_refused_with_the_key_path_and_the_reason(table, key, reason):
    with pytest.raises(ConfigError) as err:
        build(Outer, table, prefix="cfg")
    assert err.value.key == key and reason in err.value.reason


def test_a_nested_table_inherits_the_defaults_of_its_field():
    o = build(Outer, {"inner": {"axes": [1.0, 2.0]}})
    assert o.inner == Inner(1.0, (1.0, 2.0)) and o.name == "x"


def test_merge_tables_merges_tables_and_replaces_everything_else():
    base = {"a": {"x": 1, "y": 2}, "list": [1, 2], "s": "base"}
    assert merge_tables(base, {"a": {"y": 3}, "list": [9]}) == {"a": {"x": 1, "y": 3}, "list": [9], "s": "base"}
    assert base["a"] == {"x": 1, "y": 2}  # the base is not modified


def test_default_toml_is_the_code_defaults_and_an_overlay_changes_only_what_it_lists(tmp_path: Path):
    default = load_companion(None)
    assert default == build(CompanionConfig, {})
    overlay = tmp_path / "o.toml"
    overlay.write_text("[controller.position_xy]\nomega_c_rad_s = 2.0\n")
    flight = load_companion(overlay)
    assert flight.controller.position_xy != default.controller.position_xy
    assert dataclasses.replace(flight, controller=dataclasses.replace(
        flight.controller, position_xy=default.controller.position_xy)) == default


def test_an_overlay_error_names_the_overlay_file_and_key(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller.position_xy]\nomega_o_rad_s = -1.0\n")
    with pytest.raises(ConfigError) as err:
        load_companion(bad)
    assert err.value.file == str(bad) and err.value.key == "controller.position_xy.omega_o_rad_s"


def test_the_bundled_configs_are_found_and_all_load():
    root = builtin_config_dir()
    files = sorted(root.rglob("*.toml"))
    assert len(files) >= 10 and (root / "companion" / "default.toml") in files
    for f in (root / "companion").glob("*.toml"):
        load_companion(f)
    from companion.offline.configs import load_scenario_with_reference, load_vehicle
    for f in (root / "vehicles").glob("*.toml"):
        load_vehicle(f)
    for f in (root / "scenarios").glob("*.toml"):
        load_scenario_with_reference(f)
    from companion.config import load_mission
    for f in (root / "missions").glob("*.toml"):
        load_mission(f)


def test_load_refuses_a_missing_file_a_directory_and_binary_garbage(tmp_path: Path):
    garbage = tmp_path / "g.toml"
    garbage.write_bytes(b"\x00\xff\xfe not toml")
    for path, reason in ((tmp_path / "nope.toml", "not found"), (tmp_path, "directory"), (garbage, "")):
        with pytest.raises(ConfigError) as err:
            load(CompanionConfig, path)
        assert reason in err.value.reason and err.value.file == str(path)

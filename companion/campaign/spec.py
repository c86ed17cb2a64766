"""Campaign specs: controllers × vehicles × scenarios × parameter sweeps × seeds, expanded into runs.

A spec is a TOML file (``configs/campaigns/*.toml`` has examples)::

    name = "wind"
    runners = ["offline"]                  # offline (the simulators) | mavlink (SITL + companion processes)
    controllers = ["pid", "ladrc", "bsnn"]
    vehicles = ["os4_plus", "zoo:iris_450"] # bundled vehicles/<name>.toml, zoo:<name>, or a path
    scenarios = ["step_wind"]              # bundled scenarios/<name>.toml, or a path
    seeds = { start = 1, count = 20 }      # or a list: [1, 2, 3]
    companion = "overlay.toml"             # optional: a companion overlay on default.toml
    mission = "hover"                      # mavlink runs: the mission flown (bundled name or a path)
    timeout_s = 300.0                      # per run

    [[sweep]]
    key = "vehicle.mass_kg"                # the truth: the companion keeps its belief
    values = [0.5, 0.65, 0.8]
    [[sweep]]
    key = "controller.position_xy.omega_o_rad_s"
    range = { start = 10.0, stop = 30.0, num = 3 }   # inclusive, evenly spaced

A sweep's key path starts with the config it changes: ``scenario.`` (the scenario file, e.g.
``scenario.disturbance.0.value``; an array element by its index), ``reference.`` (the scenario's
trajectory), ``vehicle.`` (the vehicle's truth; for a zoo vehicle also ``autopilot.`` and
``transport.``), or a table of the companion config (``controller.``, ``thrust_map.``, ...). Sweeps
combine as a Cartesian product. Every resolved config is validated by its schema before anything
runs, so a bad spec fails at once with the file, the key path and the reason.

A run's key is a hash of everything that determines it (runner, resolved configs, seed, mission), so
two spellings of the same run share a key and a rerun can skip what is done.

Pure: reads config files, no processes, no sockets.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config import DEFAULT_CONFIG, CompanionConfig
from companion.control.registry import controller_kinds
from companion.guidance.trajectory import TrajectoryConfig
from mavlink_bridge.common.configfile import builtin_config, builtin_config_dir, merge_tables, read_table
from mavlink_bridge.common.schema import ConfigError, build
from sitl.physics.airframe import VehicleConfig
from sitl.scenario import COMPANION_TABLES, ScenarioConfig
from sitl.zoo import ZooVehicle, zoo_path

__all__ = ["CampaignSpec", "Run", "load_spec", "RUNNERS", "MAX_RUNS", "config_table", "set_path"]

RUNNERS = ("offline", "mavlink")
MAX_RUNS = 1_000_000
"""A campaign larger than this is refused (a typo in a range, not a plan)."""
MAX_SWEEP_VALUES = 10_000
SPEC_KEYS = ("name", "description", "runners", "controllers", "vehicles", "scenarios", "seeds", "companion",
             "mission", "timeout_s", "sweep", "identify")
COMPANION_ROOTS = tuple(f.name for f in dataclasses.fields(CompanionConfig))
ZOO_ROOTS = ("vehicle", "autopilot", "transport")


def config_table(obj: Any) -> dict[str, Any]:
    """A built config as the plain table that rebuilds it (JSON types: tuples become lists, no None)."""
    def strip(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if v is not None}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x
    return strip(json.loads(json.dumps(dataclasses.asdict(obj))))


def schema_names(cls: type | None, path: Sequence[str]) -> set[str]:
    """The field names of the config table at ``path`` inside the config dataclass ``cls`` (through nested
    config tables; empty when ``path`` names none). They include the unset ones (``None``), which a resolved
    table leaves out (:func:`config_table`), so a sweep may still set them."""
    for part in path:
        if cls is None or not dataclasses.is_dataclass(cls):
            return set()
        inner = typing.get_type_hints(cls).get(part)
        cls = inner if isinstance(inner, type) else None
    return {f.name for f in dataclasses.fields(cls)} if cls is not None and dataclasses.is_dataclass(cls) else set()


def set_path(table: dict[str, Any], path: list[str], value: Any, shown: str,
             schema: type | None = None) -> None:
    """Set ``table[path[0]][path[1]]…`` to ``value`` in place; a path the table lacks is an unknown key
    (the table is a resolved config, so it has every key its schema knows), unless ``schema`` (the table's
    config class) has it as an unset field (:func:`schema_names`: a resolved table leaves ``None`` out).
    Array elements by index."""
    node: Any = table
    for i, part in enumerate(path):
        last = i == len(path) - 1
        where = ".".join(path[:i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(shown, f"{where}: no element {part} (the array has {len(node)})")
            if last:
                node[int(part)] = value
            node = node[int(part)]
        elif isinstance(node, dict):
            if part not in node and last and part in schema_names(schema, path[:i]):
                node[part] = value  # an unset optional key: the schema's build checks the value
                return
            if part not in node:
                known = ", ".join(sorted(set(node) | schema_names(schema, path[:i])))
                raise ConfigError(shown, f"unknown key {where!r} (known there: {known})")
            if last:
                if isinstance(node[part], (dict, list)) and not isinstance(value, type(node[part])):
                    raise ConfigError(shown, f"{where} is a table or an array: sweep one of its keys")
                node[part] = value
            node = node[part]
        else:
            raise ConfigError(shown, f"{'.'.join(path[:i])} is a value, it has no key {part!r}")


@dataclass(frozen=True)
class Run:
    """One run of a campaign: what it flies, fully resolved, and its stable key.

    ``tables`` holds the resolved configs as plain tables: ``companion``, ``scenario``, ``reference``,
    and ``vehicle`` (a vehicle truth file) or ``zoo`` with ``zoo_nominal`` (the zoo vehicle as its
    spec says: what the companion believes; ``zoo`` is the swept truth).
    """

    key: str
    runner: str
    controller: str
    vehicle: str
    scenario: str
    seed: int
    sweep: tuple[tuple[str, Any], ...]
    tables: dict[str, Any]
    mission: str
    timeout_s: float

    @property
    def is_zoo(self) -> bool:
        return "zoo" in self.tables


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign spec (module docstring); :meth:`runs` expands it."""

    path: str
    name: str
    description: str
    runners: tuple[str, ...]
    controllers: tuple[str, ...]
    vehicles: tuple[str, ...]
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    companion: str | None
    mission: str
    timeout_s: float
    sweeps: tuple[tuple[str, tuple[Any, ...]], ...]
    identify: bool = False

    @property
    def sweep_keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.sweeps)

    @property
    def size(self) -> int:
        n = len(self.runners) * len(self.controllers) * len(self.vehicles) * len(self.scenarios) * len(self.seeds)
        for _, values in self.sweeps:
            n *= len(values)
        return n

    def runs(self) -> list[Run]:
        """Every run, resolved and validated (a bad combination raises :class:`ConfigError` naming the
        spec file, the sweep and the reason). Runs that resolve to the same key appear once."""
        err = _Errors(self.path)
        base_companion = _companion_table(self.companion, err, self.path)
        vehicles = {v: _vehicle_tables(v, err) for v in self.vehicles}
        scenarios = {s: _scenario_tables(s, err) for s in self.scenarios}
        mission = _mission_path(self.mission, err) if "mavlink" in self.runners else self.mission
        out: dict[str, Run] = {}
        combos = list(itertools.product(*(values for _, values in self.sweeps)))
        for runner, ctl, veh, scen, combo in itertools.product(self.runners, self.controllers, self.vehicles,
                                                              self.scenarios, combos):
            sweep = tuple(zip(self.sweep_keys, combo))
            tables = {"companion": copy.deepcopy(base_companion), **copy.deepcopy(vehicles[veh]),
                      **copy.deepcopy(scenarios[scen])}
            tables["companion"]["controller"]["kind"] = ctl
            for i, (key, value) in enumerate(sweep):
                _apply(tables, key, value, i, err)
            resolved = _validated(tables, sweep, err)
            for seed in self.seeds:
                t = copy.deepcopy(resolved)
                t["scenario"]["seed"] = seed
                if self.identify:  # part of the key: the companion flies what its identification hover found
                    t["identify"] = True
                key = run_key(runner, t, mission if runner == "mavlink" else "")
                out.setdefault(key, Run(key, runner, ctl, veh, scen, seed, sweep, t,
                                        mission if runner == "mavlink" else "", self.timeout_s))
        return list(out.values())


def run_key(runner: str, tables: dict[str, Any], mission: str) -> str:
    """A stable 16-hex-digit key: the SHA-256 of the canonical JSON of what determines a run."""
    blob = json.dumps({"runner": runner, "tables": tables, "mission": mission}, sort_keys=True,
                      separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class _Errors:
    def __init__(self, file: str) -> None:
        self.file = file

    def __call__(self, key: str, reason: str) -> ConfigError:
        return ConfigError(key, reason, self.file)


def _resolve_file(name: str, folder: str, err: _Errors, key: str, spec_dir: Path) -> Path:
    p = Path(name)
    if p.suffix == ".toml":
        p = p if p.is_absolute() else spec_dir / p
        if not p.is_file():
            raise err(key, f"no file {str(p)!r}")
        return p
    bundled = builtin_config(f"{folder}/{name}.toml")
    if not bundled.is_file():
        names = ", ".join(sorted(q.stem for q in (builtin_config_dir() / folder).glob("*.toml")))
        raise err(key, f"no bundled {folder[:-1]} {name!r} (bundled: {names}; or give a .toml path)")
    return bundled


def _companion_table(overlay: str | None, err: _Errors, spec_path: str) -> dict[str, Any]:
    base_path = builtin_config(DEFAULT_CONFIG)
    table = read_table(base_path)
    file = str(base_path)
    if overlay is not None:
        p = Path(overlay) if Path(overlay).is_absolute() else Path(spec_path).parent / overlay
        table = merge_tables(table, read_table(p))
        file = str(p)
    try:
        return config_table(build(CompanionConfig, table))
    except ConfigError as exc:
        raise exc.within(file=file) from None


def _vehicle_tables(name: str, err: _Errors) -> dict[str, Any]:
    if name.startswith("zoo:"):
        try:
            p = zoo_path(name[4:])
        except ConfigError as exc:
            raise err("vehicles", exc.reason) from None
    else:
        p = _resolve_file(name, "vehicles", err, "vehicles", Path(err.file).parent)
    try:
        if name.startswith("zoo:"):
            zoo = config_table(build(ZooVehicle, read_table(p)))
            return {"zoo": zoo, "zoo_nominal": copy.deepcopy(zoo)}
        return {"vehicle": config_table(build(VehicleConfig, read_table(p)))}
    except ConfigError as exc:
        raise exc.within(file=str(p)) from None


def _scenario_tables(name: str, err: _Errors) -> dict[str, Any]:
    p = _resolve_file(name, "scenarios", err, "scenarios", Path(err.file).parent)
    table = read_table(p)
    companion = {k: table.pop(k) for k in COMPANION_TABLES if k in table}
    try:
        scenario = config_table(build(ScenarioConfig, table))
        reference = config_table(build(TrajectoryConfig, companion.get("reference", {}), prefix="reference"))
    except ConfigError as exc:
        raise exc.within(file=str(p)) from None
    return {"scenario": scenario, "reference": reference}


def _mission_path(name: str, err: _Errors) -> str:
    return str(_resolve_file(name, "missions", err, "mission", Path(err.file).parent))


def _apply(tables: dict[str, Any], key: str, value: Any, i: int, err: _Errors) -> None:
    shown = f"sweep[{i}].key"
    path = key.split(".")
    root = path[0]
    schema: type
    if root in ("scenario", "reference"):
        if path[1:] == ["seed"]:
            raise err(shown, "the seed is swept by `seeds`, not by a sweep")
        target, rest = tables[root], path[1:]
        schema = ScenarioConfig if root == "scenario" else TrajectoryConfig
    elif root in ZOO_ROOTS and "zoo" in tables:
        target, rest, schema = tables["zoo"], path, ZooVehicle
    elif root == "vehicle":
        target, rest, schema = tables["vehicle"], path[1:], VehicleConfig
    elif root in ZOO_ROOTS:
        raise err(shown, f"{key!r}: {root}.* exists only for zoo vehicles (zoo:<name>)")
    elif root in COMPANION_ROOTS:
        if path[:2] == ["controller", "kind"]:
            raise err(shown, "the controller is swept by `controllers`, not by a sweep")
        target, rest, schema = tables["companion"], path, CompanionConfig
    else:
        roots = ", ".join(("scenario", "reference", *ZOO_ROOTS, *COMPANION_ROOTS))
        raise err(shown, f"unknown key path {key!r}: it must start with one of {roots}")
    if not rest:
        raise err(shown, f"{key!r} names a whole config: sweep one of its keys")
    try:
        set_path(target, rest, value, shown, schema)
    except ConfigError as exc:
        raise err(shown, f"{key!r}: {exc.reason}") from None


def _validated(tables: dict[str, Any], sweep: tuple[tuple[str, Any], ...], err: _Errors) -> dict[str, Any]:
    """Build every table with its schema (range and type checks); the resolved tables back."""
    where = ", ".join(f"{k} = {v!r}" for k, v in sweep) or "the base configs"
    schemas: list[tuple[str, type, str]] = [("companion", CompanionConfig, ""),
                                            ("scenario", ScenarioConfig, "scenario"),
                                            ("reference", TrajectoryConfig, "reference")]
    schemas.append(("zoo", ZooVehicle, "") if "zoo" in tables else ("vehicle", VehicleConfig, "vehicle"))
    out = dict(tables)
    for name, cls, prefix in schemas:
        try:
            out[name] = config_table(build(cls, tables[name], prefix=prefix))
        except ConfigError as exc:
            raise err("sweep", f"with {where}: {exc.key}: {exc.reason}") from None
    return out


def _str_list(table: dict[str, Any], key: str, err: _Errors, choices: tuple[str, ...] | None = None,
              default: tuple[str, ...] | None = None) -> tuple[str, ...]:
    if key not in table:
        if default is None:
            raise err(key, "is required (a non-empty array of strings)")
        return default
    v = table[key]
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
        raise err(key, f"must be a non-empty array of strings, got {v!r}")
    if len(set(v)) != len(v):
        raise err(key, f"lists an entry twice: {v!r}")
    for x in v:
        if choices is not None and x not in choices:
            raise err(key, f"{x!r} is not one of {', '.join(choices)}")
    return tuple(v)


def _seeds(table: dict[str, Any], err: _Errors) -> tuple[int, ...]:
    v = table.get("seeds", [1])
    if isinstance(v, dict):
        unknown = set(v) - {"start", "count"}
        if unknown:
            raise err("seeds", f"unknown key {sorted(unknown)[0]!r} (known keys: count, start)")
        start, count = v.get("start", 1), v.get("count")
        if not isinstance(start, int) or isinstance(start, bool) or start < 0:
            raise err("seeds.start", f"must be an integer >= 0, got {start!r}")
        if not isinstance(count, int) or isinstance(count, bool) or not 1 <= count <= MAX_RUNS:
            raise err("seeds.count", f"must be an integer in [1, {MAX_RUNS}], got {count!r}")
        return tuple(range(start, start + count))
    if not isinstance(v, list) or not v:
        raise err("seeds", f"must be a non-empty array of integers or {{start, count}}, got {v!r}")
    for i, s in enumerate(v):
        if not isinstance(s, int) or isinstance(s, bool) or s < 0:
            raise err(f"seeds[{i}]", f"must be an integer >= 0, got {s!r}")
    if len(set(v)) != len(v):
        raise err("seeds", "lists a seed twice")
    return tuple(v)


def _sweep_values(entry: dict[str, Any], i: int, err: _Errors) -> tuple[Any, ...]:
    has_values, has_range = "values" in entry, "range" in entry
    if has_values == has_range:
        raise err(f"sweep[{i}]", "needs exactly one of `values` (an array) or `range` ({start, stop, num})")
    if has_values:
        v = entry["values"]
        if not isinstance(v, list):
            raise err(f"sweep[{i}].values", f"must be an array, got {type(v).__name__}")
        if not v:
            raise err(f"sweep[{i}].values", "is empty: a sweep needs at least one value")
        if len(v) > MAX_SWEEP_VALUES:
            raise err(f"sweep[{i}].values", f"has {len(v)} values (at most {MAX_SWEEP_VALUES})")
        for j, x in enumerate(v):
            if isinstance(x, float) and not math.isfinite(x):
                raise err(f"sweep[{i}].values[{j}]", f"must be finite, got {x!r}")
        return tuple(v)
    r = entry["range"]
    if not isinstance(r, dict) or set(r) - {"start", "stop", "num"} or not {"start", "stop", "num"} <= set(r):
        raise err(f"sweep[{i}].range", f"must be a table {{start, stop, num}}, got {r!r}")
    start, stop, num = r["start"], r["stop"], r["num"]
    for name, x in (("start", start), ("stop", stop)):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise err(f"sweep[{i}].range.{name}", f"must be a finite number, got {x!r}")
    if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_SWEEP_VALUES:
        raise err(f"sweep[{i}].range.num", f"must be an integer in [1, {MAX_SWEEP_VALUES}], got {num!r}")
    if num == 1:
        return (float(start),)
    return tuple(float(start + (stop - start) * k / (num - 1)) for k in range(num))


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec (module docstring). Expanding it (:meth:`CampaignSpec.runs`)
    validates every resolved config."""
    table = read_table(path)
    err = _Errors(str(path))
    for k in table:
        if k not in SPEC_KEYS:
            raise err(k, f"unknown key (known keys: {', '.join(sorted(SPEC_KEYS))})")
    name = table.get("name", Path(path).stem)
    if not isinstance(name, str) or not name:
        raise err("name", f"must be a non-empty string, got {name!r}")
    description = table.get("description", "")
    if not isinstance(description, str):
        raise err("description", "must be a string")
    companion = table.get("companion")
    if companion is not None and not isinstance(companion, str):
        raise err("companion", f"must be the path of a companion overlay, got {companion!r}")
    mission = table.get("mission", "hover")
    if not isinstance(mission, str):
        raise err("mission", f"must be a mission name or path, got {mission!r}")
    timeout = table.get("timeout_s", 600.0)
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not 0.0 < timeout <= 3600.0:
        raise err("timeout_s", f"must be a number in (0, 3600] s, got {timeout!r}")
    identify = table.get("identify", False)
    if not isinstance(identify, bool):
        raise err("identify", f"must be true or false, got {identify!r}")
    sweeps_raw = table.get("sweep", [])
    if not isinstance(sweeps_raw, list) or not all(isinstance(s, dict) for s in sweeps_raw):
        raise err("sweep", "must be an array of tables ([[sweep]])")
    sweeps: list[tuple[str, tuple[Any, ...]]] = []
    for i, entry in enumerate(sweeps_raw):
        unknown = set(entry) - {"key", "values", "range"}
        if unknown:
            raise err(f"sweep[{i}]", f"unknown key {sorted(unknown)[0]!r} (known keys: key, range, values)")
        key = entry.get("key")
        if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
            raise err(f"sweep[{i}].key", f"must be a dotted key path, got {key!r}")
        if key in (k for k, _ in sweeps):
            raise err(f"sweep[{i}].key", f"{key!r} is swept twice")
        sweeps.append((key, _sweep_values(entry, i, err)))
    spec = CampaignSpec(
        path=str(path), name=name, description=description,
        runners=_str_list(table, "runners", err, RUNNERS, default=("offline",)),
        controllers=_str_list(table, "controllers", err, controller_kinds()),
        vehicles=_str_list(table, "vehicles", err, default=("os4_plus",)),
        scenarios=_str_list(table, "scenarios", err),
        seeds=_seeds(table, err), companion=companion, mission=mission, timeout_s=float(timeout),
        sweeps=tuple(sweeps), identify=identify)
    if identify and "offline" in spec.runners and not all(v.startswith("zoo:") for v in spec.vehicles):
        # offline, a zoo vehicle's calm hover (split.identify_vehicle); over MAVLink, fly --identify: any vehicle
        raise err("identify", "offline, the identification hover is for zoo vehicles (every vehicle zoo:<name>); "
                  "MAVLink runs fly it in the flight (fly --identify) on any vehicle")
    if spec.size > MAX_RUNS:
        raise err("", f"expands to {spec.size} runs (at most {MAX_RUNS})")
    return spec

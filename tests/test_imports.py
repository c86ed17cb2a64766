"""Import boundaries (STYLE.md, DESIGN.md): the layers and every arrow between them, found by AST.

Each layer is a package (or module) prefix; a first-party import is allowed only along an arrow of
:data:`ALLOWED`. Third-party rules: only ``mavlink_bridge.mavlink`` imports pymavlink, only
``mavlink_bridge.telemetry`` imports zenoh, the pure cores import no I/O, and nobody imports a CLI.
"""
from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("companion", "sitl", "mavlink_bridge")

# layer → the first-party layers it may import (itself always allowed). Longest prefix wins.
ALLOWED: dict[str, set[str]] = {
    "mavlink_bridge.common": set(),
    "mavlink_bridge.mavlink": {"mavlink_bridge.common"},
    "mavlink_bridge.telemetry": {"mavlink_bridge.common", "mavlink_bridge.mavlink"},
    "mavlink_bridge.plots": {"mavlink_bridge.common"},
    "mavlink_bridge": {"mavlink_bridge"},  # its CLI and benchmark: the whole bridge
    "companion.control": {"mavlink_bridge.common"},
    "companion.guidance": {"companion.control", "mavlink_bridge.common"},
    "companion.flight": {"companion.control", "companion.guidance", "companion.config", "mavlink_bridge.common",
                         "mavlink_bridge.mavlink", "mavlink_bridge.telemetry"},
    "companion.config": {"companion.control", "companion.guidance", "companion.flight.offboard",
                         "companion.flight.safety", "mavlink_bridge.common", "mavlink_bridge.telemetry.publisher"},
    "companion.offline": {"companion", "sitl", "mavlink_bridge"},  # with campaign, the parts that may import sitl
    "companion.campaign": {"companion", "sitl", "mavlink_bridge"},  # many offline runs and SITL flights
    "companion": {"companion", "mavlink_bridge"},  # the CLI
    "sitl.physics": {"mavlink_bridge.common"},
    "sitl.autopilot": {"sitl.physics", "mavlink_bridge.common", "mavlink_bridge.mavlink.modes"},
    "sitl.simulation": {"sitl.physics", "sitl.autopilot", "sitl.scenario", "mavlink_bridge.common"},
    "sitl.scenario": {"sitl.physics", "mavlink_bridge.common"},
    "sitl": {"sitl", "mavlink_bridge"},  # the MAVLink shell, CLI, benchmark
}
PURE = ["companion.control", "companion.guidance", "companion.flight.offboard", "companion.flight.safety",
        "sitl.physics", "sitl.autopilot",
        "sitl.simulation", "mavlink_bridge.common", "mavlink_bridge.mavlink.modes", "mavlink_bridge.mavlink.connection"]
IO_MODULES = {"socket", "threading", "asyncio", "select", "selectors", "subprocess", "multiprocessing", "zenoh",
              "pymavlink", "logging", "argparse", "time", "os", "pathlib", "tomllib", "signal"}
PURE_EXCEPTIONS = {"mavlink_bridge.common.configfile": {"pathlib", "tomllib"}}  # the one config reader


def _module(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _files():
    for pkg in PACKAGES:
        yield from sorted((REPO / pkg).rglob("*.py"))


@functools.cache
def _tree(path: Path) -> ast.Module:
    """The parse of ``path``, once per session (six tests walk every file)."""
    return ast.parse(path.read_text(), str(path))


@functools.cache
def _imports(path: Path) -> tuple[str, ...]:
    tree = _tree(path)
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import (the layers are checked on absolute names)"
            base = node.module or ""
            subs = [f"{base}.{a.name}" for a in node.names if _is_module(f"{base}.{a.name}")]
            out += subs or [base]  # `from pkg import module` imports the module, not the package
    return tuple(out)


def _is_module(name: str) -> bool:
    p = REPO / Path(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _layer(module: str) -> str:
    return max((p for p in ALLOWED if _within(module, p)), key=len)


def _first_party(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def test_every_module_has_a_layer():
    for f in _files():
        assert _layer(_module(f)), f


def test_first_party_imports_follow_the_arrows():
    bad = []
    for f in _files():
        mod = _module(f)
        layer = _layer(mod)
        allowed = ALLOWED[layer] | {layer}
        for name in _imports(f):
            if _first_party(name) and not any(_within(name, a) for a in allowed):
                bad.append(f"{mod} (layer {layer}) imports {name}")
    assert not bad, "\n".join(bad)


def test_pure_cores_import_no_io():
    for f in _files():
        mod = _module(f)
        if not any(_within(mod, p) for p in PURE):
            continue
        allowed_io = PURE_EXCEPTIONS.get(mod, set())
        found = {n.split(".")[0] for n in _imports(f)} & IO_MODULES - allowed_io
        assert not found, f"{mod} imports {found}"


def test_only_the_mavlink_layer_imports_pymavlink_and_only_telemetry_imports_zenoh():
    for f in _files():
        mod = _module(f)
        tops = {n.split(".")[0] for n in _imports(f)}
        if "pymavlink" in tops:
            assert _within(mod, "mavlink_bridge.mavlink"), f"{mod} imports pymavlink"
        if "zenoh" in tops:
            assert _within(mod, "mavlink_bridge.telemetry"), f"{mod} imports zenoh"


def test_only_campaigns_import_dask_and_pyarrow():
    for f in _files():
        mod = _module(f)
        tops = {n.split(".")[0] for n in _imports(f)}
        if tops & {"dask", "distributed", "pyarrow"}:
            assert _within(mod, "companion.campaign"), f"{mod} imports {tops & {'dask', 'distributed', 'pyarrow'}}"


def test_nobody_imports_a_cli_or_reads_argv():
    for f in _files():
        names = _imports(f)
        assert not any(n.endswith(".cli") for n in names), f"{f} imports a CLI"
        if f.name not in ("cli.py", "__main__.py"):
            assert "sys.argv" not in f.read_text(), f"{f} reads argv"


def test_pure_cores_pull_in_no_io_at_runtime():
    # numba (the plant's compiler) is imported first and its own modules left out: its import brings in
    # subprocess (select, selectors) for its toolchain; what is checked is what the cores add
    code = ("import sys, numba; before = set(sys.modules);"
            " import companion.control, companion.guidance.trajectory, companion.guidance.mission,"
            " companion.flight.offboard, sitl.physics.plant, sitl.physics.mixer, sitl.physics.disturbance,"
            " sitl.physics.stepping, sitl.simulation;"
            "print(' '.join(sorted({m.split('.')[0] for m in set(sys.modules) - before})))")
    mods = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                              cwd=REPO).stdout.split())
    assert {"companion", "sitl"} <= mods  # the cores themselves were imported after the snapshot
    assert not mods & {"socket", "zenoh", "pymavlink", "asyncio", "select", "selectors"}, mods & IO_MODULES


def test_the_flight_path_does_not_load_the_vehicle_truth():
    code = ("import sys, companion.flight.shell, companion.config;"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith(('sitl', 'companion.offline')))))")
    mods = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          cwd=REPO).stdout.split()
    assert mods == [], mods


def _file_io(path: Path) -> list[str]:
    """Calls that open or read files: builtin open(), <path>.open(), read_text/read_bytes, tomllib."""
    found = []
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id == "open":
                found.append("open()")
            elif isinstance(f, ast.Attribute) and f.attr in ("read_text", "read_bytes"):
                found.append(f.attr)
            elif isinstance(f, ast.Attribute) and f.attr == "open" and not (
                    isinstance(f.value, ast.Name) and f.value.id in ("zenoh", "os")):  # a session, a serial device
                found.append(".open()")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            found += [n for n in names if n == "tomllib"]
    return found


def test_only_config_loaders_read_files():
    # configfile.py reads configs; the others write records (reports, the tlog, benchmark tables, MCAP;
    # the flight benchmark and the campaign runner read back their flights' metrics.json; tlog/recorder read
    # recordings back; signing reads its key file and its persisted timestamps)
    allowed = {"configfile.py", "report.py", "cli.py", "bench.py", "bench_flight.py", "tlog.py", "recorder.py",
               "runner.py", "signing.py"}
    for f in _files():
        if f.name not in allowed:
            assert not _file_io(f), f"{f.relative_to(REPO)}: {_file_io(f)}"

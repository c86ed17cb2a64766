"""Import boundaries (STYLE.md): pure cores import no I/O; imports go one way."""
import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
IO_MODULES = {"socket", "threading", "asyncio", "select", "selectors", "subprocess", "multiprocessing",
              "zenoh", "pymavlink", "logging", "argparse"}
PURE = [REPO / "companion" / "control", REPO / "sitl" / "plant.py", REPO / "sitl" / "mixer.py",
        REPO / "sitl" / "disturbance.py", REPO / "sitl" / "vehicle.py", REPO / "companion" / "trajectory.py",
        REPO / "mavlink_bridge" / "frames.py", REPO / "mavlink_bridge" / "schema.py"]


def _files(paths):
    for p in paths:
        yield from (sorted(p.rglob("*.py")) if p.is_dir() else [p])


def _imports(path: Path):
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


def test_pure_cores_import_no_io():
    for f in _files(PURE):
        bad = {m for m in _imports(f) if m.split(".")[0] in IO_MODULES | {"time", "os", "pathlib", "tomllib"}}
        assert not bad, f"{f.relative_to(REPO)} imports {bad}"


def test_pure_cores_pull_in_no_io_at_runtime():
    code = ("import sys, companion.control, companion.guidance.trajectory, sitl.physics.plant, sitl.physics.mixer, sitl.physics.disturbance;"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))")
    mods = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                              cwd=REPO).stdout.split())
    assert not mods & {"socket", "zenoh", "pymavlink", "asyncio", "select", "selectors"}, mods & IO_MODULES


def test_imports_go_one_way():
    for f in _files([REPO / "sitl"]):
        assert not any(m.split(".")[0] == "companion" for m in _imports(f)), f"{f} imports companion"
    for f in _files([REPO / "companion", REPO / "sitl", REPO / "mavlink_bridge"]):
        mods = list(_imports(f))
        assert not any(m.endswith(".cli") or m == "cli" for m in mods), f"{f} imports a CLI"
        if f.parts[-2] != "mavlink_bridge" and "mavlink_bridge" not in f.parts:
            assert not any(m.split(".")[0] == "pymavlink" for m in mods), f"{f} imports pymavlink"
        if f.name not in ("cli.py", "__main__.py"):
            src = f.read_text()
            assert "sys.argv" not in src, f"{f} reads argv"


def _file_io(path: Path) -> list[str]:
    """Calls that open or read files: builtin open(), <path>.open(), read_text/read_bytes, tomllib."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id == "open":
                found.append("open()")
            elif isinstance(f, ast.Attribute) and f.attr in ("read_text", "read_bytes"):
                found.append(f.attr)
            elif isinstance(f, ast.Attribute) and f.attr == "open" and not (
                    isinstance(f.value, ast.Name) and f.value.id == "zenoh"):
                found.append(".open()")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            found += [n for n in names if n == "tomllib"]
    return found


def test_only_config_loaders_read_files():
    # configfile.py reads configs; the others write records (reports, the tlog, benchmark tables, MCAP;
    # the flight benchmark reads back its flights' metrics.json; tlog/recorder read recordings back)
    allowed = {"configfile.py", "report.py", "cli.py", "bench.py", "bench_flight.py", "tlog.py", "recorder.py"}
    for f in _files([REPO / "companion", REPO / "sitl", REPO / "mavlink_bridge"]):
        if f.name not in allowed:
            assert not _file_io(f), f"{f.relative_to(REPO)}: {_file_io(f)}"

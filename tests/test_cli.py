"""The ``companion`` command: a good run writes a report; bad input names file, key and reason, exit 2."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


@pytest.mark.slow  # an offline flight of 2 simulated seconds with its plots
def test_sim_writes_a_report(tmp_path):
    out = tmp_path / "rep"
    r = run("sim", "--scenario", "configs/scenarios/step_wind.toml", "--controller", "ladrc",
            "--duration", "2", "--report", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "ladrc" and m["scenario"] == "step_wind" and m["duration_s"] == 2.0
    assert (out / "position.png").exists() and "RMSE" in r.stdout


def _bad(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


CASES = [
    ("unknown key", "companion", "[controller]\nkind = \"bsnn\"\nlearning_rate = 2.0\n",
     "controller.learning_rate", "unknown key"),
    ("wrong type", "companion", "[controller.bsnn]\norder = \"three\"\n", "controller.bsnn.order",
     "must be an integer"),
    ("out of range", "companion", "[controller.bsnn]\nlearning_rate_per_s = -1.0\n",
     "controller.bsnn.learning_rate_per_s", "must be >= 0"),
    ("not hurwitz", "companion", "[controller.bsnn]\nkp_bounds = [0.3, 1.2]\nkd_bounds = [0.3, 1.2]\n"
     "ki_bounds = [0.5, 4.0]\n", "controller.position_xy", "Hurwitz"),
    ("bad choice", "companion", "[controller]\nkind = \"mpc\"\n", "controller.kind", "must be one of"),
    ("vehicle range", "vehicle", "mass_kg = 0.0\n", "mass_kg", "must be > 0"),
    ("scenario entry", "scenario", "[[disturbance]]\nkind = \"gust\"\naxis = \"up\"\n", "disturbance[0].axis",
     "must be one of"),
    ("reference", "scenario", "[reference]\nkind = \"helix\"\nradius_m = -2\n", "reference.radius_m",
     "must be >= 0"),
    ("toml syntax", "companion", "[controller\nkind = 1\n", "", "not valid TOML"),
]


@pytest.mark.parametrize("label,which,text,key,reason", CASES, ids=[c[0] for c in CASES])
def test_bad_config_names_file_key_and_reason(tmp_path, label, which, text, key, reason):
    path = _bad(tmp_path, f"{which}.toml", text)
    flag = {"companion": "--config", "vehicle": "--vehicle", "scenario": "--scenario"}[which]
    r = run("sim", flag, str(path), "--duration", "1", "--report", str(tmp_path / "out"), "--quiet")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    line = r.stderr.strip()
    assert str(path) in line and key in line and reason in line, line
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.toml"
    r = run("sim", "--scenario", str(missing), "--quiet")
    assert r.returncode == 2 and str(missing) in r.stderr and "file not found" in r.stderr
    assert "Traceback" not in r.stderr


def test_bad_argument_is_a_usage_error():
    r = run("sim", "--controller", "mpc")
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_nonpositive_duration_is_refused():
    r = run("sim", "--duration", "-3", "--quiet")
    assert r.returncode == 2 and "--duration" in r.stderr and "must be > 0" in r.stderr


@pytest.mark.parametrize("argv,option", [
    (["sitl.cli", "run", "--log-level", "BOGUS"], "--log-level"),
    (["sitl.cli", "run", "--start-ned", "nan,0,0"], "--start-ned"),
    (["sitl.cli", "run", "--start-ned", "0,0,5"], "--start-ned"),  # below the ground
    (["sitl.cli", "run", "--duration", "-1"], "--duration"),
    (["sitl.cli", "run", "--speed", "inf"], "--speed"),
    (["sitl.cli", "run", "--speed", "1e12"], "--speed"),
    (["sitl.cli", "run", "--lockstep-period", "1e9"], "--lockstep-period"),
    (["companion.cli", "sim", "--duration", "1e9"], "--duration"),
    (["mavlink_bridge.cli", "run", "--log-level", "LOUD"], "--log-level"),
    (["mavlink_bridge.cli", "monitor", "--duration", "nan"], "--duration"),
])
def test_bad_command_lines_fail_at_once_naming_the_option(argv, option):
    r = subprocess.run([sys.executable, "-m", *argv], cwd=REPO, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stdout + r.stderr
    assert option in r.stderr and "Traceback" not in r.stderr

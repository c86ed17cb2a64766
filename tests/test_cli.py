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


def _in_process(capsys, monkeypatch, module: str):
    """``call(*args)``: ``module.main`` in this process (what ``python -m module`` runs, less the
    interpreter's start-up), its exit status and output as a CompletedProcess; argparse's exits included."""
    import importlib

    main = importlib.import_module(module).main
    monkeypatch.chdir(REPO)

    def call(*args: str) -> subprocess.CompletedProcess:
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 2
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess([module, *args], code, out, err)
    return call


@pytest.fixture
def cli(capsys, monkeypatch):
    """``cli(*args)``: ``companion.cli.main`` in this process (:func:`_in_process`)."""
    return _in_process(capsys, monkeypatch, "companion.cli")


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
    ("thrust floor above the weight", "companion", "[controller.model]\nmass_kg = 0.03\n",
     "controller.limits.thrust_min_n", "not below the vehicle's weight"),
    ("thrust limit below the weight", "companion", "[controller.model]\nmass_kg = 2.0\n",
     "controller.limits.thrust_max_n", "not above the vehicle's weight"),
    ("vehicle range", "vehicle", "mass_kg = 0.0\n", "mass_kg", "must be > 0"),
    ("scenario entry", "scenario", "[[disturbance]]\nkind = \"gust\"\naxis = \"up\"\n", "disturbance[0].axis",
     "must be one of"),
    ("reference", "scenario", "[reference]\nkind = \"helix\"\nradius_m = -2\n", "reference.radius_m",
     "must be >= 0"),
    ("toml syntax", "companion", "[controller\nkind = 1\n", "", "not valid TOML"),
]


@pytest.mark.parametrize("label,which,text,key,reason", CASES, ids=[c[0] for c in CASES])
def test_bad_config_names_file_key_and_reason(cli, tmp_path, label, which, text, key, reason):
    path = _bad(tmp_path, f"{which}.toml", text)
    flag = {"companion": "--config", "vehicle": "--vehicle", "scenario": "--scenario"}[which]
    r = cli("sim", flag, str(path), "--duration", "1", "--report", str(tmp_path / "out"), "--quiet")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    line = r.stderr.strip()
    assert str(path) in line and key in line and reason in line, line
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_missing_file(cli, tmp_path):
    missing = tmp_path / "nope.toml"
    r = cli("sim", "--scenario", str(missing), "--quiet")
    assert r.returncode == 2 and str(missing) in r.stderr and "file not found" in r.stderr
    assert "Traceback" not in r.stderr


def test_bad_argument_is_a_usage_error(cli):
    r = cli("sim", "--controller", "mpc")
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_nonpositive_duration_is_refused(cli):
    r = cli("sim", "--duration", "-3", "--quiet")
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
@pytest.mark.timeout(30)  # one let through would start a SITL or a flight here and hang: fail it instead
def test_bad_command_lines_fail_at_once_naming_the_option(capsys, monkeypatch, argv, option):
    # in process: the parse is the same (each module's main(argv)); a process per entry point and its
    # exit status are test_bad_files_and_paths_fail_at_once_with_exit_2's, in the slow tier
    r = _in_process(capsys, monkeypatch, argv[0])(*argv[1:])
    assert r.returncode == 2, r.stdout + r.stderr
    assert option in r.stderr and "Traceback" not in r.stderr


def _cmd(tmp_path: Path, case: str) -> list[str]:
    """The command line of one bad-input case (files it needs written into ``tmp_path``)."""
    f = tmp_path / "afile"
    f.write_text("x")
    (tmp_path / "garbage.mcap").write_bytes(b"garbage\x00\xff" * 10)
    (tmp_path / "ct.toml").write_text("[offboard]\nconnect_timeout_s = 1e308\n")
    (tmp_path / "dist.toml").write_text('name = "x"\n[[disturbance]]\nkind = "constant"\naxis = "north"\n'
                                        "value = 1e300\n")
    (tmp_path / "long.toml").write_text('name = "long"\n' + '[[segment]]\nduration_s = 3600.0\n'
                                        'trajectory = { kind = "hover" }\n' * 200)
    (tmp_path / "neg.toml").write_text('name = "neg"\n[[segment]]\nduration_s = -3.0\n'
                                       'trajectory = { kind = "hover" }\n')
    (tmp_path / "negdur.toml").write_text('name = "x"\nduration_s = -5.0\n')
    (tmp_path / "rotor5.toml").write_text('name = "x"\n[motor_fault]\nrotor = 5\nthrust_factor = 0.8\n')
    dead = "udpin:127.0.0.1:9"
    return {
        "sim report under a file": ["companion.cli", "sim", "--report", str(f / "x"), "--duration", "1", "--quiet"],
        "fly report under a file": ["companion.cli", "fly", "--report", str(f / "x"), "--connect", dead, "--quiet"],
        "record under a file": ["mavlink_bridge.cli", "record", "-o", str(f / "r.mcap"), "--duration", "1"],
        "campaign out under a file": ["companion.cli", "campaign", str(REPO / "configs/campaigns/smoke.toml"),
                                      "--out", str(f / "c")],
        "garbage mcap": ["mavlink_bridge.cli", "plot", str(tmp_path / "garbage.mcap")],
        "connect timeout 1e308": ["companion.cli", "fly", "--config", str(tmp_path / "ct.toml"), "--connect", dead],
        "1e300 N disturbance": ["companion.cli", "sim", "--scenario", str(tmp_path / "dist.toml"), "--quiet"],
        "200 x 3600 s mission": ["companion.cli", "fly", "--mission", str(tmp_path / "long.toml"), "--connect", dead],
        "negative segment": ["companion.cli", "fly", "--mission", str(tmp_path / "neg.toml"), "--connect", dead],
        "negative scenario duration": ["companion.cli", "sim", "--scenario", str(tmp_path / "negdur.toml")],
        "a fifth rotor fails": ["sitl.cli", "run", "--scenario", str(tmp_path / "rotor5.toml"), "--duration", "1"],
    }[case]


@pytest.mark.slow  # a process per case
@pytest.mark.parametrize("case, where, reason", [
    ("sim report under a file", "--report", "is a file, not a folder"),
    ("fly report under a file", "--report", "is a file, not a folder"),
    ("record under a file", "--out", "is a file, not a folder"),
    ("campaign out under a file", "--out", "is a file, not a folder"),
    ("garbage mcap", "garbage.mcap", "not a readable MCAP recording"),
    ("connect timeout 1e308", "offboard.connect_timeout_s", "must be <= 600"),
    ("1e300 N disturbance", "disturbance[0].value", "must be <= 1000"),
    ("200 x 3600 s mission", "segment", "at most 3600 s"),
    ("negative segment", "segment[0].duration_s", "must be > 0"),
    ("negative scenario duration", "duration_s", "must be > 0"),
    ("a fifth rotor fails", "motor_fault.rotor", "must be <= 4"),
])
def test_bad_files_and_paths_fail_at_once_with_exit_2(tmp_path, case, where, reason):
    r = subprocess.run([sys.executable, "-m", *_cmd(tmp_path, case)], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert where in r.stderr and reason in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("argv", [
    ["companion.cli", "fly", "--connect", "udpin:127.0.0.1:{port}", "--quiet"],
    ["mavlink_bridge.cli", "run", "--connect", "udpin:127.0.0.1:{port}", "--duration", "1"],
    ["sitl.cli", "run", "--mavlink", "udpin:127.0.0.1:{port}", "--duration", "1"],
])
def test_a_port_in_use_is_exit_4_with_a_clear_message(tmp_path, argv):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        cmd = [a.format(port=port) for a in argv] + (["--report", str(tmp_path / "r")] if "fly" in argv else [])
        r = subprocess.run([sys.executable, "-m", *cmd], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 4, r.stdout + r.stderr
    assert "Address already in use" in r.stderr and "Traceback" not in r.stderr

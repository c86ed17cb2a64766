"""Campaign specs: expansion, stable keys, and every bad spec refused at once (file, key path, reason)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.campaign.spec import load_spec, run_key
from mavlink_bridge.common.schema import ConfigError, build

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "configs" / "campaigns" / "smoke.toml"


def _spec(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(text)
    return p


BASE = 'controllers = ["pid", "bsnn"]\nscenarios = ["hover_calm"]\nseeds = [1, 2]\n'


def test_the_bundled_smoke_spec_expands_to_its_product():
    spec = load_spec(SMOKE)
    runs = spec.runs()
    assert spec.size == len(runs) == 2 * 2 * 1 * 3
    assert len({r.key for r in runs}) == len(runs)
    r = runs[0]
    assert r.tables["companion"]["controller"]["kind"] == r.controller
    assert r.tables["scenario"]["seed"] == r.seed
    assert r.tables["scenario"]["duration_s"] == 8.0
    assert {dict(x.sweep)["controller.position_xy.omega_o_rad_s"] for x in runs} == {10.0, 20.0}
    assert {x.tables["companion"]["controller"]["position_xy"]["omega_o_rad_s"] for x in runs} == {10.0, 20.0}


@pytest.mark.slow  # a few seconds in all: every run's configs built
@pytest.mark.parametrize("path", sorted((REPO / "configs" / "campaigns").glob("*.toml")), ids=lambda p: p.stem)
def test_every_bundled_spec_builds_every_run(path):
    """Each campaign the docs cite resolves and checks every run's configs (spec.runs() builds them by their
    schemas), so a renamed key or scenario fails here, not an hour into a campaign."""
    spec = load_spec(path)
    runs = spec.runs()
    assert spec.size == len(runs) > 0
    assert len({r.key for r in runs}) == len(runs)


@pytest.mark.slow
def test_the_learning_rate_sweep_pairs_with_readme_zoos_cells():
    """zoo_learning_rate.toml flies readme_zoo's bsnn cells at four rates, the default among them: its η 2 runs
    are readme_zoo's bsnn runs, key for key (the identification hover does not depend on η)."""
    zoo = {r.key for r in load_spec(REPO / "configs/campaigns/readme_zoo.toml").runs() if r.controller == "bsnn"}
    eta = load_spec(REPO / "configs/campaigns/zoo_learning_rate.toml").runs()
    assert {dict(r.sweep)["controller.bsnn.learning_rate_per_s"] for r in eta} == {2.0, 4.0, 8.0, 16.0}
    assert {r.key for r in eta if dict(r.sweep)["controller.bsnn.learning_rate_per_s"] == 2.0} == zoo


def test_a_sweep_may_set_an_optional_key_the_vehicle_leaves_unset(tmp_path):
    """A zoo vehicle's ``autopilot.rate_integrator_limit`` is unset (the personality's limit), so its resolved
    table leaves it out; a sweep may still set it, its values checked by the schema, and a misspelt key is
    still refused, the unset key named among the known ones."""
    from sitl.zoo import ZooVehicle

    head = 'controllers = ["ladrc"]\nvehicles = ["zoo:px4_330"]\nscenarios = ["zoo_motor_fault"]\nseeds = [1]\n'
    ok = _spec(tmp_path, head + '[[sweep]]\nkey = "autopilot.rate_integrator_limit"\n'
                              'values = [[0.2, 0.2, 0.2], [0.4, 0.4, 0.4]]\n')
    runs = load_spec(ok).runs()
    limits = [build(ZooVehicle, r.tables["zoo"]).autopilot.rate_integrator_limit for r in runs]
    assert limits == [(0.2, 0.2, 0.2), (0.4, 0.4, 0.4)] and len({r.key for r in runs}) == 2
    short = _spec(tmp_path, head + '[[sweep]]\nkey = "autopilot.rate_integrator_limit"\nvalues = [[0.2, 0.2]]\n')
    with pytest.raises(ConfigError, match="must have 3 elements"):
        load_spec(short).runs()
    typo = _spec(tmp_path, head + '[[sweep]]\nkey = "autopilot.rate_integrator_limt"\nvalues = [[0.2, 0.2, 0.2]]\n')
    with pytest.raises(ConfigError, match="unknown key.*rate_integrator_limit"):
        load_spec(typo).runs()


def test_keys_are_stable_and_depend_on_every_input(tmp_path):
    a = load_spec(SMOKE).runs()
    b = load_spec(SMOKE).runs()
    assert [r.key for r in a] == [r.key for r in b]
    t = a[0].tables
    assert run_key("offline", t, "") != run_key("mavlink", t, "")
    t2 = {**t, "scenario": {**t["scenario"], "seed": t["scenario"]["seed"] + 100}}
    assert run_key("offline", t2, "") != a[0].key


def test_a_default_spelled_out_is_the_same_run(tmp_path):
    # sweeping a key to the value it has already resolves to the same configs: the same keys
    from companion.offline.configs import load_vehicle

    mass = load_vehicle(REPO / "configs" / "vehicles" / "os4_plus.toml").mass_kg
    swept = _spec(tmp_path, BASE + f'[[sweep]]\nkey = "vehicle.mass_kg"\nvalues = [{mass!r}]\n')
    keys = {r.key for r in load_spec(swept).runs()}
    (tmp_path / "plain").mkdir()
    plain = _spec(tmp_path / "plain", BASE)
    assert keys == {r.key for r in load_spec(plain).runs()}
    other = _spec(tmp_path, BASE + f'[[sweep]]\nkey = "vehicle.mass_kg"\nvalues = [{mass * 1.1!r}]\n')
    assert not keys & {r.key for r in load_spec(other).runs()}


def test_vehicle_truth_sweeps_leave_the_companion_belief(tmp_path):
    p = _spec(tmp_path, BASE + 'vehicles = ["zoo:iris_450"]\n[[sweep]]\nkey = "vehicle.mass_kg"\nvalues = [1.2, 1.8]\n')
    runs = load_spec(p).runs()
    assert {r.tables["zoo"]["vehicle"]["mass_kg"] for r in runs} == {1.2, 1.8}
    assert {r.tables["zoo_nominal"]["vehicle"]["mass_kg"] for r in runs} == {1.5}


def test_array_elements_are_swept_by_index(tmp_path):
    p = _spec(tmp_path, 'controllers = ["pid"]\nscenarios = ["step_wind"]\n'
              '[[sweep]]\nkey = "scenario.disturbance.1.value"\nrange = { start = 0.5, stop = 1.5, num = 3 }\n')
    runs = load_spec(p).runs()
    assert sorted(r.tables["scenario"]["disturbance"][1]["value"] for r in runs) == [0.5, 1.0, 1.5]
    assert {r.tables["scenario"]["disturbance"][0]["value"] for r in runs} == {1.06}


@pytest.mark.parametrize("extra, key, reason", [
    ('[[sweep]]\nkey = "controller.position_xy.omega_oo"\nvalues = [1.0]\n', "sweep[0].key", "unknown key"),
    ('[[sweep]]\nkey = "wind.speed_m_s"\nvalues = [1.0]\n', "sweep[0].key", "must start with one of"),
    ('[[sweep]]\nkey = "controller.position_xy.omega_o_rad_s"\nvalues = []\n', "sweep[0].values", "is empty"),
    ('[[sweep]]\nkey = "controller.position_xy.omega_o_rad_s"\nvalues = [10.0, -5.0]\n', "sweep",
     "controller.position_xy.omega_o_rad_s: must be > 0"),
    ('[[sweep]]\nkey = "scenario.duration_s"\nvalues = [1e9]\n', "sweep", "scenario.duration_s: must be <= 3600"),
    ('[[sweep]]\nkey = "vehicle.mass_kg"\nvalues = ["heavy"]\n', "sweep", "vehicle.mass_kg: must be a number"),
    ('[[sweep]]\nkey = "autopilot.attitude_p"\nvalues = [[1.0, 1.0, 1.0]]\n', "sweep[0].key", "only for zoo"),
    ('[[sweep]]\nkey = "controller.kind"\nvalues = ["pid"]\n', "sweep[0].key", "swept by `controllers`"),
    ('[[sweep]]\nkey = "scenario.seed"\nvalues = [1]\n', "sweep[0].key", "swept by `seeds`"),
    ('[[sweep]]\nkey = "scenario.disturbance.5.value"\nvalues = [1.0]\n', "sweep[0].key", "no element 5"),
    ('[[sweep]]\nkey = "x"\nrange = { start = 0.0, stop = 1.0 }\n', "sweep[0].range", "{start, stop, num}"),
    ('[[sweep]]\nkey = "x"\nvalues = [1.0]\nrange = { start = 0.0, stop = 1.0, num = 2 }\n', "sweep[0]",
     "exactly one of"),
    ('bogus = 1\n', "bogus", "unknown key"),
    ('runners = ["hardware"]\n', "runners", "not one of"),
])
def test_bad_specs_name_the_file_the_key_and_the_reason(tmp_path, extra, key, reason):
    text = BASE + extra if not extra.startswith(("bogus", "runners")) else extra + BASE
    p = _spec(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_spec(p).runs()
    assert exc.value.file == str(p)
    assert exc.value.key == key
    assert reason in exc.value.reason


@pytest.mark.parametrize("text, reason", [
    ('controllers = ["pid", "nope"]\nscenarios = ["hover_calm"]\n', "not one of"),
    ('controllers = []\nscenarios = ["hover_calm"]\n', "non-empty array"),
    ('controllers = ["pid"]\nscenarios = ["no_such_scenario"]\n', "no bundled scenario"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\nvehicles = ["zoo:no_such"]\n', "no zoo vehicle"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\nseeds = { start = 1, count = 0 }\n', "count"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\nseeds = { start = 1, count = 100000000 }\n', "count"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\ntimeout_s = 1e9\n', "timeout_s"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\nidentify = true\n', "offline, the identification hover is "
     "for zoo vehicles"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\nrunners = ["offline", "mavlink"]\n'
     'identify = true\n', "offline, the identification hover is for zoo vehicles"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\nidentify = "yes"\n', "true or false"),
    ('controllers = ["pid"]\nscenarios = ["hover_calm"]\n[[sweep]]\nkey = "vehicle.mass_kg"\n'
     'range = { start = 1.0, stop = 2.0, num = 1000000 }\n', "num"),
])
def test_bad_axes_are_refused(tmp_path, text, reason):
    with pytest.raises(ConfigError) as exc:
        load_spec(_spec(tmp_path, text)).runs()
    assert reason in str(exc.value)
    assert str(tmp_path / "spec.toml") in str(exc.value)


@pytest.mark.slow  # a process per case
@pytest.mark.parametrize("extra", [
    '[[sweep]]\nkey = "controller.position_xy.omega_oo"\nvalues = [1.0]\n',
    '[[sweep]]\nkey = "controller.position_xy.omega_o_rad_s"\nvalues = []\n',
    '[[sweep]]\nkey = "controller.position_xy.omega_o_rad_s"\nvalues = [-1.0]\n',
])
def test_the_cli_refuses_a_bad_spec_with_exit_2_and_writes_nothing(tmp_path, extra):
    p = _spec(tmp_path, BASE + extra)
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "companion.cli", "campaign", str(p), "--out", str(out)],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    assert str(p) in res.stderr and "sweep" in res.stderr
    assert not out.exists()


@pytest.mark.slow
def test_the_cli_refuses_an_output_that_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    res = subprocess.run([sys.executable, "-m", "companion.cli", "campaign", str(SMOKE), "--out", str(f)],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 2 and "is a file" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run([sys.executable, "-m", "companion.cli", "campaign", "report", str(tmp_path / "none")],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 2 and "not a campaign folder" in res.stderr and "Traceback" not in res.stderr


def test_mavlink_runs_of_any_vehicle_may_identify_in_the_flight(tmp_path):
    text = 'controllers = ["bsnn"]\nscenarios = ["hover_calm"]\nrunners = ["mavlink"]\nidentify = true\n'
    (run,) = load_spec(_spec(tmp_path, text)).runs()
    assert run.runner == "mavlink" and run.tables["identify"] is True  # the runner flies fly --identify


def test_identify_is_part_of_the_key(tmp_path):
    text = 'controllers = ["pid"]\nscenarios = ["zoo_hover_wind"]\nvehicles = ["zoo:os4"]\n'
    plain = load_spec(_spec(tmp_path, text)).runs()
    identified = load_spec(_spec(tmp_path, text + "identify = true\n")).runs()
    assert identified[0].tables["identify"] is True and "identify" not in plain[0].tables
    assert identified[0].key != plain[0].key


def test_an_identified_mavlink_run_starts_the_scenario_clock_one_hover_late(tmp_path):
    """The runner's command lines: an ``identify`` run flies ``fly --identify`` behind a SITL whose scenario clock
    starts one in-flight identification hover late, so its wind step meets the mission when a plain run's does;
    a plain run gets neither. Both parse with the programs' own parsers."""
    from companion.campaign.runner import mavlink_commands
    from companion.cli import build_parser as companion_parser
    from companion.flight.identification import IdentificationRun
    from sitl.cli import build_parser as sitl_parser

    text = 'controllers = ["bsnn"]\nscenarios = ["step_wind"]\nrunners = ["mavlink"]\n'
    for identify in (False, True):
        (run,) = load_spec(_spec(tmp_path, text + ("identify = true\n" if identify else ""))).runs()
        work = tmp_path / f"run-{identify}"
        work.mkdir()
        sitl_cmd, fly_cmd = mavlink_commands(run, work, 14999)
        sitl_args = sitl_parser().parse_args(sitl_cmd[3:])
        fly_args = companion_parser().parse_args(fly_cmd[3:])
        late = IdentificationRun.in_flight().segment_s if identify else 0.0
        assert sitl_args.scenario_start_s == late and fly_args.identify is identify
        assert late == 0.0 or late > 10.0  # the hover: 3 s settling, 6 s of doublets, 4 s on the retuned loop
        assert (work / "scenario.toml").is_file() and (work / "companion.toml").is_file()
        assert sitl_args.mavlink == ["udpout:127.0.0.1:14999"] and fly_args.connect == "udpin:127.0.0.1:14999"

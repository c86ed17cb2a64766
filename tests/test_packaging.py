"""Packaging: every package is listed in pyproject, and an installed companion (not the checkout) finds
its bundled configs from a directory outside the checkout, for ``fly --help`` and a whole ``demo``."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts) for top in ("companion", "sitl", "mavlink_bridge")
             for p in (REPO / top).rglob("__init__.py")}
    assert listed == found | {"bsnn_configs"}, listed ^ (found | {"bsnn_configs"})


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project installed (a built wheel, not the editable checkout) into a folder of its own."""
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(REPO)], check=True, capture_output=True, timeout=300)
    return target


def _run(installed: Path, cwd: Path, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(installed)}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_the_installed_package_is_the_one_imported_and_carries_its_configs(installed, tmp_path):
    r = _run(installed, tmp_path, "-c", "import companion, bsnn_configs, importlib.resources as r;"
             "print(companion.__file__); print(sorted(p.name for p in r.files('bsnn_configs').iterdir()))")
    assert r.returncode == 0, r.stderr
    where, names = r.stdout.splitlines()
    assert where.startswith(str(installed)), where
    assert all(n in names for n in ("companion", "missions", "scenarios", "vehicles"))


@pytest.mark.slow
def test_installed_fly_help_and_demo_work_from_outside_the_checkout(installed, tmp_path):
    r = _run(installed, tmp_path, "-m", "companion.cli", "fly", "--help")
    assert r.returncode == 0 and "--connect" in r.stdout, r.stderr
    r = _run(installed, tmp_path, "-m", "companion.cli", "demo", "--no-zenoh", "--report", "demo", timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    metrics = json.loads((tmp_path / "demo" / "metrics.json").read_text())
    assert metrics["exit_code"] == 0 and metrics["rmse_position_m"] < 0.2
    assert metrics["mission"] == "helix"  # the bundled default mission, found as package data

"""Shared fixtures: the repository's config files and a quick way to run the simulator."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "configs"


@pytest.fixture(scope="session")
def configs() -> Path:
    return CONFIGS


@pytest.fixture(scope="session")
def base_controller():
    from companion.config import load_companion

    return load_companion(CONFIGS / "companion" / "default.toml").controller


@pytest.fixture(scope="session")
def vehicle():
    from companion.offline.configs import load_vehicle

    return load_vehicle(CONFIGS / "vehicles" / "os4_plus.toml")


@pytest.fixture(scope="session")
def fly(vehicle, base_controller):
    """``fly(scenario_name, kind, **overrides)`` → SimResult, cached per arguments for the session."""
    from companion.offline.configs import load_scenario_with_reference
    from companion.offline.sim import simulate

    cache: dict = {}

    def run(name: str, kind: str, duration_s: float | None = None, controller=None, vehicle_cfg=None):
        key = (name, kind, duration_s, controller, vehicle_cfg)
        if key not in cache:
            scenario, ref = load_scenario_with_reference(CONFIGS / "scenarios" / f"{name}.toml")
            cfg = (controller or base_controller).with_kind(kind) if controller is None or kind else controller
            cache[key] = simulate(vehicle_cfg or vehicle, cfg, scenario, ref, duration_s=duration_s)
        return cache[key]

    return run


@pytest.fixture
def flight(tmp_path):
    """``flight(*sitl_args, scenario=...)`` → a :class:`tests.flying.Flight`, its SITL stopped at teardown."""
    from tests.flying import Flight

    made = []

    def make(*args, **kw):
        f = Flight(tmp_path, *args, **kw)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()

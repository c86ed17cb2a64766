"""The scenario's clock, started late (``sitl run --scenario-start-s``): events wait for their time on it,
what acts from ``t0_s = 0`` acts from the run's start, and a clock that starts at once changes nothing."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mavlink_bridge.common.schema import build
from sitl.autopilot.modes import AutopilotConfig
from sitl.physics.airframe import VehicleConfig
from sitl.physics.disturbance import DisturbanceConfig, Disturbances, PayloadConfig
from sitl.scenario import ScenarioConfig
from sitl.simulation import SimulatedVehicle

LATE_S = 13.0


def _entries() -> tuple[DisturbanceConfig, ...]:
    return (build(DisturbanceConfig, {"kind": "constant", "axis": "north", "value": 0.5}),
            build(DisturbanceConfig, {"kind": "step", "axis": "east", "value": 1.0, "t0_s": 5.0}),
            build(DisturbanceConfig, {"kind": "sinusoids", "axis": "down", "amplitudes": [0.3],
                                      "frequencies_hz": [0.25], "phases_deg": [30.0]}),
            build(DisturbanceConfig, {"kind": "gust", "axis": "yaw", "value": 0.01, "t0_s": 0.0, "duration_s": 1.0}))


def test_events_wait_for_their_time_on_the_scenario_clock_and_what_acts_from_zero_acts_before_it():
    d = Disturbances(_entries(), build(PayloadConfig, {"mass_kg": 0.2, "t0_s": 5.0}), np.random.default_rng(1),
                     t_first_s=-LATE_S)
    n, e, down, _, _, yaw = d.sample(-10.0)  # 3 s into the run, 10 s before the scenario's clock starts
    assert n == 0.5 and e == 0.0 and yaw == 0.0  # the wind from the start; the step and the gust wait
    assert down == pytest.approx(0.3 * math.sin(2 * math.pi * 0.25 * -10.0 + math.radians(30.0)))
    assert d.extra_mass_kg(-10.0) == 0.0 and d.extra_mass_kg(4.99) == 0.0 and d.extra_mass_kg(5.0) == 0.2
    assert d.sample(4.99)[1] == 0.0 and d.sample(5.0)[1] == 1.0
    assert d.sample(0.25)[5] == pytest.approx(0.005)  # the gust at t0_s = 0 on the scenario's clock
    always = Disturbances((), build(PayloadConfig, {"mass_kg": 0.2}), np.random.default_rng(1), t_first_s=-LATE_S)
    assert always.extra_mass_kg(-10.0) == 0.2  # a payload from t0_s = 0 is on board from the run's start


def test_turbulence_from_the_runs_start_is_unchanged_when_the_clock_starts_at_once():
    entry = (build(DisturbanceConfig, {"kind": "turbulence", "axis": "north", "value": 0.8, "tau_s": 0.5}),)
    ts = np.arange(0.0, 5.0, 0.002) + 0.001
    plain = Disturbances(entry, PayloadConfig(), np.random.default_rng(3))
    at_once = Disturbances(entry, PayloadConfig(), np.random.default_rng(3), t_first_s=0.0)
    assert [plain.sample(t)[0] for t in ts] == [at_once.sample(t)[0] for t in ts]
    late = Disturbances(entry, PayloadConfig(), np.random.default_rng(3), t_first_s=-LATE_S)
    early = [late.sample(t)[0] for t in ts - LATE_S]  # it runs (and varies) before the clock starts
    assert np.std(early) > 0.3


def test_a_vehicle_whose_scenario_starts_late_meets_the_step_that_much_later():
    scenario = ScenarioConfig(disturbance=_entries()[1:2])  # the east step at 5 s
    sims = {late: SimulatedVehicle(VehicleConfig(), AutopilotConfig(), scenario, position_ned_m=(0.0, 0.0, -2.0),
                                   scenario_start_s=late) for late in (0.0, LATE_S)}
    for sim in sims.values():
        sim.advance(5.1)
    assert sims[0.0].wrench[1] == pytest.approx(1.0) and sims[LATE_S].wrench[1] == 0.0
    sims[LATE_S].advance(LATE_S)
    assert sims[LATE_S].wrench[1] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="scenario_start_s"):
        SimulatedVehicle(VehicleConfig(), AutopilotConfig(), scenario, scenario_start_s=-1.0)


def test_the_telemetry_stamps_the_simulated_time_to_the_nearest_ms_after_a_float_sum_of_periods():
    from sitl.shell import whole_ms

    t_s, dt_ap_s = 0.0, 1.0 / 500.0  # the simulator's clock: one autopilot period at a time (advance)
    stamps = []
    for step in range(1, 50001):  # 100 s; a lockstep period of 10 ms is 5 autopilot periods
        t_s += dt_ap_s
        if step % 5 == 0:
            stamps.append(whole_ms(t_s))
    assert int(sum([dt_ap_s] * 1007) * 1000.0) == 2013  # what int() made of 2.014 s
    assert stamps[201] == 2020 and set(np.diff(stamps)) == {10}

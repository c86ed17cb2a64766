"""Benchmark across the vehicle zoo: every zoo vehicle, one companion config (default.toml with only
the mass and the thrust map changed), pid / ladrc / bsnn on the same seeds, offline behind each
vehicle's own autopilot (:mod:`companion.offline.split`).

Scenarios are scaled to each vehicle (forces in units of its weight) and seeded (turbulence, sensor
noise); ``bsnn``/``ladrc`` is compared *paired by seed*, with a bootstrap 95 % confidence interval of
the mean ratio (resampling seeds), and the median ratio over all disturbed cases of the zoo with its own
bootstrap interval (resampling vehicle × scenario cells). Wall-clock numbers are not reported here.

The weak motor (``motor_fault``: rotor 1 at 0.8 of its thrust, configs/scenarios/zoo_motor_fault.toml) is
reported beside the others, not in the issue's targets: it is a fault of the vehicle's own attitude loop
(its rate integrator takes the torque up while the vehicle tilts away), which the ``attitude`` observer input
leaves out of ξ̂ by design, so the observer cannot halve pid's error there; it is where the gain networks
are judged (their own median).
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from companion.campaign.stats import median_ci, paired_ratio_ci
from companion.config import CompanionConfig, load_companion
from companion.control.channel import AdaptivePidChannel
from companion.control.config import ChannelConfig
from companion.control.identify import IdentificationError
from companion.guidance.trajectory import TrajectoryConfig
from companion.offline.split import companion_for, identify_vehicle, simulate_split, tuned
from sitl.physics.disturbance import DisturbanceConfig, MotorFaultConfig, PayloadConfig, SensorNoiseConfig
from sitl.scenario import ScenarioConfig
from sitl.zoo import load_zoo, zoo_names

__all__ = ["run_zoo_bench", "zoo_scenario", "ZOO_SCENARIOS", "noise_cost", "noise_cost_linear"]

G = 9.81
CIRCLE = TrajectoryConfig(kind="circle", radius_m=1.0, period_s=6.0, ramp_s=2.0, altitude_m=2.0)
HOVER = TrajectoryConfig(kind="hover", altitude_m=2.0)
NOISE = SensorNoiseConfig(position_m=0.003, velocity_m_s=0.01, attitude_rad=0.002, rate_rad_s=0.005)
ZOO_SCENARIOS = ("circle_calm", "hover_wind", "circle_turbulence", "payload_step", "mass_error", "motor_fault")
CALM = ("circle_calm",)
FAULTS = ("motor_fault",)  # the vehicle's own fault: beside the targets (module docstring)
KINDS = ("pid", "ladrc", "bsnn")


def zoo_scenario(name: str, mass_kg: float, seed: int) -> tuple[ScenarioConfig, TrajectoryConfig, float]:
    """The scenario ``name`` for a vehicle of ``mass_kg``: config, trajectory, and the companion's mass
    belief as a multiple of the truth (``mass_error``: it believes 20 % less)."""
    w = mass_kg * G
    if name == "circle_calm":
        return ScenarioConfig(name=name, duration_s=20.0, seed=seed, sensor_noise=NOISE), CIRCLE, 1.0
    if name == "hover_wind":  # a steady wind of 0.15 g with gusts of 0.03 g (std)
        d: tuple[DisturbanceConfig, ...] = (
            DisturbanceConfig(kind="constant", axis="north", value=0.15 * w),
            DisturbanceConfig(kind="turbulence", axis="north", value=0.03 * w, tau_s=1.0))
        return ScenarioConfig(name=name, duration_s=20.0, seed=seed, disturbance=d, sensor_noise=NOISE), HOVER, 1.0
    if name == "circle_turbulence":
        d = (DisturbanceConfig(kind="constant", axis="north", value=0.08 * w),
             DisturbanceConfig(kind="turbulence", axis="north", value=0.05 * w, tau_s=0.5),
             DisturbanceConfig(kind="turbulence", axis="east", value=0.05 * w, tau_s=0.5))
        return ScenarioConfig(name=name, duration_s=20.0, seed=seed, disturbance=d, sensor_noise=NOISE), CIRCLE, 1.0
    if name == "payload_step":  # picks up 25 % of its mass at 5 s while hovering
        return (ScenarioConfig(name=name, duration_s=20.0, seed=seed, payload=PayloadConfig(0.25 * mass_kg, 5.0),
                               sensor_noise=NOISE), HOVER, 1.0)
    if name == "motor_fault":  # rotor 1 gives 0.8 of its thrust from 5 s while hovering
        fault = MotorFaultConfig(rotor=1, thrust_factor=0.8, t0_s=5.0)
        return (ScenarioConfig(name=name, duration_s=20.0, seed=seed, motor_fault=fault,
                               sensor_noise=NOISE), HOVER, 1.0)
    if name == "mass_error":  # the companion believes 20 % less mass than the vehicle has
        return ScenarioConfig(name=name, duration_s=20.0, seed=seed, sensor_noise=NOISE), CIRCLE, 0.8
    raise ValueError(name)


def noise_cost(channel: ChannelConfig, velocity_noise_m_s: float, position_noise_m: float, *,
               observer_output: str = "velocity", compensate: bool = True, seconds: float = 200.0,
               dt_s: float = 0.01, seeds: int = 3) -> float:
    """Position RMS (m) of one horizontal channel holding 0 on an ideal double integrator (``ẍ = v``: no
    attitude loop, no lag, no disturbance) whose position and velocity are measured with white noise, on the
    product's own channel law (:class:`~companion.control.channel.AdaptivePidChannel`, ``channel``'s gains and
    observer); ``compensate`` False is ``pid``. Mean over ``seeds`` noise draws, the first tenth left out.

    Why the observer costs calm air: fed the measured velocity ``v + n``, the LESO explains the noise's change
    as a disturbance, ``ξ̂ ≈ ṅ`` across its band, whatever ω_o; cancelling it, ``ẍ = u₀ − ṅ``, makes the
    *measured* velocity behave and the true one absorb the noise. With ``u₀ = −k_d(ẋ + n) − k_p x − k_i∫x``
    the noise reaches the position as ``X/N = −s(s + k_d)/P(s)``, ``P(s) = s³ + k_d s² + k_p s + k_i``,
    where pid's is ``−k_d s/P(s)``: the factor ``(s + k_d)/k_d`` is the calm-air price of cancelling ξ̂ over
    the loop's band. An observer fed the position alone (``observer_output = "position"``) does not see
    ``n`` but reads the position noise through its own gains instead."""
    out = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        ch = AdaptivePidChannel(channel, None, use_observer=compensate, compensate=compensate, feedback_observer=False,
                                extension=1, dt=dt_s, observer_output=observer_output)
        ch.reset(0.0, 0.0)
        x = v = 0.0
        n = int(round(seconds / dt_s))
        sq = 0.0
        for k in range(n):
            u = ch.update(x + position_noise_m * rng.standard_normal(), v + velocity_noise_m_s * rng.standard_normal(),
                          0.0, 0.0, 0.0, dt_s, True)
            x, v = x + v * dt_s + 0.5 * u * dt_s * dt_s, v + u * dt_s
            if k >= n // 10:
                sq += x * x
        out.append(math.sqrt(sq / (n - n // 10)))
    return float(np.mean(out))


def noise_cost_linear(channel: ChannelConfig) -> float:
    """The continuous-time prediction of ``noise_cost(ladrc) / noise_cost(pid)`` under white velocity noise
    alone, an ideal observer: ``sqrt(∫|s(s + k_d)/P|² dω / ∫|k_d s/P|² dω)`` along ``s = jω`` (see
    :func:`noise_cost`). It depends on the pole placement's shape (ζ, the pole ratio), not on ω_c."""
    kp, kd, ki = channel.gains
    w = np.linspace(1e-4, 1000.0, 400_001) * channel.omega_c_rad_s
    s = 1j * w
    p = s ** 3 + kd * s ** 2 + kp * s + ki
    return float(np.sqrt(np.trapezoid(np.abs(s * (s + kd) / p) ** 2, w) / np.trapezoid(np.abs(kd * s / p) ** 2, w)))


def _noise_cost_lines(cells: dict[str, ChannelConfig]) -> list[str]:
    """The calm-air table: pid, ladrc and ladrc on a position-fed observer under velocity noise alone and under
    the zoo's noise (:data:`NOISE`), for each channel of ``cells`` (:func:`noise_cost`)."""
    lines = ["", "## Why calm air costs the observer: white velocity noise (an ideal double integrator)", "",
             "One horizontal channel holding 0 on `ẍ = v` (no attitude loop, no lag, no disturbance), the product's "
             "channel law (companion.offline.bench_zoo.noise_cost), 200 s at 100 Hz, mean of 3 noise draws. Fed the "
             "measured velocity, the observer reads the noise's change as a disturbance at any ω_o, and cancelling "
             "it leaves the noise to the true velocity: `X/N = −s(s + k_d)/P(s)` against pid's `−k_d s/P(s)`.", "",
             "| channel | noise | pid [mm] | ladrc ÷ pid (linear prediction) | ladrc, position-fed observer ÷ pid |",
             "|---|---|---|---|---|"]
    for name, ch in cells.items():
        for label, sv, sp in (("velocity 0.01 m/s alone", NOISE.velocity_m_s, 0.0),
                              (f"the zoo's ({1e3 * NOISE.position_m:.0f} mm, {NOISE.velocity_m_s} m/s)",
                               NOISE.velocity_m_s, NOISE.position_m)):
            pid = noise_cost(ch, sv, sp, compensate=False)
            lad = noise_cost(ch, sv, sp)
            pos = noise_cost(ch, sv, sp, observer_output="position")
            pred = f" ({noise_cost_linear(ch):.2f})" if sp == 0.0 else ""
            lines.append(f"| {name} (ω_c {ch.omega_c_rad_s:.2f}, ω_o {ch.omega_o_rad_s:.1f}) | {label} | "
                         f"{1e3 * pid:.3f} | {lad / pid:.2f}{pred} | {pos / pid:.2f} |")
    return lines


def _one(args: tuple[str, str, str, int, CompanionConfig]) -> dict[str, Any]:
    vehicle, scenario, kind, seed, cfg = args
    zoo = load_zoo(vehicle)
    sc, traj, mass_belief = zoo_scenario(scenario, zoo.vehicle.mass_kg, seed)
    ctl = cfg.controller.with_kind(kind)
    ctl = dataclasses.replace(ctl, model=dataclasses.replace(ctl.model, mass_kg=ctl.model.mass_kg * mass_belief))
    m = simulate_split(zoo, dataclasses.replace(cfg, controller=ctl), sc, traj).metrics  # cfg: after identification
    return {"vehicle": vehicle, "scenario": scenario, "kind": kind, "seed": seed,
            "rmse_position_m": m["rmse_position_m"], "rotor_saturation_fraction": m["rotor_saturation_fraction"],
            "tilt_max_deg": m["tilt_max_deg"], "nan_events": m["nan_events"]}


def run_zoo_bench(out_dir: str | Path, seeds: int = 5, workers: int = 2,
                  vehicles: Sequence[str] | None = None) -> str:
    """Fly the zoo; write ``zoo.md`` and ``zoo.json`` into ``out_dir``; returns the markdown."""
    base = load_companion(None)
    names = tuple(vehicles or zoo_names())
    configs: dict[str, CompanionConfig] = {}
    found: dict[str, Any] = {}
    for v in names:  # the identification hover once per vehicle; its result flies every scenario
        zoo = load_zoo(v)
        plain = companion_for(zoo, base)
        try:
            ident = identify_vehicle(zoo, plain)
            configs[v] = tuned(plain, ident)
            ctl = configs[v].controller
            found[v] = {**dataclasses.asdict(ident), "omega_c_rad_s": ctl.position_xy.omega_c_rad_s,
                        "omega_o_rad_s": ctl.position_xy.omega_o_rad_s, "omega_c_z_rad_s": ctl.position_z.omega_c_rad_s,
                        "omega_o_z_rad_s": ctl.position_z.omega_o_rad_s}
        except IdentificationError as exc:
            configs[v] = plain
            found[v] = {"error": str(exc)}
    jobs = [(v, s, k, seed, configs[v]) for v in names for s in ZOO_SCENARIOS for k in KINDS
            for seed in range(1, seeds + 1)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        rows = list(pool.map(_one, jobs, chunksize=4))
    by = {(r["vehicle"], r["scenario"], r["kind"], r["seed"]): r for r in rows}
    rng = np.random.default_rng(2026)
    lines = ["# The vehicle zoo", "",
             "## What the identification hover found (companion.control.identify), against the zoo files' truth", "",
             "| vehicle | τ_att [s] (1/P) | dead time att. [s] | τ_thrust [s] (motor) | dead time thrust [s] "
             "(round trip) | hover thrust (truth) | ω_c, ω_o [rad/s] | vertical ω_c, ω_o [rad/s] |",
             "|---|---|---|---|---|---|---|---|"]
    for v in names:
        z, f = load_zoo(v), found[v]
        if "error" in f:
            lines.append(f"| {v} | refused: {f['error']} | | | | | defaults | defaults |")
            continue
        rt = z.transport.round_trip_s
        lines.append(f"| {v} | {f['attitude_time_constant_s']:.3f} ({1 / z.autopilot.attitude_p[0]:.3f}) | "
                     f"{f['attitude_delay_s']:.3f} | {f['thrust_time_constant_s']:.3f} "
                     f"({z.vehicle.motor_time_constant_s:.3f}) | {f['thrust_delay_s']:.3f} ({rt:.3f}) | "
                     f"{f['hover_thrust_normalized']:.3f} ({z.vehicle.mass_kg * G / z.vehicle.max_thrust_n:.3f}) | "
                     f"{f['omega_c_rad_s']:.2f}, {f['omega_o_rad_s']:.1f} | "
                     f"{f['omega_c_z_rad_s']:.2f}, {f['omega_o_z_rad_s']:.1f} |")
    lines += ["", "## Tracking across the zoo, after identification", "",
             f"{len(rows)} flights offline behind each vehicle's own autopilot: default.toml with only the mass and "
             f"the thrust map changed, then what its identification hover found; {seeds} seeds per cell (turbulence "
             "and sensor noise), the same seeds for every controller. RMSE of the position error, mean over seeds; "
             "ratios paired by seed, [95 % bootstrap CI].",
             "", "| vehicle | scenario | pid [m] | ladrc ÷ pid | bsnn ÷ pid | bsnn ÷ ladrc [CI] | max tilt bsnn "
             "| sat bsnn |",
             "|---|---|---|---|---|---|---|---|"]
    cell_ratio: list[float] = []
    fault_ratio: list[float] = []
    summary: dict[str, Any] = {"cells": [], "identified": found}
    targets_met = {"disturbed ≤ 0.5 × pid": True, "calm ≤ 1.05 × pid": True, "no limit cycle": True}
    for v in names:
        for s in ZOO_SCENARIOS:
            e = {k: [by[(v, s, k, seed)]["rmse_position_m"] for seed in range(1, seeds + 1)] for k in KINDS}
            mean = {k: float(np.mean(x)) for k, x in e.items()}
            lad_pid = paired_ratio_ci(e["ladrc"], e["pid"], rng)
            bs_pid = paired_ratio_ci(e["bsnn"], e["pid"], rng)
            bs_lad = paired_ratio_ci(e["bsnn"], e["ladrc"], rng)
            tilt = max(by[(v, s, "bsnn", seed)]["tilt_max_deg"] for seed in range(1, seeds + 1))
            sat = max(by[(v, s, k, seed)]["rotor_saturation_fraction"] or 0.0 for k in ("ladrc", "bsnn")
                      for seed in range(1, seeds + 1))
            calm, fault = s in CALM, s in FAULTS
            worst = max(lad_pid[0], bs_pid[0])
            if not fault and (calm and worst > 1.05 or not calm and worst > 0.5):
                targets_met["calm ≤ 1.05 × pid" if calm else "disturbed ≤ 0.5 × pid"] = False
            if sat >= 0.01:
                targets_met["no limit cycle"] = False
            if fault:
                fault_ratio.append(bs_lad[0])
            elif not calm:
                cell_ratio.append(bs_lad[0])
            summary["cells"].append({"vehicle": v, "scenario": s, "rmse_mean_m": mean, "ladrc_over_pid": lad_pid,
                                     "bsnn_over_pid": bs_pid, "bsnn_over_ladrc": bs_lad, "tilt_max_deg": tilt,
                                     "saturation_max": sat})
            flag = " †" if fault else ("" if (calm and worst <= 1.05) or (not calm and worst <= 0.5) else " ✗")
            lines.append(f"| {v} | {s} | {mean['pid']:.3f} | {lad_pid[0]:.2f}{flag} | {bs_pid[0]:.2f} | "
                         f"{bs_lad[0]:.2f} [{bs_lad[1]:.2f}, {bs_lad[2]:.2f}] | {tilt:.0f}° | {100 * sat:.1f} % |")
    med = median_ci(cell_ratio, rng)
    med_fault = median_ci(fault_ratio, rng)
    summary["median_bsnn_over_ladrc_disturbed"] = med
    summary["median_bsnn_over_ladrc_fault"] = med_fault
    summary["targets"] = targets_met
    lines += ["", f"Median bsnn ÷ ladrc over the zoo's disturbed cells (the weak motor apart): **{med[0]:.3f}** "
              f"[95 % CI {med[1]:.3f}, {med[2]:.3f}] (target ≤ 0.90 with the interval excluding 1: "
              f"{'met' if med[2] < 1.0 and med[0] <= 0.9 else 'NOT met'}); over the weak motor's cells: "
              f"**{med_fault[0]:.3f}** [{med_fault[1]:.3f}, {med_fault[2]:.3f}].", "",
              "Targets: " + "; ".join(f"{k}: {'met' if ok else 'NOT met (✗ above)'}" for k, ok in targets_met.items()),
              "", "✗: a ratio above its target (≤ 0.5 × pid disturbed, ≤ 1.05 × pid calm). †: the weak motor, a "
              "fault of the vehicle's attitude loop that the observer leaves out of ξ̂ by design; beside the targets "
              "(module docstring)."]
    noise_cells = {"default.toml": base.controller.position_xy}
    if "os4" in configs:
        noise_cells["os4 identified"] = configs["os4"].controller.position_xy
    lines += _noise_cost_lines(noise_cells)
    text = "\n".join(lines) + "\n"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "zoo.md").write_text(text)
    (out / "zoo.json").write_text(json.dumps({"rows": rows, **summary}, indent=1, default=float) + "\n")
    if not all(math.isfinite(r["rmse_position_m"]) for r in rows):
        raise RuntimeError("a zoo flight produced a non-finite RMSE")
    return text

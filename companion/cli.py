"""``companion``: the command line (the only module of the companion that reads argv).

Subcommands: ``sim`` (the offline simulator, with a report) and ``bench`` (the benchmark tables).
A bad config or argument prints one line naming the file, the key and the reason, and exits 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from mavlink_bridge.schema import ConfigError

from .config import CONFIG_DIR, load_companion, load_scenario_with_reference, load_vehicle

EXIT_CONFIG = 2


class _Progress:
    """A one-line progress bar on stderr, drawn only once a run has taken more than a second."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label, self.enabled = label, enabled
        self.t0 = time.perf_counter()
        self.drawn = False

    def __call__(self, frac: float) -> None:
        if not self.enabled or (time.perf_counter() - self.t0 < 1.0 and not self.drawn):
            return
        n = int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{'#' * n}{'.' * (30 - n)}] {100 * frac:5.1f}%")
        if frac >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()
        self.drawn = True


def _default(path: str | None, rel: str) -> Path | None:
    if path is not None:
        return Path(path)
    p = CONFIG_DIR / rel
    return p if p.exists() else None


def cmd_sim(args: argparse.Namespace) -> int:
    from .report import write_report
    from .sim import simulate

    scenario_path = _default(args.scenario, "scenarios/helix_disturbed.toml")
    if scenario_path is None:
        raise ConfigError("--scenario", "no scenario given and configs/scenarios/helix_disturbed.toml not found")
    vehicle = load_vehicle(_default(args.vehicle, "vehicles/os4_plus.toml"))
    if args.model:
        vehicle = dataclasses.replace(vehicle, model=args.model)
    controller = load_companion(_default(args.config, "companion/default.toml")).controller
    if args.controller:
        controller = controller.with_kind(args.controller)
    scenario, reference = load_scenario_with_reference(scenario_path)
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError("--duration", f"must be > 0 s, got {args.duration}")
        scenario = dataclasses.replace(scenario, duration_s=args.duration)
    out = Path(args.report or f"out/sim-{scenario.name}-{controller.kind}")
    label = f"{scenario.name}/{controller.kind}"
    res = simulate(vehicle, controller, scenario, reference,
                   progress=_Progress(label, not args.quiet and sys.stderr.isatty()))
    res.metrics["scenario"] = scenario.name
    write_report(res.log, res.metrics, out, f"{scenario.name} · {controller.kind}")
    m = res.metrics
    print(f"{label}: RMSE {m['rmse_position_m']:.4f} m, max {m['max_error_position_m']:.3f} m, "
          f"yaw RMSE {m['rmse_yaw_rad']:.4f} rad, rotor saturation {100 * m['rotor_saturation_fraction']:.1f} %, "
          f"{m['sim_speed_x']:.0f}x real time")
    print(f"report: {out}/ (metrics.json and plots)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    print(run_bench(args.out, config_path=_default(args.config, "companion/default.toml"),
                    vehicle_path=_default(args.vehicle, "vehicles/os4_plus.toml")))
    print(f"\nwritten: {args.out}/bench.md, {args.out}/bench.json")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sim", help="fly the paper's six-channel scheme against the bundled plant, offline")
    s.add_argument("--scenario", help="scenario TOML (default: configs/scenarios/helix_disturbed.toml)")
    s.add_argument("--controller", choices=("pid", "ladrc", "bsnn"), help="override the config's kind")
    s.add_argument("--config", help="companion TOML (default: configs/companion/default.toml)")
    s.add_argument("--vehicle", help="vehicle truth TOML (default: configs/vehicles/os4_plus.toml)")
    s.add_argument("--model", choices=("paper", "rigid_body"), help="override the vehicle's plant model")
    s.add_argument("--duration", type=float, help="override the scenario's duration, s")
    s.add_argument("--report", help="output folder (default: out/sim-<scenario>-<controller>)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sim)
    b = sub.add_parser("bench", help="controllers x scenarios table, ablation, update cost, sim speed")
    b.add_argument("--out", default="out/bench", help="output folder")
    b.add_argument("--config", help="companion TOML")
    b.add_argument("--vehicle", help="vehicle truth TOML")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""``companion``: the command line (the only module of the companion that reads argv).

Subcommands: ``sim`` (the offline simulator, with a report) and ``bench`` (the benchmark tables).
A bad config or argument prints one line naming the file, the key and the reason, and exits 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import DEFAULT_CONFIG, load_companion
from mavlink_bridge.cliargs import bounded_float, check_output_dir, output_dir
from mavlink_bridge.common.configfile import builtin_config
from mavlink_bridge.common.schema import ConfigError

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


def _default(path: str | None, rel: str) -> Path:
    """The file a user gave, else the bundled config ``rel`` (package data: found from any directory)."""
    return Path(path) if path is not None else builtin_config(rel)


def cmd_sim(args: argparse.Namespace) -> int:
    from companion.offline.configs import load_scenario_with_reference, load_vehicle
    from companion.offline.report import write_report
    from companion.offline.sim import simulate

    scenario_path = _default(args.scenario, "scenarios/helix_disturbed.toml")
    companion = load_companion(args.config)
    if args.controller:
        companion = dataclasses.replace(companion, controller=companion.controller.with_kind(args.controller))
    scenario, reference = load_scenario_with_reference(scenario_path)
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError("--duration", f"must be > 0 s, got {args.duration}")
        scenario = dataclasses.replace(scenario, duration_s=args.duration)
    kind = companion.controller.kind
    if args.report:
        check_output_dir(args.report, "--report")  # before the run, so a bad folder loses nothing
    if args.zoo:  # the thrust-attitude controller behind the zoo vehicle's own autopilot
        from companion.offline.split import companion_for, load_zoo, simulate_split  # scipy.signal: only here

        if args.vehicle or args.model:
            raise ConfigError("--zoo", "a zoo vehicle is a whole vehicle: drop --vehicle/--model")
        zoo = load_zoo(args.zoo)
        label = f"{scenario.name}/{kind}@{zoo.name}"
        res = simulate_split(zoo, companion_for(zoo, companion), scenario, reference)
    else:  # the paper's six-channel scheme against the plant
        vehicle = load_vehicle(_default(args.vehicle, "vehicles/os4_plus.toml"))
        if args.model:
            vehicle = dataclasses.replace(vehicle, model=args.model)
        label = f"{scenario.name}/{kind}"
        res = simulate(vehicle, companion.controller, scenario, reference,
                       progress=_Progress(label, not args.quiet and sys.stderr.isatty()))
    out = output_dir(args.report or f"out/sim-{label.replace('/', '-').replace('@', '-')}", "--report")
    res.metrics["scenario"] = scenario.name
    write_report(res.log, res.metrics, out, label.replace("/", " · "))
    m = res.metrics
    print(
        f"{label}: RMSE {m['rmse_position_m']:.4f} m, max {m['max_error_position_m']:.3f} m, "
        f"yaw RMSE {m['rmse_yaw_rad']:.4f} rad, "
        f"rotor saturation {100 * (m['rotor_saturation_fraction'] or 0.0):.1f} %, "
        f"{m['sim_speed_x']:.0f}x real time"
    )
    print(f"report: {out}/ (metrics.json and plots)")
    return 0


def _describe(name: str, found: Any, round_trip_from: str = "TIMESYNC") -> str:
    return (f"identified {name}: attitude τ {found.attitude_time_constant_s:.3f} s after "
            f"{found.attitude_delay_s:.3f} s (R² {found.attitude_r2:.2f}); thrust τ "
            f"{found.thrust_time_constant_s:.3f} s after {found.thrust_delay_s:.3f} s (R² {found.thrust_r2:.2f}); "
            f"hover thrust {found.hover_thrust_normalized:.3f}"
            + ("" if found.link_round_trip_s is None
               else f"; link round trip {found.link_round_trip_s:.3f} s ({round_trip_from})"))


def cmd_identify(args: argparse.Namespace) -> int:
    """The identification hover: against a zoo vehicle offline (``--zoo``), or flown over MAVLink against a
    real or simulated vehicle (``--connect``); prints what it found and the overlay to fly with."""
    from companion.control.identify import Excitation, IdentificationError
    from companion.flight.identification import overlay_toml, tuned

    if not 0.0 < args.roll_deg <= 15.0:
        raise ConfigError("--roll-deg", f"must be in (0, 15] deg, got {args.roll_deg}")
    ex = Excitation(roll_rad=math.radians(args.roll_deg))
    if (args.zoo is None) == (args.connect is None):
        raise ConfigError("identify", "give one of --zoo NAME (offline) or --connect CONN (over MAVLink)")
    if args.connect is not None:
        return _identify_over_mavlink(args, ex)
    from companion.offline.split import companion_for, identify_vehicle, load_zoo

    zoo = load_zoo(args.zoo)
    plain = companion_for(zoo, load_companion(args.config))
    try:
        found = identify_vehicle(zoo, plain, ex)
    except IdentificationError as exc:
        print(f"companion: identification refused: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(_describe(zoo.name, found, "the zoo vehicle's transport delays"))
    print("# overlay on default.toml for this vehicle (its mass and thrust map come from its spec):")
    print(overlay_toml(tuned(plain, found), thrust_map=False), end="")
    return 0


def _fly_or_exit(cfg: Any, mission: Any, connection: str, out: Path, quiet: bool, **kw: Any) -> Any:
    """``fly`` with Ctrl-C and SIGTERM asking the flight to land first, and its refusals as exit codes:
    the FlightResult, or 2 (refused) / 4 (the link)."""
    from companion.flight.offboard import EXIT_LINK_LOST
    from companion.flight.shell import FlightError, LinkError, fly

    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    show = (lambda text: print(f"companion: {text}", flush=True)) if not quiet else None
    try:
        return fly(cfg, mission, connection=connection, tlog_path=out / "flight.tlog", stop=lambda: bool(stopping),
                   progress=show, **kw)
    except FlightError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except LinkError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_LINK_LOST


def _identify_over_mavlink(args: argparse.Namespace, ex: Any) -> int:
    """Take off, hover, the doublets, land (:mod:`companion.flight.identification`), on the cautious config an
    unknown vehicle gets with the gain networks not learning; the result printed, in the report folder
    (identified.json, overlay.toml, the config's own tuned by it) and on Zenoh
    (``uav/<id>/companion/identified``)."""
    from companion.flight.identification import IdentificationRun, cautious, without_learning
    from companion.guidance.mission import MissionConfig, SegmentConfig
    from companion.guidance.trajectory import TrajectoryConfig
    from mavlink_bridge.mavlink.connection import parse_connection

    cfg = load_companion(args.config)
    if args.lockstep:
        cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, lockstep=True))
    if args.zenoh:
        cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(cfg.zenoh, enabled=True))
    try:
        spec = parse_connection(args.connect)
    except ValueError as exc:
        raise ConfigError("--connect", str(exc)) from None
    run = IdentificationRun.standalone(ex)
    hover = SegmentConfig(duration_s=run.segment_s, trajectory=TrajectoryConfig(kind="hover"))
    mission = MissionConfig(name="identification", takeoff_altitude_m=2.0, takeoff_time_s=4.0, segment=(hover,))
    out = output_dir(args.report or "out/identify", "--report")
    # an unknown vehicle: the cautious config, the networks not learning (the hover measures the vehicle)
    res = _fly_or_exit(without_learning(cautious(cfg)), mission, str(spec), out, args.quiet, identification=run)
    if isinstance(res, int):
        return res
    overlay = _write_identification(out, cfg, res)
    print(f"companion: {res.message or 'finished'} (exit {res.exit_code}); report: {out}/")
    if res.exit_code != 0:
        return res.exit_code
    if res.identified is None:
        print(f"companion: identification refused: {res.identification_error}", file=sys.stderr)
        return EXIT_CONFIG
    print(_describe(spec.device or f"{spec.host}:{spec.port}", res.identified))
    print(f"# overlay on default.toml for this vehicle (also in {out}/overlay.toml):")
    print(overlay, end="")
    return 0


def _write_identification(out: Path, cfg: Any, res: Any) -> str:
    """identified.json (what the hover found, or why nothing) and, when it found something, overlay.toml
    (the keys :func:`~companion.flight.identification.tuned` changes) in ``out``; returns the overlay."""
    from companion.flight.identification import overlay_toml, tuned

    summary: dict[str, Any] = {"exit_code": res.exit_code, "result": res.message,
                               "identification_error": res.identification_error}
    overlay = ""
    if res.identified is not None:
        summary["identified"] = dataclasses.asdict(res.identified)
        overlay = overlay_toml(tuned(cfg, res.identified))
        (out / "overlay.toml").write_text(overlay)
    (out / "identified.json").write_text(json.dumps(summary, indent=2) + "\n")
    return overlay


def cmd_bench(args: argparse.Namespace) -> int:
    from companion.offline.bench import run_bench

    output_dir(args.out, "--out")
    print(run_bench(args.out, config_path=_default(args.config, DEFAULT_CONFIG),
                    vehicle_path=_default(args.vehicle, "vehicles/os4_plus.toml")))
    print(f"\nwritten: {args.out}/bench.md, {args.out}/bench.json")
    from companion.offline.bench_zoo import run_zoo_bench

    print(run_zoo_bench(args.out, seeds=args.seeds))
    print(f"written: {args.out}/zoo.md, {args.out}/zoo.json")
    from companion.offline.independent import run_independent_bench

    print(run_independent_bench(args.out))
    print(f"written: {args.out}/independent.md, {args.out}/independent.json")
    from companion.campaign.bench import run_campaign_bench

    print(run_campaign_bench(args.out))
    print(f"written: {args.out}/campaign.md, {args.out}/campaign.json")
    if not args.offline_only:
        from companion.offline.bench_flight import run_flight_bench

        print(run_flight_bench(args.out))
        print(f"written: {args.out}/flights.md, {args.out}/flights.json")
    return 0


def cmd_fly(args: argparse.Namespace) -> int:
    from companion.config import load_mission
    from companion.guidance.mission import Mission
    from companion.offline.metrics import compute_metrics, mission_part
    from companion.offline.report import write_report

    cfg = load_companion(args.config)
    if args.controller:
        cfg = dataclasses.replace(cfg, controller=cfg.controller.with_kind(args.controller))
    if args.lockstep:
        cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, lockstep=True))
    if args.signing_key_file:
        cfg = dataclasses.replace(cfg, link=dataclasses.replace(cfg.link, signing_key_file=args.signing_key_file))
    if args.zenoh or args.zenoh_connect or args.zenoh_listen:
        from mavlink_bridge.telemetry.publisher import ZenohConfig

        connect = (args.zenoh_connect,) if args.zenoh_connect else (() if args.zenoh_listen else cfg.zenoh.connect)
        listen = (args.zenoh_listen,) if args.zenoh_listen else cfg.zenoh.listen
        try:
            z = ZenohConfig(True, cfg.zenoh.mode, connect, listen, cfg.zenoh.multicast_scouting,
                            cfg.zenoh.queue_size)
            z.check()
        except ConfigError as exc:
            raise ConfigError("--zenoh-connect", exc.reason) from None
        cfg = dataclasses.replace(cfg, zenoh=z)
    mission_path = _default(args.mission, "missions/helix.toml")
    mission_cfg = load_mission(mission_path)
    try:
        Mission(mission_cfg).validate(cfg.geofence, cfg.controller.model.gravity_m_s2,
                                      cfg.controller.limits.tilt_max_deg)
    except ConfigError as exc:
        raise exc.within(file=str(mission_path)) from None
    from mavlink_bridge.mavlink.connection import parse_connection
    try:
        spec = parse_connection(args.connect or cfg.link.connection)
    except ValueError as exc:
        raise ConfigError("--connect", str(exc)) from None
    if spec.kind not in ("udpin", "udpout", "tcp", "serial"):
        raise ConfigError("--connect", f"{spec}: the companion flies over UDP (udpin:, udpout:, udp://), TCP "
                          "(tcp:HOST:PORT) or a serial device (serial:/dev/ttyUSB0:921600)")
    out = output_dir(args.report or f"out/flight-{mission_cfg.name}-{cfg.controller.kind}", "--report")
    run, flown = None, cfg
    if args.identify:  # take off cautious, the identification hover, then the mission on what it found
        from companion.flight.identification import IdentificationRun, cautious, without_learning
        from companion.guidance.mission import SegmentConfig
        from companion.guidance.trajectory import TrajectoryConfig

        # the take-off and the hover on the cautious config, the networks not learning (the hover measures
        # the vehicle); the retune, or a refusal, gives the mission the configured learning rate back
        run, flown = IdentificationRun.in_flight(), without_learning(cautious(cfg))
        hover = SegmentConfig(duration_s=run.segment_s, trajectory=TrajectoryConfig(kind="hover"))
        mission_cfg = dataclasses.replace(mission_cfg, segment=(hover, *mission_cfg.segment))
    res = _fly_or_exit(flown, mission_cfg, str(spec), out, args.quiet, identification=run, retune=True,
                       tune_from=cfg)
    if isinstance(res, int):
        return res
    metrics: dict[str, Any] = {"controller": cfg.controller.kind, "mission": mission_cfg.name,
                               "exit_code": res.exit_code,
               "result": res.message, **res.stats.as_dict()}
    if run is not None:
        metrics["identified"] = dataclasses.asdict(res.identified) if res.identified is not None else None
        metrics["identification_error"] = res.identification_error
        _write_identification(out, cfg, res)
    if res.log is not None:
        part = mission_part(res.log)
        metrics.update(compute_metrics(part, t_step=None))
        metrics["duration_s"] = float(part["t_s"][-1] - part["t_s"][0])
        write_report(res.log, metrics, out, f"{mission_cfg.name} · {cfg.controller.kind} (MAVLink)",
                     plots=not args.no_plots)
    else:
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    rmse = metrics.get("rmse_position_m")
    print(f"companion: {res.message or 'finished'} (exit {res.exit_code})"
          + (f"; mission RMSE {rmse:.3f} m" if rmse is not None else "") + f"; report: {out}/")
    return res.exit_code


def cmd_demo(args: argparse.Namespace) -> int:
    """Start the SITL (lockstep unless --realtime) with the disturbed scenario and fly the helix with bsnn."""
    import subprocess

    from mavlink_bridge.mavlink.wire import free_port

    port = free_port()
    out = Path(args.report)
    speed = ["--speed", "1"] if args.realtime else ["--speed", "lockstep", "--lockstep-period", "0.01"]
    scenario = _default(args.scenario, "scenarios/helix_disturbed.toml")
    zenoh = [] if args.no_zenoh else ["--zenoh-connect", args.zenoh_endpoint]
    sitl_cmd = [sys.executable, "-m", "sitl.cli", "run", "--mavlink", f"udpout:127.0.0.1:{port}", *speed,
                "--log-level", "WARNING", "--duration", "600", *zenoh]
    sitl_cmd += ["--scenario", str(scenario)]
    if args.identify:  # the scenario meets the mission when it meets the plain demo's
        from companion.flight.identification import scenario_clock_args

        sitl_cmd += scenario_clock_args(True)
    sitl = subprocess.Popen(sitl_cmd)
    try:
        fly_args = ["fly", "--connect", f"udpin:127.0.0.1:{port}", "--controller", args.controller,
                    "--report", str(out)] + ([] if args.realtime else ["--lockstep"])
        if not args.no_zenoh:  # the companion listens where the others (SITL, monitors) connect
            fly_args += ["--zenoh-listen", args.zenoh_endpoint]
        if args.mission:
            fly_args += ["--mission", args.mission]
        if args.identify:
            fly_args += ["--identify"]
        code = main(fly_args)
    finally:
        sitl.terminate()
        sitl.wait(10)
    return code


def cmd_report(args: argparse.Namespace) -> int:
    from companion.offline.report import log_from_tlog, plot_log

    path = Path(args.tlog)
    if not path.is_file():
        raise ConfigError("", "file not found", str(path))
    try:
        log = log_from_tlog(path)
    except ValueError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    out = output_dir(args.out or path.parent / "from_tlog", "--out")
    files = plot_log(log, out, f"{path.stem} (from the tlog)")
    e = np.linalg.norm(log["position_ned_m"] - log["reference_ned_m"], axis=1)
    summary = {"tlog": str(path), "samples": int(len(e)), "duration_s": float(log["t_s"][-1]),
               "rmse_position_m_whole_flight": float(np.sqrt(np.mean(e ** 2))), "max_error_position_m": float(e.max())}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"{len(files)} plots and summary.json in {out}/ (RMSE over the whole flight "
          f"{summary['rmse_position_m_whole_flight']:.3f} m)")
    return 0


EXIT_NETWORK = 4  # no scheduler, no worker: a network resource (the CLI's convention)


def cmd_campaign(args: argparse.Namespace) -> int:
    """``campaign SPEC --out DIR`` runs a campaign; ``campaign report DIR`` reports on one."""
    if args.target == "report":
        from companion.campaign.report import write_campaign_report

        if args.dir is None:
            raise ConfigError("campaign report", "needs the campaign folder: companion campaign report DIR")
        folder = Path(args.dir)
        if not folder.is_dir():
            raise ConfigError("campaign report", f"{folder} is not a campaign folder")
        try:
            text = write_campaign_report(folder, seed=args.seed, plots=not args.no_plots, metric=args.metric)
        except ValueError as exc:
            raise ConfigError("campaign report", str(exc)) from None
        if not args.quiet:
            print(text)
        print(f"report: {folder / 'report'}/ (summary.md, summary.json, plots)")
        return 0
    from companion.campaign.engine import CampaignError, run_campaign
    from companion.campaign.spec import load_spec

    if args.dir is not None:
        raise ConfigError("campaign", f"unexpected argument {args.dir!r} (the output folder is --out DIR)")
    if args.out is None:
        raise ConfigError("--out", "is required: the folder of the campaign's Parquet dataset")
    spec = load_spec(args.target)
    out = check_output_dir(args.out, "--out")
    try:
        res = run_campaign(spec, out, scheduler=args.scheduler, workers=args.workers,
                           connect_timeout_s=args.connect_timeout, progress=not args.quiet,
                           retry_failed=args.retry_failed)
    except CampaignError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_NETWORK
    rate = res.ok + res.failed
    print(f"campaign {spec.name}: {res.total} runs, {res.skipped} already done, {res.ok} ok, {res.failed} failed "
          f"in {res.wall_s:.1f} s on {res.workers} workers"
          + (f" ({rate / res.wall_s * 3600:.0f} runs/h)" if rate and res.wall_s > 0 else "")
          + f"; results: {out}/runs/, report: companion campaign report {out}")
    return 0 if res.failed == 0 else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sim", help="fly the paper's six-channel scheme against the bundled plant, offline")
    s.add_argument("--scenario", help="scenario TOML (default: configs/scenarios/helix_disturbed.toml)")
    s.add_argument("--controller", choices=("pid", "ladrc", "bsnn"), help="override the config's kind")
    s.add_argument("--config", help="companion TOML, an overlay on configs/companion/default.toml")
    s.add_argument("--vehicle", help="vehicle truth TOML (default: configs/vehicles/os4_plus.toml)")
    s.add_argument("--model", choices=("paper", "rigid_body"), help="override the vehicle's plant model")
    s.add_argument("--zoo", metavar="NAME|FILE", help="fly the thrust-attitude controller behind this zoo "
                   "vehicle's own autopilot (configs/zoo/) instead of the six-channel scheme")
    s.add_argument("--duration", type=bounded_float("--duration", 0.0, 3600.0),
                   help="override the scenario's duration, s (at most 3600)")
    s.add_argument("--report", help="output folder (default: out/sim-<scenario>-<controller>)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sim)
    f = sub.add_parser("fly", help="connect to a vehicle, take control in offboard, fly a mission, land")
    f.add_argument("--connect", help="udpin:HOST:PORT (default, where a PX4 SITL sends), udpout:..., udp://:PORT, "
                                     "tcp:HOST:PORT")
    f.add_argument("--controller", choices=("pid", "ladrc", "bsnn"))
    f.add_argument("--config", help="companion TOML, an overlay on configs/companion/default.toml")
    f.add_argument("--mission", help="mission TOML (default: configs/missions/helix.toml)")
    f.add_argument("--report", help="output folder (default: out/flight-<mission>-<controller>)")
    f.add_argument("--lockstep", action="store_true", help="drive the loop by telemetry (a lockstep SITL)")
    f.add_argument("--quiet", action="store_true")
    f.add_argument("--no-plots", action="store_true", help="metrics.json and the log only (campaign runs)")
    f.add_argument("--identify", action="store_true",
                   help="an identification hover after take-off (doublets, 13 s), then the mission on the "
                        "bandwidths and thrust map it found (identified.json, overlay.toml in the report)")
    f.add_argument("--signing-key-file", metavar="PATH", help="MAVLink 2 signing with the 32-byte key in PATH "
                   "(64 hex digits); timestamps persist in PATH.timestamps.json ([link] signing_key_file)")
    f.add_argument("--zenoh", action="store_true", help="publish telemetry over Zenoh ([zenoh] of the config)")
    f.add_argument("--zenoh-connect", metavar="ENDPOINT",
                   help="publish, connecting to this endpoint (tcp/127.0.0.1:7447)")
    f.add_argument("--zenoh-listen", metavar="ENDPOINT",
                   help="publish, listening here for the others (the demo: :7447)")
    f.set_defaults(func=cmd_fly)
    d = sub.add_parser("demo", help="start the SITL and fly the default mission under disturbances (bsnn)")
    d.add_argument("--realtime", action="store_true", help="fly in real time instead of lockstep")
    d.add_argument("--controller", default="bsnn", choices=("pid", "ladrc", "bsnn"))
    d.add_argument("--scenario", help="SITL scenario (default: configs/scenarios/helix_disturbed.toml)")
    d.add_argument("--mission", help="mission TOML (default: configs/missions/helix.toml)")
    d.add_argument("--report", default="out/demo", help="output folder")
    d.add_argument("--zenoh-endpoint", default="tcp/127.0.0.1:7447", help="where the programs meet on Zenoh")
    d.add_argument("--no-zenoh", action="store_true", help="publish nothing over Zenoh")
    d.add_argument("--identify", action="store_true", help="fly the identification hover first (fly --identify)")
    d.set_defaults(func=cmd_demo)
    ident = sub.add_parser("identify", help="the identification hover, offline against a zoo vehicle or flown "
                           "over MAVLink: the vehicle's response and the bandwidths to fly it with")
    ident.add_argument("--zoo", metavar="NAME|FILE", help="a zoo vehicle (configs/zoo/), offline")
    ident.add_argument("--connect", metavar="CONN", help="fly it over MAVLink (take off, hover, doublets, land)")
    ident.add_argument("--lockstep", action="store_true", help="with --connect: a lockstep SITL")
    ident.add_argument("--report", help="with --connect: output folder (default out/identify)")
    ident.add_argument("--zenoh", action="store_true", help="with --connect: publish over Zenoh ([zenoh])")
    ident.add_argument("--quiet", action="store_true")
    ident.add_argument("--config", help="companion TOML, an overlay on configs/companion/default.toml")
    ident.add_argument("--roll-deg", type=float, default=math.degrees(0.05), help="roll doublet amplitude, deg")
    ident.set_defaults(func=cmd_identify)
    rp = sub.add_parser("report", help="rebuild the flight plots from a companion .tlog")
    rp.add_argument("tlog", help="the flight.tlog of a `companion fly` report")
    rp.add_argument("-o", "--out", help="output folder (default: <tlog folder>/from_tlog)")
    rp.set_defaults(func=cmd_report)
    c = sub.add_parser("campaign", help="many seeded runs on Dask (campaign SPEC.toml --out DIR), or "
                       "their report (campaign report DIR)")
    c.add_argument("target", metavar="SPEC|report", help="a campaign spec TOML, or `report`")
    c.add_argument("dir", nargs="?", metavar="DIR", help="with `report`: the campaign folder")
    c.add_argument("--out", help="the campaign folder (Parquet dataset; rerun to resume)")
    c.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="a running Dask scheduler (default: a local "
                   "cluster, one worker process per core)")
    c.add_argument("--retry-failed", action="store_true", help="run again the keys whose runs failed or timed out "
                   "(a success supersedes the failure; the default skips every key already done)")
    c.add_argument("--workers", type=int, choices=range(1, 257), metavar="N", help="local workers (default: cores)")
    c.add_argument("--connect-timeout", type=bounded_float("--connect-timeout", 0.0, 600.0), default=10.0,
                   help="s to reach the scheduler and find a worker (default 10)")
    c.add_argument("--seed", type=int, default=2026, help="report: the bootstrap's generator seed")
    c.add_argument("--metric", default="rmse_position_m", help="report: the metric each run is scored by "
                   "(default rmse_position_m: over MAVLink on the companion's telemetry; truth_rmse_position_m: "
                   "every run on the simulator's truth)")
    c.add_argument("--no-plots", action="store_true", help="report: tables only")
    c.add_argument("--quiet", action="store_true", help="no progress bar / no summary on stdout")
    c.set_defaults(func=cmd_campaign)
    b = sub.add_parser("bench", help="controllers x scenarios table, ablation, update cost, sim speed")
    b.add_argument("--out", default="out/bench", help="output folder")
    b.add_argument("--config", help="companion TOML")
    b.add_argument("--vehicle", help="vehicle truth TOML")
    b.add_argument("--offline-only", action="store_true", help="skip the flights over MAVLink")
    b.add_argument("--seeds", type=int, default=5, choices=range(1, 101), metavar="N",
                   help="seeds per zoo cell (1-100, default 5)")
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

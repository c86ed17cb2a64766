"""``sitl``: run the simulated PX4-style (or ArduCopter-style) vehicle (the only sitl module reading argv).

``sitl run`` alone starts a PX4-style vehicle that a standard client finds on the usual ports: like
PX4's SITL it sends to 127.0.0.1:14540 (offboard APIs such as MAVSDK) and 127.0.0.1:14550 (ground
stations), and on each link answers the first client that talks to it, as PX4 does (``MavlinkShell``).
Ctrl-C (SIGINT) or SIGTERM stops it cleanly.
"""
from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from pathlib import Path

from mavlink_bridge.cliargs import bounded_float, log_level, output_file
from mavlink_bridge.common.configfile import builtin_config, load, write_json_atomic, write_npz_atomic
from mavlink_bridge.common.schema import ConfigError, build
from mavlink_bridge.mavlink.connection import ConnectionSpec, parse_connection
from mavlink_bridge.mavlink.endpoints import Endpoint, open_endpoint
from mavlink_bridge.mavlink.signing import Signing
from sitl.autopilot.modes import AutopilotConfig
from sitl.physics.airframe import VehicleConfig
from sitl.scenario import ScenarioConfig, load_scenario
from sitl.shell import LOCKSTEP, MavlinkShell
from sitl.simulation import SimulatedVehicle
from sitl.zoo import load_zoo

MAX_SPEED_X = 1000.0  # faster than this is not a simulation anyone can follow
DEFAULT_LINKS = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")


def _speed(text: str) -> float | str:
    if text == LOCKSTEP:
        return LOCKSTEP
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed must be a number or 'lockstep', got {text!r}") from None
    if not (math.isfinite(v) and 0 < v <= MAX_SPEED_X):
        raise argparse.ArgumentTypeError(f"--speed must be > 0 and <= {MAX_SPEED_X:g} (x real time), got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the vehicle")
    r.add_argument("--vehicle", help="vehicle truth TOML (default: configs/vehicles/os4_plus.toml)")
    r.add_argument("--scenario", help="scenario TOML: disturbances and sensor noise (default: calm)")
    r.add_argument("--scenario-start-s", type=bounded_float("--scenario-start-s", 0.0, 3600.0), default=0.0,
                   metavar="S", help="start the scenario's clock S s into the run: its events meet a mission that "
                   "starts S s later (after an identification hover) when a flight without one meets them; what acts "
                   "from t0_s = 0 acts from the run's start (default: the run's clock)")
    r.add_argument("--autopilot", help="autopilot TOML (AutopilotConfig keys; default: built-in)")
    r.add_argument("--personality", choices=("px4", "ardupilot"), help="wire personality (default px4)")
    r.add_argument("--mavlink", action="append", metavar="CONN",
                   help=f"udpin:HOST:PORT, udpout:HOST:PORT or tcpin:HOST:PORT, repeatable "
                        f"(default: {' '.join(DEFAULT_LINKS)})")
    r.add_argument("--speed", type=_speed, default=1.0, help="1 (real time), N (N x), or lockstep")
    r.add_argument("--lockstep-period", type=bounded_float("--lockstep-period", 0.0, 0.1), default=0.01,
                   help="simulated s per setpoint in lockstep (at most 0.1)")
    r.add_argument("--sysid", type=int, default=1, help="MAVLink system id (1-255)")
    r.add_argument("--signing-key-file", metavar="PATH", help="MAVLink 2 signing: a file with the 32-byte key "
                   "(64 hex digits); sign every frame and require signatures. Timestamps persist in "
                   "PATH.timestamps.json (or --signing-state)")
    r.add_argument("--signing-state", metavar="PATH", help="where the signing timestamps persist across runs")
    r.add_argument("--trusted-sysids", metavar="ID,ID", help="without signing: only these systems may command the "
                   "vehicle; the others may only read (default: every system, as PX4)")
    r.add_argument("--signing-key", help=argparse.SUPPRESS)  # deprecated: a key on the command line is visible
    r.add_argument("--offboard-loss-timeout", type=float, help="s without setpoints before the failsafe")
    r.add_argument("--imu-warmup", type=float, help="ArduCopter personality: pre-arm warm-up, s")
    r.add_argument("--start-ned", help="initial N,E,D in m (default 0,0,0: on the ground)")
    r.add_argument("--duration", type=bounded_float("--duration", 0.0, 86400.0, allow_inf=True), default=float("inf"),
                   help="stop after this many wall seconds (default: run until stopped)")
    r.add_argument("--zoo", metavar="NAME|FILE", help="a whole zoo vehicle (configs/zoo/: airframe, autopilot "
                   "tuning, link delays); --vehicle and --autopilot then refine nothing")
    r.add_argument("--truth-summary", metavar="PATH", help="at exit, write what really happened (JSON: largest "
                   "distance, height and tilt, every touchdown with its speed, armed or not at the end)")
    r.add_argument("--truth-log", metavar="PATH", help="at exit, write the true position at every autopilot "
                   "period (NumPy .npz: t_s, the time time_boot_ms stamps; position_ned_m), to score a flight on "
                   "the truth instead of its telemetry")
    r.add_argument("--log-level", type=log_level, default="INFO", help="DEBUG, INFO, WARNING, ERROR or CRITICAL")
    r.add_argument("--zenoh-connect", metavar="ENDPOINT", help="publish ground truth over Zenoh (tcp/127.0.0.1:7447)")
    b = sub.add_parser("bench", help="lockstep speed and telemetry jitter over real UDP")
    b.add_argument("--out", default="out/bench", help="output folder")
    return p


def _autopilot_config(args, base: AutopilotConfig | None = None) -> AutopilotConfig:
    cfg = base or (load(AutopilotConfig, args.autopilot) if args.autopilot else build(AutopilotConfig, {}))
    changes = {}
    if args.personality:
        changes["personality"] = args.personality
    if args.offboard_loss_timeout is not None:
        changes["offboard_loss_timeout_s"] = args.offboard_loss_timeout
    if args.imu_warmup is not None:
        changes["imu_warmup_s"] = args.imu_warmup
    if changes:
        try:
            cfg = build(AutopilotConfig, changes, base=cfg)  # the flags checked; every other key as cfg has it
        except ConfigError as exc:
            raise ConfigError("--" + exc.key.replace("_s", "").replace("_", "-"), exc.reason) from None
    return cfg


def cmd_run(args) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s sitl %(levelname)s %(message)s")
    transport = None
    if args.zoo:
        if args.vehicle or args.autopilot:
            raise ConfigError("--zoo", "a zoo vehicle brings its own airframe and autopilot: "
                              "drop --vehicle/--autopilot")
        zoo = load_zoo(args.zoo)
        vehicle, transport = zoo.vehicle, zoo.transport
        ap = _autopilot_config(args, zoo.autopilot)
    else:
        vehicle_path = args.vehicle or builtin_config("vehicles/os4_plus.toml")
        vehicle = (load(VehicleConfig, vehicle_path) if Path(vehicle_path).exists() or args.vehicle
                   else build(VehicleConfig, {}))
        ap = _autopilot_config(args)
    scenario = load_scenario(args.scenario)[0] if args.scenario else build(ScenarioConfig, {})
    if not 1 <= args.sysid <= 255:
        raise ConfigError("--sysid", f"must be 1-255, got {args.sysid}")
    if not args.lockstep_period > 0:
        raise ConfigError("--lockstep-period", f"must be > 0 s, got {args.lockstep_period}")
    signing = _signing(args)
    trusted = _trusted(args.trusted_sysids)
    truth_path = output_file(args.truth_summary, "--truth-summary") if args.truth_summary else None
    truth_log = output_file(args.truth_log, "--truth-log") if args.truth_log else None
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    if args.start_ned:
        try:
            n, e, d = (float(x) for x in args.start_ned.split(","))
            if not all(math.isfinite(x) and abs(x) <= 1000.0 for x in (n, e, d)) or d > 0.0:
                raise ValueError
            start = (n, e, d)
        except ValueError:
            raise ConfigError("--start-ned", f"must be N,E,D in metres, finite, within 1 km and not below the "
                              f"ground (D <= 0), got {args.start_ned!r}") from None
    endpoints: list[Endpoint] = []
    specs: list[ConnectionSpec] = []
    telemetry = None
    try:
        for text in args.mavlink or DEFAULT_LINKS:
            try:
                spec = parse_connection(text)
            except ValueError as exc:
                raise ConfigError("--mavlink", str(exc)) from None
            try:
                endpoints.append(open_endpoint(spec))
            except OSError as exc:  # a network resource (a port in use): exit 4, as the other programs
                print(f"sitl: error: cannot open {spec}: {exc.strerror or exc}", file=sys.stderr)
                return 4
            specs.append(spec)
        sim = SimulatedVehicle(vehicle, ap, scenario, position_ned_m=start, transport=transport,
                               scenario_start_s=args.scenario_start_s, record_trajectory=truth_log is not None)
        if args.zenoh_connect:
            from mavlink_bridge.telemetry.publisher import TelemetryPublisher, ZenohConfig

            zc = ZenohConfig(connect=(args.zenoh_connect,))
            try:
                zc.check()
            except ConfigError as exc:
                raise ConfigError("--zenoh-connect", exc.reason) from None
            telemetry = TelemetryPublisher(zc, args.sysid, "sitl")
        shell = MavlinkShell(sim, endpoints, args.sysid, args.speed, args.lockstep_period, signing=signing,
                             trusted_sysids=trusted, telemetry=telemetry)
        stopping = []
        signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
        logging.getLogger("sitl").info("%s vehicle %s, sysid %d, speed %s, links %s", ap.personality,
                                       vehicle.name, args.sysid, args.speed,
                                       ", ".join(str(s) for s in specs))
        try:
            shell.run(stop=lambda: bool(stopping), wall_timeout_s=args.duration)
        except KeyboardInterrupt:
            pass
        shell.close()  # persists the signing timestamps
        if truth_path is not None:
            write_json_atomic(truth_path, {**sim.truth_summary(), "realtime_fallbacks": shell.stats.realtime_fallbacks,
                                           "realtime_fallback_offboard_s": shell.stats.realtime_fallback_offboard_s,
                                           "realtime_fallback_s": shell.stats.realtime_fallback_s,
                                           "lockstep_repeats": shell.stats.lockstep_repeats},
                              indent=1)
        if truth_log is not None:
            write_npz_atomic(truth_log, sim.truth.trajectory_arrays())
    finally:
        for ep in endpoints:
            ep.close()
        if telemetry is not None:
            telemetry.close()
    return 0


def _trusted(text: str | None) -> frozenset[int] | None:
    """``--trusted-sysids 245,1`` as a set of system ids (1-255), or None (trust all)."""
    if text is None:
        return None
    try:
        ids = frozenset(int(x) for x in text.split(","))
    except ValueError:
        raise ConfigError("--trusted-sysids", f"must be system ids 1-255 separated by commas, got {text!r}") from None
    if not ids or not all(1 <= i <= 255 for i in ids):
        raise ConfigError("--trusted-sysids", f"must be system ids 1-255 separated by commas, got {text!r}")
    return ids


def _signing(args: argparse.Namespace) -> Signing | None:
    """The signing state from --signing-key-file (or the deprecated --signing-key), or None."""
    from mavlink_bridge.mavlink.signing import SigningKeyError, load_key

    if args.signing_key and args.signing_key_file:
        raise ConfigError("--signing-key", "give the key once: --signing-key-file PATH")
    if args.signing_key:
        print("sitl: warning: --signing-key puts the key on the command line (visible to every user); "
              "it is deprecated: use --signing-key-file PATH", file=sys.stderr)
        try:
            key = bytes.fromhex(args.signing_key)
        except ValueError:
            raise ConfigError("--signing-key", "must be 64 hex digits") from None
        if len(key) != 32:
            raise ConfigError("--signing-key", f"must be 64 hex digits (32 bytes), got {len(key)} bytes")
        return Signing(key, args.signing_state)
    if not args.signing_key_file:
        if args.signing_state:
            raise ConfigError("--signing-state", "needs --signing-key-file")
        return None
    try:
        key = load_key(args.signing_key_file)
    except SigningKeyError as exc:
        raise ConfigError("--signing-key-file", str(exc)) from None
    state = args.signing_state or f"{args.signing_key_file}.timestamps.json"
    return Signing(key, state)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "bench":
        from sitl.bench import run

        print(run(args.out))
        return 0
    try:
        return cmd_run(args)
    except ConfigError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

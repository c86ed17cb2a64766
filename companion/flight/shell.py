"""The companion flying over MAVLink: the process shell around the offboard machine and the controller.

One loop, never blocking on a command: telemetry in (LOCAL_POSITION_NED for position and velocity,
ATTITUDE_QUATERNION for ``q_nb`` and FRD rates, HEARTBEAT, EXTENDED_SYS_STATE), the
:class:`~companion.flight.offboard.OffboardMachine` decides, :class:`~companion.control.ThrustAttitudeController`
computes thrust and attitude, SET_ATTITUDE_TARGET goes out. In lockstep (``link.lockstep``) the loop is
driven by telemetry arrival, in real time by its own monotonic clock; dt comes from the vehicle's
timestamps, clamped by the controller. Every frame in and out is written to a ``.tlog`` (pymavlink's
format: an 8-byte big-endian µs timestamp before each frame), and so is the mission reference of each
control step as a POSITION_TARGET_LOCAL_NED that is recorded but never sent, so that ``companion report``
can rebuild the plots from the log alone.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.config import CompanionConfig
from companion.control import ThrustAttitudeController, VehicleState
from companion.flight.offboard import OffboardMachine, Phase, VehicleView
from companion.guidance.mission import Mission, MissionConfig
from mavlink_bridge.common.frames import euler_from_quat, quat_from_euler
from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.modes import CopterMode, Px4Main, mode_name, px4_decode
from mavlink_bridge.mavlink.tlog import TlogWriter
from mavlink_bridge.mavlink.wire import mavlink as M
from mavlink_bridge.telemetry.keys import SCHEMA, companion_key
from mavlink_bridge.telemetry.publisher import TelemetryPublisher

__all__ = ["fly", "FlightResult", "FlightError", "LinkError"]


class FlightError(RuntimeError):
    """A refusal before arming (a vehicle of another type, a bad profile): exit status 2."""


class LinkError(RuntimeError):
    """The link could not be opened (a TCP server that never accepted): exit status 4."""


def _open_link(connection: str, config: CompanionConfig) -> VehicleLink:
    """Open the link; a refused TCP connect is retried until ``offboard.connect_timeout_s`` (the vehicle
    may not be up yet), then :class:`LinkError`. Anything else that fails (a port in use) fails now."""
    deadline = time.monotonic() + config.offboard.connect_timeout_s
    while True:
        try:
            return VehicleLink(connection, config.link.system_id, config.link.component_id)
        except (ConnectionRefusedError, TimeoutError) as exc:
            if time.monotonic() >= deadline:
                raise LinkError(f"cannot connect to {connection} within {config.offboard.connect_timeout_s:.0f} s: "
                                f"{exc.strerror or exc}") from None
            time.sleep(0.2)  # the shell's reconnect pacing
        except OSError as exc:
            raise LinkError(f"cannot open {connection}: {exc.strerror or exc}") from None


@dataclass
class FlightResult:
    exit_code: int
    message: str
    log: dict[str, np.ndarray]
    stats: dict = field(default_factory=dict)


class _Commands:
    """Commands with ACK and retry, tracked inside the loop (nothing blocks the setpoint stream)."""

    def __init__(self, link: VehicleLink, send: Callable, timeout_s: float, retries: int) -> None:
        self.link, self.send, self.timeout, self.retries = link, send, timeout_s, retries
        self.pending: dict | None = None
        self.total_retries = 0

    def start(self, name: str, now: float, msgs: list, ack_test: Callable) -> None:
        """Send ``msgs``; ``ack_test(m)`` returns True (accepted), False (refused) or None (not yet)."""
        self.pending = {"name": name, "msgs": msgs, "ack": ack_test, "tries": 1, "deadline": now + self.timeout}
        for m in msgs:
            self.send(m)

    def check(self, now: float, msgs: list) -> tuple[str, bool] | None:
        """``(name, accepted)`` once the pending command is answered or out of tries."""
        p = self.pending
        if p is None:
            return None
        for m in msgs:
            verdict = p["ack"](m)
            if verdict is not None:
                self.pending = None
                return p["name"], verdict
        if now >= p["deadline"]:
            if p["tries"] > self.retries:
                self.pending = None
                return p["name"], False
            p["tries"] += 1
            self.total_retries += 1
            p["deadline"] = now + self.timeout
            for m in p["msgs"]:
                self.send(m)
        return None


def fly(config: CompanionConfig, mission_config: MissionConfig, *, connection: str | None = None,
        tlog_path: Path | None = None, stop: Callable[[], bool] = lambda: False,
        progress: Callable[[str], None] | None = None, wall_timeout_s: float = 600.0) -> FlightResult:
    """Connect, take control in offboard, fly the mission, land; returns the exit code and the records."""
    link_cfg = config.link
    ctl_cfg = config.controller
    rate = link_cfg.loop_rate_hz
    dt_nominal = 1.0 / rate
    link = _open_link(connection or link_cfg.connection, config)
    tlog = TlogWriter(tlog_path)
    link.listeners.append(lambda m: tlog.write(bytes(m.get_msgbuf())))
    # keys are uav/<the vehicle's sysid>/...: link.target once its HEARTBEAT came (the alive/stats keys use
    # the configured target until then: 1 by default)
    zpub = TelemetryPublisher(config.zenoh, link.target, "companion") if config.zenoh.enabled else None
    if zpub is not None:
        link.listeners.append(lambda m: zpub.publish_mavlink(m, last_t_s[0]))
    last_t_s = [0.0]  # the vehicle's time of the newest telemetry, s (the timestamp of what is published)
    sent = {"setpoints": 0, "retransmits": 0}
    last_setpoint = None
    last_sent_wall = -math.inf
    streaming = False  # whether the last decision streamed setpoints
    send_walls: list[float] = []  # wall time of each setpoint: the loop's real period

    def send(msg) -> None:
        data = link.codec.encode(msg)
        tlog.write(data)
        link.send_bytes(data)

    commands = _Commands(link, send, link_cfg.command_timeout_s, link_cfg.command_retries)
    machine = OffboardMachine(config.offboard)
    controller = ThrustAttitudeController(ctl_cfg, dt_nominal)
    pos_chans = (controller.position.x, controller.position.y, controller.position.z)
    nominals = tuple(ch.nominal for ch in pos_chans)
    m_kg, g = ctl_cfg.model.mass_kg, ctl_cfg.model.gravity_m_s2
    hover_norm = config.thrust_map.normalise(m_kg * g, m_kg, g)  # normalised thrust that holds m g
    latest: dict = {}
    last_heartbeat_clock = -math.inf  # on the machine's clock (see clock())
    last_lpn_clock = -math.inf
    profile = None if link_cfg.profile == "auto" else link_cfg.profile
    mission: Mission | None = None
    descent = None  # an early landing's reference (after an interrupt)
    flight_t0_ms: int | None = None
    last_lpn_ms: int | None = None
    rows: list[tuple] = []
    dts: list[float] = []
    mode_changes = 0
    last_mode = None
    t_wall0 = time.monotonic()
    next_tick = t_wall0
    message = ""
    interrupted = False
    vehicle_s = [0.0, -math.inf]  # vehicle time of the newest LOCAL_POSITION_NED, and the wall time it came

    def clock() -> float:
        """The machine's clock: wall time in real time; in lockstep the vehicle's time (so a lockstep
        flight is deterministic), running on with the wall clock once the vehicle stops answering."""
        wall = time.monotonic()
        if not link_cfg.lockstep or vehicle_s[1] == -math.inf:
            return wall
        return vehicle_s[0] + max(0.0, wall - vehicle_s[1] - 0.2)

    try:
        while True:
            now = clock()
            if time.monotonic() - t_wall0 > wall_timeout_s:
                message = f"wall-clock limit of {wall_timeout_s:.0f} s reached"
                machine.interrupt()
            if stop() and not interrupted:
                interrupted = True
                machine.interrupt()
            # -- receive ---------------------------------------------------------------------------
            new_lpn = False
            wait = 0.01 if link_cfg.lockstep else max(0.0, next_tick - now)
            msgs = link.poll(wait)
            link.backlog.clear()
            for m in msgs:
                kind = m.get_type()
                latest[kind] = m
                if kind == "LOCAL_POSITION_NED" and (last_lpn_ms is None or m.time_boot_ms > last_lpn_ms):
                    vehicle_s[0], vehicle_s[1] = m.time_boot_ms / 1000.0, time.monotonic()
                    last_t_s[0] = vehicle_s[0]
                if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    last_heartbeat_clock = clock()
                    link.target = m.get_srcSystem()
                    if profile is None:
                        profile = {M.MAV_AUTOPILOT_PX4: "px4", M.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}.get(m.autopilot)
                        if profile is None:
                            raise FlightError(f"autopilot type {m.autopilot} is neither PX4 nor ArduPilot: "
                                              "set link.profile")
                        machine.needs_params = profile == "ardupilot"
                    if m.type != M.MAV_TYPE_QUADROTOR:
                        raise FlightError(f"the vehicle is MAV_TYPE {m.type}, not a quadrotor: refusing to fly it")
                    if last_mode is not None and m.custom_mode != last_mode:
                        mode_changes += 1
                    last_mode = m.custom_mode
                elif kind == "LOCAL_POSITION_NED":
                    if last_lpn_ms is None or m.time_boot_ms > last_lpn_ms:
                        new_lpn = True
                        last_lpn_clock = clock()
            now = clock()
            result = commands.check(now, msgs)
            if result is not None:
                machine.on_result(now, *result)
            if link_cfg.lockstep:
                quiet_s = time.monotonic() - vehicle_s[1]
                if not new_lpn and machine.phase not in (Phase.CONNECTING,) and quiet_s < 0.5:
                    # a lost setpoint stalls a lockstep vehicle: send the last one again
                    if (streaming and quiet_s > 0.04 and last_setpoint is not None
                            and time.monotonic() - last_sent_wall > 0.04):
                        send(last_setpoint)
                        sent["retransmits"] += 1
                        last_sent_wall = time.monotonic()
                    continue
            elif now < next_tick:
                continue
            next_tick = max(next_tick + dt_nominal, now - dt_nominal)
            # -- the view and the decision ---------------------------------------------------------
            hb = latest.get("HEARTBEAT")
            lpn = latest.get("LOCAL_POSITION_NED")
            att = latest.get("ATTITUDE_QUATERNION")
            ext = latest.get("EXTENDED_SYS_STATE")
            armed = bool(hb and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if hb is None:
                offboard = False
            elif profile == "ardupilot":
                offboard = hb.custom_mode == CopterMode.GUIDED_NOGPS
            else:
                offboard = px4_decode(hb.custom_mode)[0] == Px4Main.OFFBOARD
            landed = bool(ext and ext.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
            t_vehicle_ms = lpn.time_boot_ms if lpn else 0
            if machine.phase in (Phase.TAKEOFF,) and flight_t0_ms is None:
                flight_t0_ms = t_vehicle_ms
            t_flight = (t_vehicle_ms - flight_t0_ms) / 1000.0 if flight_t0_ms is not None else 0.0
            if mission is None and lpn is not None:
                mission = Mission(mission_config, (lpn.x, lpn.y, 0.0),
                                  euler_from_quat((att.q1, att.q2, att.q3, att.q4))[2] if att else 0.0)
            mission_phase = mission.phase(t_flight) if mission is not None and flight_t0_ms is not None else "takeoff"
            view = VehicleView(now - last_heartbeat_clock, now - last_lpn_clock if lpn else math.inf, armed, offboard,
                               landed, -lpn.z if lpn else 0.0, mission_phase)
            d = machine.update(now, view)
            streaming = d.stream
            if d.message and d.message != message:
                message = d.message
                if progress:
                    progress(d.message)
            if d.exit_code is not None:
                return _result(d.exit_code, d.message or "", rows, dts, sent, commands, machine, mode_changes,
                               time.monotonic() - t_wall0, controller, send_walls)
            if d.command is not None and commands.pending is None:
                _start_command(d.command, commands, link, profile, now, rate)
            # -- control ---------------------------------------------------------------------------
            if not d.stream or lpn is None or att is None:
                continue
            if last_lpn_ms is not None and lpn.time_boot_ms > last_lpn_ms:
                dt = (lpn.time_boot_ms - last_lpn_ms) / 1000.0
                dts.append(dt)
            else:
                dt = dt_nominal
            last_lpn_ms = lpn.time_boot_ms
            q_meas = (att.q1, att.q2, att.q3, att.q4)
            euler_meas = euler_from_quat(q_meas)
            yaw_now = euler_meas[2]
            if d.control == "fly" and mission is not None:
                if machine.phase is Phase.LANDING and mission_phase in ("takeoff", "mission") and descent is None:
                    descent = mission.descent_from((lpn.x, lpn.y, lpn.z), t_flight, yaw_now)  # an early landing
                ref = descent(t_flight) if descent is not None else mission.sample(t_flight)
                # the reference, for `companion report`: written to the tlog only, never sent
                rp, rv, ra = ref.position_ned_m, ref.velocity_ned_m_s, ref.acceleration_ned_m_s2
                tlog.write(link.codec.encode(link.mav.position_target_local_ned_encode(
                    t_vehicle_ms, M.MAV_FRAME_LOCAL_NED, 0, *rp, *rv, *ra, ref.yaw_rad, ref.yaw_rate_rad_s)))
                state = VehicleState((lpn.x, lpn.y, lpn.z), (lpn.vx, lpn.vy, lpn.vz), q_meas,
                                     (att.rollspeed, att.pitchspeed, att.yawspeed), armed, landed)
                sp = controller.update(t_flight, state, ref, dt)
                q_sp, thrust_n, rates_ff = sp.q_nb, sp.thrust_n, sp.body_rate_ff_frd_rad_s
                thrust_normalized = config.thrust_map.normalise(thrust_n, m_kg, g)
                type_mask = 0
                lasts = (pos_chans[0]._last, pos_chans[1]._last, pos_chans[2]._last)  # ChannelStatus tuples
                rows.append((t_flight, (lpn.x, lpn.y, lpn.z), (lpn.vx, lpn.vy, lpn.vz), ref.position_ned_m,
                             euler_meas, (sp.roll_rad, sp.pitch_rad, ref.yaw_rad), thrust_n, thrust_normalized,
                             (lasts[0][8], lasts[1][8], lasts[2][8]),
                             tuple((st[3] / n[0], st[4] / n[1], st[5] / n[2]) for st, n in zip(lasts, nominals)),
                             mission_phase == "mission"))
            elif d.control == "hold_level":
                q_sp, thrust_normalized, rates_ff, type_mask = (quat_from_euler(0.0, 0.0, yaw_now), hover_norm,
                                                                (0.0, 0.0, 0.0), 7)
            else:
                q_sp, thrust_normalized, rates_ff, type_mask = quat_from_euler(0.0, 0.0, yaw_now), 0.0, (0.0, 0.0, 0.0), 7
            last_setpoint = link.mav.set_attitude_target_encode(t_vehicle_ms, link.target, 1, type_mask, list(q_sp),
                                                               rates_ff[0], rates_ff[1], rates_ff[2],
                                                               thrust_normalized)
            send(last_setpoint)
            last_sent_wall = time.monotonic()
            send_walls.append(last_sent_wall)
            sent["setpoints"] += 1
            if zpub is not None:
                t_s = t_vehicle_ms / 1000.0
                zpub.publish(companion_key(link.target, "setpoint"), _setpoint_record, t_s, q_sp, thrust_normalized,
                             rates_ff, d.control)
                if d.control == "fly":
                    zpub.publish(companion_key(link.target, "tracking"), _tracking_record, t_s,
                                 (lpn.x, lpn.y, lpn.z), ref.position_ned_m, ref.velocity_ned_m_s, mission_phase)
                    zpub.publish(companion_key(link.target, "gains"), _gains_record, t_s, lasts, nominals)
                    zpub.publish(companion_key(link.target, "observer"), _observer_record, t_s, lasts)
                if sent["setpoints"] % int(rate) == 0:
                    zpub.publish(companion_key(link.target, "status"), _status_record, t_s, machine.phase.value,
                                 hb.custom_mode if hb else None, armed, dict(sent), controller.invalid_input_events)
            if progress and sent["setpoints"] % int(rate) == 0:
                mode = mode_name(hb.autopilot, hb.custom_mode) if hb else "?"
                err = f"{math.dist((lpn.x, lpn.y, lpn.z), ref.position_ned_m):5.3f} m" if d.control == "fly" else "  —  "
                progress(f"{machine.phase.value:<12} {mode:<9} {'armed' if armed else 'disarmed':<8} "
                         f"alt {-lpn.z:5.2f} m  error {err}")
    finally:
        tlog.close()
        link.close()
        if zpub is not None:
            zpub.close()


def _setpoint_record(t_s, q, thrust_normalized, rates, control):
    return {"schema": SCHEMA, "t_s": t_s, "q_nb": list(q), "thrust_normalized": thrust_normalized,
            "body_rate_ff_frd_rad_s": list(rates), "control": control}


def _tracking_record(t_s, pos, ref, ref_vel, phase):
    err = [p - r for p, r in zip(pos, ref)]
    return {"schema": SCHEMA, "t_s": t_s, "position_ned_m": list(pos), "reference_ned_m": list(ref),
            "reference_velocity_ned_m_s": list(ref_vel), "error_ned_m": err,
            "error_norm_m": math.sqrt(sum(e * e for e in err)), "phase": phase}


def _gains_record(t_s, lasts, nominals):
    # ChannelStatus tuple layout: (e, de, integral, kp, kd, ki, ...)
    return {"schema": SCHEMA, "t_s": t_s, **{
        a: {"kp_1_s2": st[3], "kd_1_s": st[4], "ki_1_s3": st[5], "kp_rel": st[3] / n[0], "kd_rel": st[4] / n[1],
            "ki_rel": st[5] / n[2], "integral_m_s": st[2], "adapting": bool(st[11])}
        for a, st, n in zip("xyz", lasts, nominals)}}


def _observer_record(t_s, lasts):
    return {"schema": SCHEMA, "t_s": t_s, "xi_hat_ned_m_s2": [st[8] for st in lasts],
            "rate_estimate_ned_m_s": [st[7] for st in lasts]}


def _status_record(t_s, phase, custom_mode, armed, sent, invalid):
    return {"schema": SCHEMA, "t_s": t_s, "phase": phase, "custom_mode": custom_mode, "armed": armed,
            "setpoints_sent": sent["setpoints"], "setpoint_retransmits": sent["retransmits"],
            "invalid_input_events": invalid}


def _start_command(name: str, commands: _Commands, link: VehicleLink, profile: str | None, now: float,
                   rate_hz: float) -> None:
    mav, tgt = link.mav, link.target

    def ack(cmd, needed=1):
        seen = []

        def test(m):
            if m.get_type() != "COMMAND_ACK" or m.command != cmd:
                return None
            if m.result != M.MAV_RESULT_ACCEPTED:
                return False
            seen.append(m)
            return True if len(seen) >= needed else None
        return test

    def long(cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        return mav.command_long_encode(tgt, 1, cmd, 0, *p)

    if name == "intervals":  # the control telemetry at the loop rate
        interval_us = 1e6 / rate_hz
        msgs = [long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval_us)
                for mid in (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]
        commands.start(name, now, msgs, ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, needed=2))
    elif name == "offboard":
        main = CopterMode.GUIDED_NOGPS if profile == "ardupilot" else Px4Main.OFFBOARD
        commands.start(name, now, [long(M.MAV_CMD_DO_SET_MODE, 1, main)], ack(M.MAV_CMD_DO_SET_MODE))
    elif name == "arm":
        commands.start(name, now, [long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)], ack(M.MAV_CMD_COMPONENT_ARM_DISARM))
    elif name == "land":
        msg = long(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        commands.start(name, now, [msg], ack(M.MAV_CMD_NAV_LAND))
    elif name == "params":  # ArduCopter: GUID_OPTIONS bit 3, thrust is raw throttle; confirmed by PARAM_VALUE
        msg = mav.param_set_encode(tgt, 1, b"GUID_OPTIONS", 8.0, M.MAV_PARAM_TYPE_INT32)
        commands.start(name, now, [msg], lambda m: (int(m.param_value) & 8 == 8)
                       if m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_OPTIONS" else None)


def _result(code, message, rows, dts, sent, commands, machine, mode_changes, wall, controller,
            send_walls) -> FlightResult:
    log: dict[str, np.ndarray] = {}
    if rows:
        cols = list(zip(*rows))
        names = ("t_s", "position_ned_m", "velocity_ned_m_s", "reference_ned_m", "euler_rad", "reference_euler_rad",
                 "thrust_cmd_n", "thrust_normalized", "xi_hat", "gains_rel", "in_mission")
        log = {n: np.asarray(c, dtype=bool if n == "in_mission" else float) for n, c in zip(names, cols)}
        log["thrust_n"] = log["thrust_cmd_n"]
    d = np.asarray(dts) if dts else np.zeros(1)
    flight_s = float(log["t_s"][-1] - log["t_s"][0]) if rows else 0.0
    stats = {
        "setpoints_sent": sent["setpoints"],
        "setpoint_retransmits": sent["retransmits"],
        "achieved_loop_rate_hz": (len(rows) - 1) / flight_s if flight_s > 0 else None,
        "dt_p50_s": float(np.percentile(d, 50)), "dt_p99_s": float(np.percentile(d, 99)),
        "telemetry_gap_max_s": float(d.max()),
        "loop_period_wall_p50_s": float(np.percentile(np.diff(send_walls), 50)) if len(send_walls) > 2 else None,
        "loop_period_wall_p99_s": float(np.percentile(np.diff(send_walls), 99)) if len(send_walls) > 2 else None,
        "command_retries": commands.total_retries,
        "offboard_requests": machine.counters.offboard_requests,
        "arm_requests": machine.counters.arm_requests,
        "mode_changes": mode_changes,
        "stale_telemetry_events": machine.counters.stale_events,
        "link_losses": machine.counters.link_losses,
        "nan_events": controller.invalid_input_events + controller.nonfinite_output_events,
        "wall_time_s": wall,
        "flight_time_s": flight_s,
        "sim_speed_x": flight_s / wall if wall > 0 else None,
    }
    return FlightResult(code, message, log, stats)

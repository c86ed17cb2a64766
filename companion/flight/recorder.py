"""What a flight leaves behind: the ``.tlog``, the log rows, and the Zenoh records, from typed records.

- The tlog holds every frame received and sent, and the mission reference of each control step as a
  POSITION_TARGET_LOCAL_NED that is recorded but never sent (so ``companion report`` rebuilds the
  plots from the log alone). Those frames are encoded by an encoder of their own, so they use none of
  the link's sequence numbers (a receiver would count every recorded-only frame as one lost).
- The log rows are :class:`~mavlink_bridge.common.records.FlightLogRow`; :meth:`FlightRecorder.log`
  stacks them into a :class:`~mavlink_bridge.common.records.FlightLog`.
- The Zenoh records (``uav/<sysid>/companion/{setpoint,tracking,gains,observer,status}``, schema of
  :mod:`mavlink_bridge.telemetry.keys`) are built from the channels'
  :class:`~companion.control.channel.ChannelStatus`, only when a publisher is given.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.control import Reference, ThrustAttitudeSetpoint, VehicleState
from companion.control.channel import ChannelStatus
from mavlink_bridge.common.frames import euler_from_quat
from mavlink_bridge.common.records import ROW_FIELDS, FlightLog, FlightLogRow
from mavlink_bridge.mavlink.tlog import TlogWriter
from mavlink_bridge.mavlink.wire import Codec
from mavlink_bridge.mavlink.wire import mavlink as M
from mavlink_bridge.telemetry.keys import SCHEMA, companion_key
from mavlink_bridge.telemetry.publisher import TelemetryPublisher

__all__ = ["FlightRecorder"]

Gains = tuple[float, float, float]


class FlightRecorder:
    """The tlog, the rows and the Zenoh records of one flight (module docstring).

    Parameters
    ----------
    tlog_path : path or None
        Where the ``.tlog`` goes (None: no tlog).
    identity : (system, component)
        The companion's MAVLink identity, for the recorded-only reference frames.
    publisher : TelemetryPublisher or None
        Zenoh publisher (None: nothing published).
    """

    def __init__(self, tlog_path: str | Path | None, identity: tuple[int, int],
                 publisher: TelemetryPublisher | None = None) -> None:
        self.tlog = TlogWriter(tlog_path)
        self._reference_codec = Codec(*identity)  # its own sequence numbers: nothing on the wire uses them
        self.publisher = publisher
        self.rows: list[FlightLogRow] = []
        self.vehicle_time_s = 0.0  # the timestamp of what is published: the vehicle's clock

    # -- frames -----------------------------------------------------------------------------------

    def frame(self, data: bytes) -> None:
        """A frame that went over the wire (either way)."""
        self.tlog.write(data)

    def received(self, msg: Any) -> None:
        """A message from the link: into the tlog, and fanned out over Zenoh, stamped with its own
        ``time_boot_ms`` when it has one (it may come before the loop has seen the position of its instant),
        else with the vehicle time of the newest position."""
        self.tlog.write(bytes(msg.get_msgbuf()))
        if self.publisher is not None:
            tb = getattr(msg, "time_boot_ms", None)
            t_s = tb / 1000.0 if isinstance(tb, int) and tb > 0 else self.vehicle_time_s
            self.publisher.publish_mavlink(msg, t_s)

    def reference(self, time_boot_ms: int, ref: Reference) -> None:
        """The mission reference of a control step, into the tlog only (never sent)."""
        c = self._reference_codec
        rp, rv, ra = ref.position_ned_m, ref.velocity_ned_m_s, ref.acceleration_ned_m_s2
        self.tlog.write(c.encode(c.mav.position_target_local_ned_encode(
            time_boot_ms, M.MAV_FRAME_LOCAL_NED, 0, *rp, *rv, *ra, ref.yaw_rad, ref.yaw_rate_rad_s)))

    # -- control steps ----------------------------------------------------------------------------

    def step(self, t_flight_s: float, position_time_s: float, state: VehicleState, ref: Reference,
             sp: ThrustAttitudeSetpoint, thrust_normalized: float, channels: Sequence[ChannelStatus],
             nominals: Sequence[Gains], mission_phase: str, sysid: int) -> None:
        """One flown control step (``position_time_s``: the vehicle's clock of the position it used, s): a log
        row, and the tracking, gains and observer records."""
        euler = euler_from_quat(state.q_nb)
        self.rows.append(FlightLogRow(
            t_flight_s, position_time_s, state.position_ned_m, state.velocity_ned_m_s, ref.position_ned_m, euler,
            (sp.roll_rad, sp.pitch_rad, ref.yaw_rad), sp.thrust_n, thrust_normalized,
            tuple(ch.disturbance_estimate for ch in channels),
            tuple((ch.kp / n[0], ch.kd / n[1], ch.ki / n[2]) for ch, n in zip(channels, nominals)),
            mission_phase == "mission"))
        pub = self.publisher
        if pub is None:
            return
        t_s = self.vehicle_time_s
        pub.publish(companion_key(sysid, "tracking"), _tracking_record, t_s, state.position_ned_m,
                    ref.position_ned_m, ref.velocity_ned_m_s, mission_phase)
        pub.publish(companion_key(sysid, "gains"), _gains_record, t_s, channels, nominals)
        pub.publish(companion_key(sysid, "observer"), _observer_record, t_s, channels)

    def setpoint(self, sysid: int, q_nb: Sequence[float], thrust_normalized: float,
                 rates_frd_rad_s: Sequence[float], control: str) -> None:
        if self.publisher is not None:
            self.publisher.publish(companion_key(sysid, "setpoint"), _setpoint_record, self.vehicle_time_s, q_nb,
                                   thrust_normalized, rates_frd_rad_s, control)

    def status(self, sysid: int, phase: str, custom_mode: int | None, armed: bool, setpoints_sent: int,
               retransmits: int, invalid_input_events: int) -> None:
        if self.publisher is not None:
            self.publisher.publish(companion_key(sysid, "status"), _status_record, self.vehicle_time_s, phase,
                                   custom_mode, armed, setpoints_sent, retransmits, invalid_input_events)

    def identified(self, sysid: int, found: dict[str, float] | None, error: str | None) -> None:
        """What an identification flight found (or why it found nothing), on ``uav/<sysid>/companion/identified``."""
        if self.publisher is not None:
            record = {"schema": SCHEMA, "t_s": self.vehicle_time_s, "identified": found, "error": error}
            self.publisher.publish(companion_key(sysid, "identified"), record)

    def log(self) -> FlightLog | None:
        """The rows as arrays (None before any control step)."""
        if not self.rows:
            return None
        cols = dict(zip(ROW_FIELDS, zip(*self.rows)))
        arr = {name: np.asarray(col, dtype=bool if name == "in_mission" else float) for name, col in cols.items()}
        return FlightLog(t_s=arr["t_s"], vehicle_time_s=arr["vehicle_time_s"], position_ned_m=arr["position_ned_m"],
                         velocity_ned_m_s=arr["velocity_ned_m_s"], reference_ned_m=arr["reference_ned_m"],
                         euler_rad=arr["euler_rad"], reference_euler_rad=arr["reference_euler_rad"],
                         thrust_n=arr["thrust_cmd_n"], thrust_cmd_n=arr["thrust_cmd_n"],
                         thrust_normalized=arr["thrust_normalized"], xi_hat=arr["xi_hat"],
                         gains_rel=arr["gains_rel"], in_mission=arr["in_mission"])

    def close(self) -> None:
        self.tlog.close()


def _setpoint_record(t_s: float, q: Sequence[float], thrust_normalized: float, rates: Sequence[float],
                     control: str) -> dict[str, Any]:
    return {"schema": SCHEMA, "t_s": t_s, "q_nb": list(q), "thrust_normalized": thrust_normalized,
            "body_rate_ff_frd_rad_s": list(rates), "control": control}


def _tracking_record(t_s: float, pos: Sequence[float], ref: Sequence[float], ref_vel: Sequence[float],
                     phase: str) -> dict[str, Any]:
    err = [p - r for p, r in zip(pos, ref)]
    return {"schema": SCHEMA, "t_s": t_s, "position_ned_m": list(pos), "reference_ned_m": list(ref),
            "reference_velocity_ned_m_s": list(ref_vel), "error_ned_m": err,
            "error_norm_m": math.sqrt(sum(e * e for e in err)), "phase": phase}


def _gains_record(t_s: float, channels: Sequence[ChannelStatus], nominals: Sequence[Gains]) -> dict[str, Any]:
    return {"schema": SCHEMA, "t_s": t_s, **{
        a: {"kp_1_s2": st.kp, "kd_1_s": st.kd, "ki_1_s3": st.ki, "kp_rel": st.kp / n[0], "kd_rel": st.kd / n[1],
            "ki_rel": st.ki / n[2], "integral_m_s": st.integral, "adapting": bool(st.adapting)}
        for a, st, n in zip("xyz", channels, nominals)}}


def _observer_record(t_s: float, channels: Sequence[ChannelStatus]) -> dict[str, Any]:
    return {"schema": SCHEMA, "t_s": t_s, "xi_hat_ned_m_s2": [st.disturbance_estimate for st in channels],
            "rate_estimate_ned_m_s": [st.rate_estimate for st in channels]}


def _status_record(t_s: float, phase: str, custom_mode: int | None, armed: bool, setpoints_sent: int,
                   retransmits: int, invalid: int) -> dict[str, Any]:
    return {"schema": SCHEMA, "t_s": t_s, "phase": phase, "custom_mode": custom_mode, "armed": armed,
            "setpoints_sent": setpoints_sent, "setpoint_retransmits": retransmits, "invalid_input_events": invalid}

"""The SITL vehicle's MAVLink shell: sockets, telemetry streams, commands, pacing. The thin part.

Speaks like a PX4 autopilot (component 1) to any number of UDP endpoints at once (the PX4 personality
answers one partner on each, :meth:`MavlinkShell._lock_partner`); every COMMAND_LONG
and COMMAND_INT gets a COMMAND_ACK with an honest result; SET_ATTITUDE_TARGET goes to the autopilot in every
mode (PX4 takes it as its offboard signal in any mode and flies it in OFFBOARD, ArduCopter drops it outside
its guided modes, GUIDED_NOGPS and GUIDED: :meth:`sitl.autopilot.modes.Autopilot.on_setpoint`); telemetry rates
follow SET_MESSAGE_INTERVAL.
Malformed frames, bad CRCs, unknown ids, frames for another system and non-finite setpoints are counted and
dropped (:class:`ShellStats`).

Pacing (``speed``): ``1.0`` real time, ``N`` N× real time, or ``lockstep``: simulated time advances one
``lockstep_period_s`` per received setpoint (deterministic, as fast as the client answers) and falls
back to real time when no setpoint has stepped it for ``lockstep_fallback_s`` of wall time, so heartbeats and
the offboard-loss failsafe still run (counted while armed in OFFBOARD:
``ShellStats.realtime_fallback_offboard_s``, in ``sitl run --truth-summary``; such a flight is no longer
deterministic). A setpoint repeating the one that made the last step (the same nonzero ``time_boot_ms``)
does not step (:meth:`MavlinkShell._repeated`), nor does it hold the fallback off: a client that only
repeats has stopped hearing the vehicle, whose time runs on as a real vehicle's would. Before the first
setpoint, simulated time stands at its start (every lockstep flight begins at the same instant of its
scenario) while the links are sent the standing state at wall rate, so a client can connect. Every
timestamp on the wire is simulated time.
"""
from __future__ import annotations

import logging
import math
import select
import time
from dataclasses import dataclass, field

from mavlink_bridge.common.frames import euler_from_quat
from mavlink_bridge.mavlink.endpoints import Endpoint
from mavlink_bridge.mavlink.messages import heading_cdeg, ned_to_geodetic, sensor_bits
from mavlink_bridge.mavlink.modes import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MavCmd,
    MavResult,
)
from mavlink_bridge.mavlink.signing import Signing
from mavlink_bridge.mavlink.wire import Codec, mavlink
from mavlink_bridge.telemetry.keys import SCHEMA, truth_key
from sitl.autopilot.modes import Mode
from sitl.simulation import SimulatedVehicle

__all__ = ["MavlinkShell", "ShellStats", "DEFAULT_RATES_HZ", "LOCKSTEP", "whole_ms"]

log = logging.getLogger("sitl")
LOCKSTEP = "lockstep"
MAX_INTERVAL_US = 10e6  # SET_MESSAGE_INTERVAL: at most a message every 10 s ...
MIN_INTERVAL_US = 2000.0  # ... and at most 500 Hz (the autopilot's own rate)
MAX_DATAGRAM = 1200  # bytes: below a typical Ethernet MTU when a link leaves loopback
M = mavlink

DEFAULT_RATES_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,  # PX4 personality (PX4's onboard mode streams it)
    M.MAVLINK_MSG_ID_SCALED_IMU: 10.0,  # ArduPilot personality (its RAW_SENSORS stream group)
}


WRITE_MESSAGES = frozenset({"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                            "SET_MODE", "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
                            "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "SET_GPS_GLOBAL_ORIGIN"})
"""Messages that change the vehicle, besides commands (an untrusted system's are dropped)."""


_POSITION = (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
_EXTRA1 = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
_EXTENDED_STATUS = (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_BATTERY_STATUS)
ARDUPILOT_STREAM_GROUPS = {
    M.MAV_DATA_STREAM_ALL: (*_POSITION, *_EXTRA1, *_EXTENDED_STATUS, M.MAVLINK_MSG_ID_SCALED_IMU,
                            M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_ATTITUDE_TARGET),
    M.MAV_DATA_STREAM_RAW_SENSORS: (M.MAVLINK_MSG_ID_SCALED_IMU,),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: _EXTENDED_STATUS,
    M.MAV_DATA_STREAM_POSITION: _POSITION,
    M.MAV_DATA_STREAM_EXTRA1: _EXTRA1,
}
"""REQUEST_DATA_STREAM groups, as ArduPilot's SRx_ groups hold them (POSITION, EXTRA1 for the attitude,
EXTENDED_STATUS, RAW_SENSORS), for the messages this SITL sends."""
LOCKSTEP_IDLE_PERIOD_S = 0.05
"""Lockstep, before the first setpoint: how often (wall) the links are sent the vehicle's standing state."""
MAX_TIMESYNC_PENDING = 64
STANDARD_GRAVITY_M_S2 = 9.80665
"""1 g, the unit of MAVLink's mG (SCALED_IMU)."""


def whole_ms(t_s: float) -> int:
    """A simulated time (s) as MAVLink's ``time_boot_ms``, rounded: the simulator's clock is a float sum of
    autopilot periods, and ``int()`` truncated it 1 ms early (at 500 Hz from 2.014 s on, a few stamps per
    10⁴, each giving the companion a 9 ms then an 11 ms control period)."""
    return round(t_s * 1000.0)


@dataclass
class ShellStats:
    """What the shell dropped and why, beside the codec's frame-level counters."""

    foreign_target: int = 0
    untrusted: int = 0
    forwarded: int = 0  # frames routed to the other links (ArduPilot personality)
    bad_setpoints: int = 0
    setpoints: int = 0
    commands: int = 0
    lockstep_steps: int = 0
    lockstep_repeats: int = 0  # lockstep: setpoints that repeated the one that made the last step (not stepped)
    realtime_fallbacks: int = 0  # lockstep: times the setpoints stopped for the fallback, armed in OFFBOARD ...
    realtime_fallback_offboard_s: float = 0.0  # ... and the simulated time it flew so in real time (s)
    realtime_fallback_s: float = 0.0  # lockstep: simulated time run in real time between steps, any mode (s)
    by_type: dict[str, int] = field(default_factory=dict)


def _truth_record(t_s, x, q, euler, rates, wrench, mass, rotors) -> dict:
    """The simulator's ground truth and the disturbance it applied (for evaluation only)."""
    return {"schema": SCHEMA, "t_s": t_s, "position_ned_m": list(x[:3]), "velocity_ned_m_s": list(x[3:6]),
            "q_nb": list(q), "euler_rad": list(euler), "angular_velocity_frd_rad_s": list(rates),
            "disturbance_force_ned_n": list(wrench[:3]), "disturbance_torque_n_m": list(wrench[3:]),
            "mass_kg": mass, "rotor_speed_rad_s": list(rotors)}


class MavlinkShell:
    """The MAVLink face of a :class:`SimulatedVehicle` (module docstring).

    Parameters
    ----------
    sim : SimulatedVehicle
    endpoints : list of Endpoint
        UDP and TCP; each stream (TCP) endpoint has its own decoder, so partial frames survive.
    system_id : int
    speed : float or "lockstep"
    lockstep_period_s : float
        Simulated time per received setpoint in lockstep.
    signing_key : bytes or None
        With a key, unsigned or wrongly signed frames are dropped and counted (timestamps in memory).
    signing : Signing or None
        The signing state instead, shared by every codec (persisted timestamps: a replay from an
        earlier run is rejected); saved with the link statistics and at :meth:`close`.
    trusted_sysids : set of int or None
        Without signing, the systems that may command the vehicle (setpoints, commands, mode, parameters,
        message rates); every other system may only read (telemetry, parameters, REQUEST_MESSAGE, PING).
        None, the default, trusts every system, as PX4 does: its MavlinkReceiver checks a command's target
        (``evaluate_target_ok`` in src/modules/mavlink/mavlink_receiver.cpp), never its sender (MAVLink
        itself authenticates nothing; signing does). Untrusted writes are counted and dropped; a
        command is answered DENIED.
    """

    def __init__(self, sim: SimulatedVehicle, endpoints: list[Endpoint], system_id: int = 1,
                 speed: float | str = 1.0, lockstep_period_s: float = 0.01, lockstep_fallback_s: float = 0.2,
                 signing_key: bytes | None = None, stats_period_s: float = 10.0, telemetry=None,
                 truth_rate_hz: float = 50.0, signing: Signing | None = None,
                 trusted_sysids: frozenset[int] | None = None) -> None:
        self.sim = sim
        self.trusted = trusted_sysids
        self.endpoints = endpoints
        self.sysid = system_id
        if signing is None and signing_key is not None:
            signing = Signing(signing_key)
        self.signing = signing
        self.codec = Codec(system_id, 1, signing=signing)
        # a byte stream keeps partial frames between chunks: its own decoder, never reset by a datagram
        self._stream_codecs = {id(ep): Codec(system_id, 1, signing=signing) for ep in endpoints if ep.stream}
        self.stats = ShellStats()
        self.speed = speed
        self.lockstep = speed == LOCKSTEP
        self.lockstep_period_s = lockstep_period_s
        self.lockstep_fallback_s = lockstep_fallback_s
        # message rates per link, as PX4 keeps them per MAVLink instance: a ground station that asks for
        # 2 Hz on its port does not slow the companion's 100 Hz on another
        # ArduPilot sends a link nothing but its HEARTBEAT until asked (SRx_ parameters at 0, as a companion
        # port is set up; https://ardupilot.org/dev/docs/mavlink-requesting-data.html); PX4 streams a set
        px4 = sim.autopilot.px4
        self._streams = {id(ep): ({mid: (1.0 / hz if px4 or mid == M.MAVLINK_MSG_ID_HEARTBEAT else -1.0)
                                   for mid, hz in DEFAULT_RATES_HZ.items()},
                                  {mid: 0.0 for mid in DEFAULT_RATES_HZ}) for ep in endpoints}
        self._wall0 = time.monotonic()
        self._sim0 = 0.0
        self._last_step_wall = -math.inf  # lockstep: when a setpoint last stepped the vehicle (wall clock)
        self._fallback_pending_s = 0.0  # lockstep: real-time run since the last step (s), counted if one follows
        self._fell_back = False  # lockstep: in a real-time fallback since the last step
        self._stats_period = stats_period_s
        self._stats_next = time.monotonic() + stats_period_s
        self._last_dropped = 0
        self._mode_seen = (sim.autopilot.armed, sim.autopilot.mode)
        self.telemetry = telemetry  # a TelemetryPublisher for the ground truth, or None
        self._meas_t = -1.0
        self._echoed_setpoint_t: float | None = None  # arrival time of the setpoint the last ATTITUDE_TARGET echoed
        self._imu_t, self._imu_f = -1.0, (0.0, 0.0, 0.0)
        self._timesync: list = []  # (due, ts1, endpoint): replies waiting out the link's round trip
        self._partnered: set[int] = set()  # PX4: id() of the endpoints routed to their one partner
        self._stepped_on_ms = 0  # lockstep: time_boot_ms of the setpoint that made the last step
        self._ms_per_step = lockstep_period_s >= 1e-3  # every instant has a time_boot_ms of its own
        self._idle_next = self._idle_hb_next = 0.0  # lockstep, before the first setpoint (wall clock)
        self._meas = sim.measured()
        self._truth_period = 1.0 / truth_rate_hz
        self._truth_next = 0.0

    # -- sending ----------------------------------------------------------------------------------

    def _time_boot_ms(self) -> int:
        return whole_ms(self.sim.t)

    def _time_usec(self) -> int:
        """The simulated time in whole µs (``time_usec``), rounded as :func:`whole_ms` rounds the ms."""
        return round(self.sim.t * 1e6)

    def send(self, msg, endpoint: Endpoint | None = None) -> None:
        data = self.codec.encode(msg)
        for ep in ([endpoint] if endpoint is not None else self.endpoints):
            ep.send(data, self.codec.stats)

    def _build(self, mid: int):
        sim, ap, mav = self.sim, self.sim.autopilot, self.codec.mav
        tb = self._time_boot_ms()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
            autopilot = M.MAV_AUTOPILOT_PX4 if ap.px4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
            status = M.MAV_STATE_CRITICAL if ap.failsafe else (M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY)
            return mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, autopilot, base, ap.custom_mode(), status)
        if self._meas_t != sim.t:  # one measurement (and one noise draw) per simulated instant
            self._meas_t, self._meas = sim.t, sim.measured()
        pos, vel, q, rates = self._meas
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            r, p, y = euler_from_quat(q)
            return mav.attitude_encode(tb, r, p, y, *rates)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return mav.attitude_quaternion_encode(tb, *q, *rates)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.local_position_ned_encode(tb, *pos, *vel)
        c = ap.config
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = ned_to_geodetic(c.home_lat_deg, c.home_lon_deg, c.home_alt_m, pos)
            return mav.global_position_int_encode(tb, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                  int(-pos[2] * 1000), int(vel[0] * 100), int(vel[1] * 100),
                                                  int(vel[2] * 100), heading_cdeg(q))
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            return mav.home_position_encode(int(c.home_lat_deg * 1e7), int(c.home_lon_deg * 1e7),
                                            int(c.home_alt_m * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                            0.0, 0.0, 0.0, self._time_usec())
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            present, enabled, health = sensor_bits(ap.prearm_failure(sim.t) is None or ap.armed)
            if not ap.px4:  # ArduPilot: the geofence healthy unless breached, fence or none (GCS_Common.cpp,
                health |= M.MAV_SYS_STATUS_GEOFENCE  # update_sensor_status_flags: !fence->sys_status_failed())
            drops = min(self.frames_dropped() + self.stats.foreign_target + self.stats.bad_setpoints
                        + self.stats.untrusted, 65535)
            return mav.sys_status_encode(present, enabled, health, 500, 16200, -1, 90, 0, drops, 0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, ap.landed_state)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            if ap.px4 and ap.mode is Mode.OFFBOARD:
                # PX4 streams ATTITUDE_TARGET on an update of vehicle_attitude_setpoint (streams/
                # ATTITUDE_TARGET.hpp), which in OFFBOARD only a SET_ATTITUDE_TARGET received publishes
                # (mavlink_receiver.cpp): without a new setpoint, none (a stale one would read as another's)
                published = ap.published_at
                if published is None or published == self._echoed_setpoint_t or ap.setpoint.rates_only:
                    return None  # a rates-only setpoint publishes a vehicle_rates_setpoint, no attitude setpoint
                self._echoed_setpoint_t = published
            q_sp, thrust = ap.attitude_target
            if ap.px4:  # its body rates: the latest vehicle_rates_setpoint, the rate loop's (ATTITUDE_TARGET.hpp)
                rates = ap.loops.rate_setpoint_frd_rad_s
            else:  # get_throttle_in() and get_attitude_target_ang_vel() (GCS_MAVLINK_Copter::send_attitude_target)
                thrust, rates = ap.throttle_in, ap.target_rates_frd_rad_s
            # type_mask 0 from both ("ignore nothing": ArduCopter; a zeroed message: PX4)
            return mav.attitude_target_encode(tb, 0, list(q_sp), rates[0], rates[1], rates[2], thrust)
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return mav.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500,
                                             [4050] * 4 + [65535] * 6, -1, -1, -1, 90)
        if mid in (M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_SCALED_IMU):
            return self._imu(mid, tb, rates)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | \
                M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            return mav.autopilot_version_encode(caps, 0x010E0000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)
        return None

    def send_due(self) -> None:
        """Send every stream whose interval has elapsed in simulated time. The frames due at one instant
        travel together, packed into datagrams of at most ``MAX_DATAGRAM`` bytes (MAVLink over UDP allows
        several frames per datagram; it halves the wake-ups a lockstep client pays per step)."""
        t = self.sim.t
        built: dict[int, bytes | None] = {}
        for ep in self.endpoints:
            intervals, next_due = self._streams[id(ep)]
            frames: list[bytes] = []
            for mid, interval in intervals.items():
                if interval <= 0.0 or t + 1e-9 < next_due[mid]:
                    continue
                nxt = next_due[mid] + interval
                next_due[mid] = nxt if nxt > t else t + interval
                if mid not in built:  # one frame per message and instant, whichever links it goes to
                    msg = self._build(mid)
                    built[mid] = self.codec.encode(msg) if msg is not None else None
                frame = built[mid]
                if frame is not None:
                    frames.append(frame)
            batch = b""
            for frame in frames:
                if batch and len(batch) + len(frame) > MAX_DATAGRAM:
                    ep.send(batch, self.codec.stats)
                    batch = b""
                batch += frame
            if batch:
                ep.send(batch, self.codec.stats)

    def _imu(self, mid: int, tb: int, rates):
        """The accelerometer (the specific force, FRD, with the scenario's bias and noise) and the gyro:
        HIGHRES_IMU in m/s² for the PX4 personality, SCALED_IMU in mG and mrad/s for ArduPilot's. One
        reading per simulated instant, shared by every link."""
        sim, mav = self.sim, self.codec.mav
        if (mid == M.MAVLINK_MSG_ID_HIGHRES_IMU) != sim.autopilot.px4:
            return None  # each personality sends its own autopilot's message
        if self._imu_t != sim.t:
            self._imu_t, self._imu_f = sim.t, sim.noise.accelerometer(sim.measured_specific_force())
        fx, fy, fz = self._imu_f
        if mid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            return mav.highres_imu_encode(self._time_usec(), fx, fy, fz, *rates, 0.0, 0.0, 0.0, 1013.25, 0.0, 0.0,
                                          25.0, 0b111111)
        mg = 1000.0 / STANDARD_GRAVITY_M_S2

        def i16(x: float) -> int:
            return max(-32768, min(32767, int(round(x))))
        return mav.scaled_imu_encode(tb, i16(fx * mg), i16(fy * mg), i16(fz * mg), i16(rates[0] * 1000),
                                     i16(rates[1] * 1000), i16(rates[2] * 1000), 0, 0, 0, 2500)

    def _flush_events(self) -> None:
        ap = self.sim.autopilot
        for severity, text in ap.events:
            log.info("%s", text)
            self.send(self.codec.mav.statustext_encode(severity, text[:50].encode()))
        ap.events.clear()

    def frames_dropped(self) -> int:
        """Frames dropped by every decoder (bad CRC, unknown id, malformed, signature)."""
        return self.codec.stats.dropped + sum(c.stats.dropped for c in self._stream_codecs.values())

    # -- receiving --------------------------------------------------------------------------------

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, 1):
            self.stats.foreign_target += 1
            return False
        return True

    def handle(self, msg, endpoint: Endpoint, addr) -> None:
        """Dispatch one received message."""
        kind = msg.get_type()
        by = self.stats.by_type
        by[kind] = by.get(kind, 0) + 1
        mav = self.codec.mav
        if self.trusted is not None and msg.get_srcSystem() not in self.trusted and self._writes(msg, kind):
            self.stats.untrusted += 1
            if kind in ("COMMAND_LONG", "COMMAND_INT") and self._for_us(msg):
                self.send(mav.command_ack_encode(msg.command, MavResult.DENIED, 0, 0, msg.get_srcSystem(),
                                                 msg.get_srcComponent()), endpoint)
            return
        if kind == "SET_ATTITUDE_TARGET":
            if not self._for_us(msg):
                return
            ok = self.sim.submit_setpoint(self.sim.t, tuple(msg.q), msg.thrust,
                                                (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
                                                msg.type_mask)
            if not ok:
                self.stats.bad_setpoints += 1
                return
            self.stats.setpoints += 1
            if self.lockstep:
                if msg.time_boot_ms != 0 and msg.time_boot_ms == self._stepped_on_ms and self._ms_per_step:
                    self._repeated(endpoint)
                    return
                self._last_step_wall = time.monotonic()
                self._stepped_on_ms = msg.time_boot_ms
                self.stats.realtime_fallback_s += self._fallback_pending_s  # the flight went on after it
                self._fallback_pending_s = 0.0
                self.sim.advance(self.lockstep_period_s)
                self.stats.lockstep_steps += 1
                self._after_advance()
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg):
                return
            self.stats.commands += 1
            self._command(msg, kind, endpoint)
        elif kind == "PING":
            if msg.target_system == 0:
                self.send(
                    mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()), endpoint
                )
        elif kind == "TIMESYNC":
            # PX4 answers a request (tc1 = 0) on receipt, tc1 its own time in ns, ts1 echoed
            # (src/modules/mavlink/mavlink_timesync.cpp, MavlinkTimesync::handle_message), so what a client
            # measures is the link: here the transport's delays, in simulated time
            if msg.tc1 == 0:
                tr = self.sim.transport
                self._timesync.append((self.sim.t + tr.round_trip_s, msg.ts1, endpoint))
                del self._timesync[:-MAX_TIMESYNC_PENDING]
                self._answer_timesync()
        elif kind in ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"):
            if self._for_us(msg):
                self._param(msg, kind, endpoint)
        elif kind == "REQUEST_DATA_STREAM" and not self.sim.autopilot.px4:
            if self._for_us(msg):
                self._data_stream(msg, endpoint)

    def _data_stream(self, msg, endpoint: Endpoint) -> None:
        """ArduPilot's REQUEST_DATA_STREAM: a group of messages on this link at ``req_message_rate`` Hz
        (``start_stop`` 0 stops it; at most 50 Hz)."""
        group = ARDUPILOT_STREAM_GROUPS.get(int(msg.req_stream_id))
        if group is None:
            return
        hz = min(max(float(msg.req_message_rate), 0.0), 50.0)
        intervals, next_due = self._streams[id(endpoint)]
        for mid in group:
            intervals[mid] = 1.0 / hz if msg.start_stop and hz > 0.0 else -1.0
            next_due[mid] = self.sim.t

    @staticmethod
    def _writes(msg, kind: str) -> bool:
        """Whether ``msg`` changes the vehicle or its link (reads: telemetry requests, PING, TIMESYNC)."""
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return msg.command not in (MavCmd.REQUEST_MESSAGE, MavCmd.REQUEST_AUTOPILOT_CAPABILITIES)
        return kind in WRITE_MESSAGES

    def _command(self, msg, kind: str, endpoint: Endpoint) -> None:
        cmd = msg.command
        if kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        follow = None
        text = ""
        if cmd == MavCmd.SET_MESSAGE_INTERVAL:
            mid, interval_us = int(params[0]) if math.isfinite(params[0]) else -1, params[1]
            if mid not in DEFAULT_RATES_HZ:
                result = MavResult.UNSUPPORTED
            elif not math.isfinite(interval_us) or interval_us < -1 or interval_us > MAX_INTERVAL_US or (
                    0 < interval_us < MIN_INTERVAL_US):
                result, text = MavResult.DENIED, (f"interval {interval_us:.3g} us: must be -1, 0 or "
                                                  f"{MIN_INTERVAL_US:.0f}-{MAX_INTERVAL_US:.0f} us")
            elif mid == M.MAVLINK_MSG_ID_HEARTBEAT and interval_us == -1:
                result, text = MavResult.DENIED, "HEARTBEAT cannot be switched off"
            else:
                intervals, next_due = self._streams[id(endpoint)]
                intervals[mid] = (-1.0 if interval_us == -1 else
                                  1.0 / DEFAULT_RATES_HZ[mid] if interval_us == 0 else interval_us * 1e-6)
                next_due[mid] = self.sim.t
                result = MavResult.ACCEPTED
        elif cmd in (MavCmd.REQUEST_MESSAGE, MavCmd.REQUEST_AUTOPILOT_CAPABILITIES):
            mid = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == MavCmd.REQUEST_AUTOPILOT_CAPABILITIES else (
                int(params[0]) if math.isfinite(params[0]) else -1)
            follow = self._build(mid) if mid >= 0 else None
            result = MavResult.ACCEPTED if follow is not None else MavResult.UNSUPPORTED
        else:
            res = self.sim.autopilot.command(self.sim.t, cmd, params)
            result, text = MavResult(res.result), res.text
        if text and result != MavResult.ACCEPTED:  # the reason first, so it is there when the ACK is
            self.send(self.codec.mav.statustext_encode(M.MAV_SEVERITY_WARNING, text[:50].encode()), endpoint)
            log.info("%s", text)
        self.send(self.codec.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
                  endpoint)
        if follow is not None:
            self.send(follow, endpoint)
        self._flush_events()

    def _param_value(self, name: str, index: int):
        value = self.sim.autopilot.params[name]
        ptype = M.MAV_PARAM_TYPE_INT32 if name == "GUID_OPTIONS" else M.MAV_PARAM_TYPE_REAL32
        return self.codec.mav.param_value_encode(name.encode(), value, ptype, len(self.sim.autopilot.params), index)

    def _param(self, msg, kind: str, endpoint: Endpoint) -> None:
        names = list(self.sim.autopilot.params)
        if kind == "PARAM_REQUEST_LIST":
            for i, n in enumerate(names):
                self.send(self._param_value(n, i), endpoint)
            return
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else str(msg.param_id)
        pid = pid.rstrip("\x00")
        if kind == "PARAM_SET":
            refused = self.sim.autopilot.set_param(pid, msg.param_value)
            if refused is not None:  # the reason, then the value it keeps (PX4 answers a PARAM_SET so)
                self.send(self.codec.mav.statustext_encode(M.MAV_SEVERITY_WARNING, refused[:50].encode()), endpoint)
            if pid in names:
                self.send(self._param_value(pid, names.index(pid)), endpoint)
            return
        if msg.param_index >= 0 and msg.param_index < len(names) and not pid:
            pid = names[msg.param_index]
        if pid in names:
            self.send(self._param_value(pid, names.index(pid)), endpoint)

    # -- the loop ---------------------------------------------------------------------------------

    def _repeated(self, endpoint: Endpoint) -> None:
        """Lockstep: a setpoint stamped (``time_boot_ms``, nonzero) like the one that made the last step is a
        repeat of it, not the answer to the present instant: a client that heard nothing for a while resends
        its last setpoint (the companion after 40 ms of wall time, lest a lost setpoint stall the vehicle).
        Stepping on it too put a second setpoint in flight for good: from then on each setpoint met the vehicle
        one period later than the telemetry it answered (every TIMESYNC sample one period long, and the
        flight itself one period slower), whenever the machine was loaded enough to stall a process 40 ms. A
        repeat is applied (the same setpoint) but does not step; the present instant's position and attitude
        go to its sender again, from the measurement already made at this instant, in case the repeat
        came because they were lost. A client that stamps nothing (0) steps on every setpoint, and so does every
        client when the period is under 1 ms (two instants can share a time_boot_ms).

        Nor does a repeat keep the vehicle in lockstep: only a step holds off the real-time fallback. A client
        that repeats for ``lockstep_fallback_s`` (0.2 s, five of the companion's resends) has not heard the
        vehicle's telemetry for that long (a downlink lost, positions dark); a real vehicle's time does not
        stand then, and it flies what the setpoints carry (the companion's stale-telemetry hold) at the speed of
        the wall. Holding off the fallback on repeats stood the vehicle's clock still through the blackout: the
        hold the companion timed on its own clock was never flown, and its LAND asked at the end of it began
        where the hold had."""
        self.stats.lockstep_repeats += 1
        intervals, _ = self._streams[id(endpoint)]
        for mid in (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            msg = self._build(mid) if intervals.get(mid, -1.0) > 0.0 else None
            if msg is not None:
                self.send(msg, endpoint)

    def _answer_timesync(self) -> None:
        due = [x for x in self._timesync if x[0] <= self.sim.t + 1e-9]
        if not due:
            return
        self._timesync = [x for x in self._timesync if x[0] > self.sim.t + 1e-9]
        for _, ts1, endpoint in due:
            self.send(self.codec.mav.timesync_encode(int(self.sim.t * 1e9), ts1), endpoint)

    def _after_advance(self) -> None:
        # the instant's telemetry first, then the TIMESYNC replies due at it: a client that reads its clock
        # off the telemetry (a lockstep companion) then reads the reply at the instant it was answered, not
        # one period early (the round trip of a delayed link measured 10 ms short at 100 Hz)
        self.send_due()
        self._answer_timesync()
        if self.telemetry is not None and self.sim.t >= self._truth_next:
            self._truth_next = self.sim.t + self._truth_period
            p = self.sim.plant
            q, euler, rates = p.attitude()
            self.telemetry.publish(truth_key(self.sysid), _truth_record, self.sim.t, tuple(p.x[:6]), q, euler, rates,
                                   p.disturbance, p.mass_kg, tuple(p.rotors))
        self._flush_events()
        ap = self.sim.autopilot
        seen = (ap.armed, ap.mode)
        if seen != self._mode_seen:
            log.info("mode %s, %s", ap.mode.value, "armed" if ap.armed else "disarmed")
            self._mode_seen = seen

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for datagrams and handle all that arrived."""
        socks = [s for ep in self.endpoints for s in ep.selectables()]
        ready, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        for ep in self.endpoints:
            if not any(s in ready for s in ep.selectables()):
                continue
            codec = self._stream_codecs.get(id(ep), self.codec)
            for data, addr in ep.recv():
                if self.sim.autopilot.px4 and id(ep) not in self._partnered:
                    self._lock_partner(ep, addr)
                for msg in codec.decode(data, ep.stream):
                    self._route(msg, ep)
                    self.handle(msg, ep, addr)

    def _lock_partner(self, ep: Endpoint, addr: tuple[str, int]) -> None:
        """The PX4 personality answers one partner per link: the sender of the first datagram it reads, for
        good. PX4's MavlinkReceiver does this on UDP (``receive_thread`` in src/modules/mavlink/
        mavlink_receiver.cpp): its instance starts out sending to localhost at its remote port, takes the
        source of the first datagram as its partner (at once while that address is localhost, as in SITL;
        otherwise after 3 s), logs "partner IP", and from then on sends to that address alone, while it
        still handles what any other source sends it. So a second client on the same port can command
        the vehicle, and its COMMAND_ACK goes to the partner. On a ``udpout`` link the partner is the address
        it sends to as long as the client answers from it (PX4's preset, replaced the same way); TCP and memory
        links have one peer and ignore the route."""
        self._partnered.add(id(ep))
        ep.route_to(addr)
        log.info("partner %s:%d", addr[0], addr[1])

    def _route(self, msg, source: Endpoint) -> None:
        """The ArduPilot personality routes between its links, as ArduPilot's MAVLink_routing does
        (``libraries/GCS_MAVLink/MAVLink_routing.cpp``): a message from another system that is broadcast
        (a ground station's HEARTBEAT) or meant for another system goes out on every other link, as it
        came (its own sender, sequence and signature). PX4 does not forward between its instances unless
        MAV_X_FORWARD is set, and its personality here does not."""
        if self.sim.autopilot.px4 or len(self.endpoints) < 2 or msg.get_srcSystem() == self.sysid:
            return
        if getattr(msg, "target_system", 0) == self.sysid:
            return  # ours alone
        frame = bytes(msg.get_msgbuf())
        for ep in self.endpoints:
            if ep is not source:
                ep.send(frame, self.codec.stats)
                self.stats.forwarded += 1

    def _pace(self) -> None:
        now = time.monotonic()
        if self.lockstep and self.stats.setpoints == 0:
            # before the first setpoint, simulated time stays at its start (a lockstep flight begins at the
            # same instant of the scenario however long the client took to come), and what the links are
            # sent is repeated at wall rate so that a client can connect and ask for its streams
            if now >= self._idle_next:
                self._idle_next = now + LOCKSTEP_IDLE_PERIOD_S
                self._send_idle(now)
            return
        falling_back = False
        if self.lockstep:
            if now - self._last_step_wall < self.lockstep_fallback_s:
                self._wall0, self._sim0 = now, self.sim.t  # setpoints drive time; keep the anchor fresh
                self._fell_back = False
                return
            target = self._sim0 + (now - self._wall0)  # they stopped: real time from the anchor
            ap = self.sim.autopilot
            falling_back = ap.armed and ap.flies_setpoints  # flown by a client no longer driving it
        else:
            target = self._sim0 + (now - self._wall0) * float(self.speed)
        if target > self.sim.t:
            t_before = self.sim.t
            self.sim.advance(target - self.sim.t)
            if self.lockstep:  # counted once a step follows it (not the run-out after the client's last)
                self._fallback_pending_s += self.sim.t - t_before
            if falling_back:
                self.stats.realtime_fallbacks += not self._fell_back
                self.stats.realtime_fallback_offboard_s += self.sim.t - t_before
                self._fell_back = True
            self._after_advance()

    def _send_idle(self, now: float) -> None:
        """Every enabled stream of each link once (the HEARTBEAT once a wall second), time standing still."""
        hb_due = now >= self._idle_hb_next
        if hb_due:
            self._idle_hb_next = now + 1.0
        for ep in self.endpoints:
            intervals, _ = self._streams[id(ep)]
            for mid, interval in intervals.items():
                if interval <= 0.0 or (mid == M.MAVLINK_MSG_ID_HEARTBEAT and not hb_due):
                    continue
                msg = self._build(mid)
                if msg is not None:
                    self.send(msg, ep)

    def _report_stats(self) -> None:
        now = time.monotonic()
        if now < self._stats_next:
            return
        self._stats_next = now + self._stats_period
        self._save_signing()
        dropped = self.frames_dropped() + self.stats.foreign_target + self.stats.bad_setpoints + self.stats.untrusted
        if dropped != self._last_dropped:
            log.warning("link: %s; foreign target %d, bad setpoints %d, untrusted %d", self.codec.stats.summary(),
                        self.stats.foreign_target, self.stats.bad_setpoints, self.stats.untrusted)
            self._last_dropped = dropped

    def run(self, stop=lambda: False, wall_timeout_s: float = math.inf) -> None:
        """Serve until ``stop()`` is true or ``wall_timeout_s`` has passed."""
        t_end = time.monotonic() + wall_timeout_s
        self._wall0, self._sim0 = time.monotonic(), self.sim.t
        self.send_due()
        while not stop() and time.monotonic() < t_end:
            self.poll(0.002)
            self._pace()
            self._report_stats()
        log.info("link at exit: %s; foreign target %d, bad setpoints %d", self.codec.stats.summary(),
                 self.stats.foreign_target, self.stats.bad_setpoints)

    def _save_signing(self) -> None:
        if self.signing is None:
            return
        try:
            self.signing.save()
        except OSError as exc:
            log.warning("signing: cannot save the timestamps to %s: %s", self.signing.state_file, exc.strerror)

    def close(self) -> None:
        self._save_signing()
        for ep in self.endpoints:
            ep.close()

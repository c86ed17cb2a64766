"""The vehicle as its telemetry tells it: the message cache, the clocks of what arrived, the profile.

:class:`VehicleTelemetry` takes the decoded messages of each tick and keeps the newest HEARTBEAT,
LOCAL_POSITION_NED (NED position and velocity), ATTITUDE_QUATERNION (``q_nb`` and FRD body rates) and
EXTENDED_SYS_STATE (landed state, believed near the ground alone) *of one vehicle*, and passes its
ATTITUDE_TARGETs (the setpoint it flies) to the loop's :mod:`~companion.flight.echo`: it locks on at the
first autopilot HEARTBEAT (component 1) and counts everything from other systems or components as
foreign, never letting it change the flight. A position that is not finite or not reachable from the
last accepted one (beyond 3 g of acceleration, 60 m/s, 10 km), or an attitude that is not a unit
quaternion, is counted and dropped (the last good one stays): nothing non-finite or impossible reaches
the controller, and a sensor that keeps failing goes stale, which hands the vehicle to its own LAND. From
the cache it builds the offboard machine's :class:`~companion.flight.offboard.VehicleView` and the
controller's :class:`~companion.control.VehicleState`. No sockets: the loop feeds it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from companion.control import VehicleState
from companion.flight.offboard import NEAR_GROUND_M, VehicleView
from companion.flight.profiles import AUTOPILOT_PROFILES, Profile, profile_for
from mavlink_bridge.common.frames import euler_from_quat, is_unit_quaternion
from mavlink_bridge.mavlink.modes import MAV_MODE_FLAG_SAFETY_ARMED, LandedState, MavType

__all__ = ["VehicleTelemetry", "FlightError", "AUTOPILOT_COMPONENT"]

AUTOPILOT_COMPONENT = 1
"""MAV_COMP_ID_AUTOPILOT1: the component whose HEARTBEAT is the vehicle's."""


MAX_RANGE_M = 10_000.0  # |position| beyond this is not a local position of a quadrotor flight
MAX_SPEED_M_S = 60.0
MAX_ACCEL_M_S2 = 30.0  # 3 g: what no quadrotor of the zoo reaches
JUMP_MARGIN_M = 0.5
MAX_CLOCK_STEP_MS = 1000  # the most one frame moves the vehicle's clock on
MAX_SPECIFIC_FORCE_M_S2 = 16 * 9.80665  # ±16 g, the range of the IMUs flight controllers carry
IMU_FRESH_S = 0.1  # an accelerometer reading older than this is not the present
STANDARD_GRAVITY_M_S2 = 9.80665  # MAVLink's mG
MAX_PARAMS = 256


def _finite(*values: float) -> bool:
    return math.isfinite(sum(values))


class FlightError(RuntimeError):
    """A refusal before arming (a vehicle of another type, an autopilot with no profile): exit status 2."""


@dataclass
class TelemetryCounters:
    """What the telemetry view saw besides the vehicle's state."""

    mode_changes: int = 0
    heartbeats: int = 0  # the locked vehicle's HEARTBEATs accepted
    foreign_messages: int = 0  # from a system or component other than the locked vehicle's autopilot
    rejected_messages: int = 0  # the vehicle's, but not finite, not a rotation or not reachable: dropped
    implausible_run: int = 0  # positions rejected in a row (a failed sensor: the stale path hands over)


class VehicleTelemetry:
    """The newest state of the locked vehicle (module docstring).

    Parameters
    ----------
    profile : str
        ``auto`` (from the HEARTBEAT's autopilot type), ``px4`` or ``ardupilot``.
    """

    def __init__(self, profile: str = "auto") -> None:
        self.profile: Profile | None = None if profile == "auto" else profile_for(profile)
        self.system_id: int | None = None  # the locked vehicle
        self.heartbeat: Any = None
        self.position: Any = None   # LOCAL_POSITION_NED
        self.attitude: Any = None   # ATTITUDE_QUATERNION
        self.extended: Any = None   # EXTENDED_SYS_STATE
        self.specific_force_frd_m_s2: tuple[float, float, float] | None = None  # HIGHRES_IMU or SCALED_IMU
        self.imu_clock = -math.inf        # the loop clock's time of the newest accelerometer reading
        self.imu_samples = 0  # distinct instants read: a frame repeating the newest one's stamp is not counted
        self._imu_stamp_us = -1  # (a lockstep SITL repeats the standing instant at wall rate before its first step)
        self.params: dict[str, float] = {}  # PARAM_VALUEs of the vehicle (bounded: MAX_PARAMS names)
        self.heartbeat_clock = -math.inf  # the loop clock's time of the newest HEARTBEAT, s
        self.position_clock = -math.inf   # ... of the newest LOCAL_POSITION_NED
        self.attitude_clock = -math.inf   # ... of the newest ATTITUDE_QUATERNION accepted
        self.position_ms: int | None = None  # its time_boot_ms (the vehicle's clock)
        self.clock_ms: int | None = None  # the vehicle's clock from any of its time-stamped frames (below)
        self.counters = TelemetryCounters()
        self.address: Any = None  # the link address the locked vehicle's messages come from
        self.timesync_replies: list[tuple[int, float]] = []
        """The last :meth:`ingest`'s TIMESYNC replies of the vehicle: ``(ts1, clock_s)``, the stamp echoed and
        the vehicle's clock (s, :attr:`clock_s`) when the reply arrived, in arrival order (the frames before it
        in the tick moved that clock, those after it not)."""
        self.attitude_targets: list[tuple[tuple[float, float, float, float], float]] = []
        """The last :meth:`ingest`'s ATTITUDE_TARGETs of the vehicle, finite ones: ``(q, thrust)``, the setpoint
        it reports it flies (:mod:`companion.flight.echo`)."""

    def ingest(self, msgs: list[Any], now: float) -> bool:
        """Take a tick's messages (``now`` on the loop's clock, s); True when a newer position arrived.

        Raises :class:`FlightError` for a vehicle that is not a quadrotor or an autopilot with no profile,
        judged on its first HEARTBEAT: the vehicle is locked by system id, component, autopilot and MAV_TYPE,
        and a later heartbeat of its id that claims another autopilot or type is rejected and counted.
        """
        new_position = False
        self.timesync_replies = []
        self.attitude_targets = []
        for m in msgs:
            src, comp = m.get_srcSystem(), m.get_srcComponent()
            kind = m.get_type()
            if self.system_id is None:
                if kind != "HEARTBEAT" or comp != AUTOPILOT_COMPONENT:
                    continue  # nothing is the vehicle's before its autopilot spoke
                self._lock(m)
            if src != self.system_id or comp != AUTOPILOT_COMPONENT:
                self.counters.foreign_messages += 1
                continue
            self.address = getattr(m, "link_address", None)
            if kind == "HEARTBEAT":
                first = self.heartbeat
                if first is None and m.type != MavType.QUADROTOR:
                    raise FlightError(f"the vehicle is MAV_TYPE {m.type}, not a quadrotor: refusing to fly it")
                if first is not None and (m.type != first.type or m.autopilot != first.autopilot):
                    # the locked vehicle does not change what it is: a forged or corrupted heartbeat
                    self.counters.rejected_messages += 1
                    continue
                if self.heartbeat is not None and m.custom_mode != self.heartbeat.custom_mode:
                    self.counters.mode_changes += 1
                self.heartbeat = m
                self.counters.heartbeats += 1
                self.heartbeat_clock = now
            elif kind == "LOCAL_POSITION_NED":
                self._tick_clock(m.time_boot_ms)
                if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz) or not self._plausible(m):
                    self.counters.rejected_messages += 1
                    self.counters.implausible_run += 1
                elif self.position_ms is None or m.time_boot_ms > self.position_ms:
                    self.counters.implausible_run = 0
                    self.position = m
                    self.position_ms = m.time_boot_ms
                    self.position_clock = now
                    new_position = True
            elif kind == "ATTITUDE_QUATERNION":
                if is_unit_quaternion((m.q1, m.q2, m.q3, m.q4)) and _finite(m.rollspeed, m.pitchspeed, m.yawspeed):
                    if self.attitude is None or m.time_boot_ms >= self.attitude.time_boot_ms:
                        self.attitude = m  # one that comes late (a second path, a reordering link) is the past
                        self.attitude_clock = now
                    self._tick_clock(m.time_boot_ms)
                else:
                    self.counters.rejected_messages += 1
            elif kind == "EXTENDED_SYS_STATE":
                self.extended = m
                if m.landed_state == LandedState.ON_GROUND and not self._near_ground():
                    self.counters.rejected_messages += 1  # on the ground, it says, metres up: not believed
            elif kind == "ATTITUDE_TARGET":
                q = (m.q[0], m.q[1], m.q[2], m.q[3])
                if _finite(*q, m.thrust):
                    self.attitude_targets.append((q, m.thrust))
                else:
                    self.counters.rejected_messages += 1
            elif kind == "TIMESYNC":
                if m.tc1 != 0:  # a reply (a request has tc1 = 0)
                    self.timesync_replies.append((m.ts1, self.clock_s))
            elif kind == "PARAM_VALUE":
                name = str(m.param_id).rstrip("\x00")
                if math.isfinite(m.param_value) and (name in self.params or len(self.params) < MAX_PARAMS):
                    self.params[name] = float(m.param_value)
            elif kind in ("HIGHRES_IMU", "SCALED_IMU"):
                k = 1.0 if kind == "HIGHRES_IMU" else STANDARD_GRAVITY_M_S2 / 1000.0  # SCALED_IMU is in mG
                f = (m.xacc * k, m.yacc * k, m.zacc * k)
                if _finite(*f) and max(abs(x) for x in f) <= MAX_SPECIFIC_FORCE_M_S2:
                    stamp_us = int(m.time_usec) if kind == "HIGHRES_IMU" else int(m.time_boot_ms) * 1000
                    if stamp_us >= self._imu_stamp_us:  # a reading older than the one held is the past
                        self.specific_force_frd_m_s2, self.imu_clock = f, now
                        self.imu_samples += stamp_us > self._imu_stamp_us
                        self._imu_stamp_us = stamp_us
                else:
                    self.counters.rejected_messages += 1
        return new_position

    def _tick_clock(self, time_boot_ms: int) -> None:
        """The vehicle's clock runs on while its positions are rejected (a lockstep vehicle's time is what
        times the stale hold). Forward only, and at most ``MAX_CLOCK_STEP_MS`` per frame, so that a
        forged time can bring a timeout closer (the cautious side) but never stop or rewind the clock."""
        if self.clock_ms is None:
            self.clock_ms = time_boot_ms
        elif time_boot_ms > self.clock_ms:
            self.clock_ms = min(time_boot_ms, self.clock_ms + MAX_CLOCK_STEP_MS)

    @property
    def clock_s(self) -> float:
        """:attr:`clock_ms` in s (0 before any)."""
        return (self.clock_ms or 0) / 1000.0

    def _plausible(self, m: Any) -> bool:
        """A position a quadrotor can have reached from the last accepted one: within ``MAX_RANGE_M`` and
        ``MAX_SPEED_M_S``, and no further from the last state's extrapolation than ``MAX_ACCEL_M_S2`` allows
        (plus ``JUMP_MARGIN_M`` of estimator noise, plus the way to it: an impact stops a vehicle short of
        it); its velocity changed by no more than that acceleration allows, unless it slowed down (an
        impact decelerates far beyond 3 g); time must not go back."""
        if max(abs(m.x), abs(m.y), abs(m.z)) > MAX_RANGE_M or max(abs(m.vx), abs(m.vy), abs(m.vz)) > MAX_SPEED_M_S:
            return False
        p = self.position
        if p is None:
            return True
        dt = (m.time_boot_ms - p.time_boot_ms) / 1000.0
        if dt < 0.0:
            return False
        speed = math.sqrt(p.vx * p.vx + p.vy * p.vy + p.vz * p.vz)
        reach = 0.5 * MAX_ACCEL_M_S2 * dt * dt + JUMP_MARGIN_M + speed * dt
        dx, dy, dz = m.x - (p.x + p.vx * dt), m.y - (p.y + p.vy * dt), m.z - (p.z + p.vz * dt)
        if math.sqrt(dx * dx + dy * dy + dz * dz) > reach:
            return False
        dv = math.sqrt((m.vx - p.vx) ** 2 + (m.vy - p.vy) ** 2 + (m.vz - p.vz) ** 2)
        return dv <= MAX_ACCEL_M_S2 * dt + 1.0 or m.vx * m.vx + m.vy * m.vy + m.vz * m.vz <= speed * speed

    def _lock(self, hb: Any) -> None:
        self.system_id = hb.get_srcSystem()
        if self.profile is None:
            name = AUTOPILOT_PROFILES.get(hb.autopilot)
            if name is None:
                raise FlightError(f"autopilot type {hb.autopilot} is neither PX4 nor ArduPilot: set link.profile")
            self.profile = profile_for(name)

    # -- facts ------------------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        hb = self.heartbeat
        return bool(hb is not None and hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def offboard(self) -> bool:
        hb = self.heartbeat
        return hb is not None and self.profile is not None and self.profile.is_offboard(hb.custom_mode)

    @property
    def landed(self) -> bool:
        """The vehicle's landed state (EXTENDED_SYS_STATE ON_GROUND), believed only while its last accepted
        position is within :data:`~companion.flight.offboard.NEAR_GROUND_M` of the start (a landed state
        reported higher is counted as rejected)."""
        ext = self.extended
        return bool(ext is not None and ext.landed_state == LandedState.ON_GROUND and self._near_ground())

    def _near_ground(self) -> bool:
        p = self.position
        return p is None or -p.z < NEAR_GROUND_M

    @property
    def vehicle_time_s(self) -> float:
        """The vehicle's clock at its newest position, s (0 before any)."""
        return (self.position_ms or 0) / 1000.0

    def yaw_rad(self) -> float:
        """Measured yaw (0 before any attitude)."""
        a = self.attitude
        return euler_from_quat((a.q1, a.q2, a.q3, a.q4))[2] if a is not None else 0.0

    def view(self, now: float, mission_phase: str) -> VehicleView:
        """The offboard machine's input at ``now`` (the loop's clock, s)."""
        p = self.position
        return VehicleView(now - self.heartbeat_clock, now - self.position_clock if p is not None else math.inf,
                           self.armed, self.offboard, self.landed, -p.z if p is not None else 0.0, mission_phase,
                           self.counters.implausible_run, now - self.attitude_clock)

    def state(self, now: float | None = None) -> VehicleState | None:
        """The controller's measurement (NED position and velocity, ``q_nb``, FRD rates), once both came;
        with the accelerometer's specific force when a reading came within :data:`IMU_FRESH_S` of ``now``."""
        p, a = self.position, self.attitude
        if p is None or a is None:
            return None
        f = self.specific_force_frd_m_s2 if now is not None and now - self.imu_clock <= IMU_FRESH_S else None
        return VehicleState((p.x, p.y, p.z), (p.vx, p.vy, p.vz), (a.q1, a.q2, a.q3, a.q4),
                            (a.rollspeed, a.pitchspeed, a.yawspeed), self.armed, self.landed,
                            specific_force_frd_m_s2=f)

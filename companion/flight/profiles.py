"""What differs between autopilots on the wire: one :class:`Profile` per flight stack.

A profile knows how its autopilot reports the companion's mode (PX4: main mode OFFBOARD in
``custom_mode``; ArduCopter: mode number GUIDED_NOGPS), how to ask for it, whether a parameter must be
set first (ArduCopter's GUID_OPTIONS bit 3 makes the setpoint's thrust raw throttle instead of a
climb-rate demand), and builds the frames of every command the offboard machine asks for. The
setpoint itself (SET_ATTITUDE_TARGET: ``q_nb``, FRD body-rate feed-forward, normalised thrust) is the
same message for both.

Adding a flight stack: subclass :class:`Profile`, fill in its mode facts, and register it in
:data:`PROFILES` under the name that ``link.profile`` selects and :data:`AUTOPILOT_PROFILES` under its
MAV_AUTOPILOT for ``profile = "auto"``.
"""
from __future__ import annotations

import math
from typing import Any

from mavlink_bridge.common.frames import Quaternion, Vector3, fold_roll_pitch_rates
from mavlink_bridge.mavlink.commands import AcceptTest, ack_test
from mavlink_bridge.mavlink.modes import CopterMode, MavAutopilot, MavCmd, Px4Main, px4_decode
from mavlink_bridge.mavlink.wire import mavlink as M

__all__ = ["Profile", "Px4Profile", "ArduCopterProfile", "PROFILES", "AUTOPILOT_PROFILES", "profile_for",
           "TYPE_MASK_IGNORE_RATES", "COMMAND_MESSAGES"]

TYPE_MASK_IGNORE_RATES = 0b111
"""SET_ATTITUDE_TARGET type_mask bits 0–2: ignore the body-rate feed-forward (level and idle setpoints)."""
COMMAND_MESSAGES = {"intervals": "SET_MESSAGE_INTERVAL", "offboard": "DO_SET_MODE (the offboard mode)",
                    "arm": "COMPONENT_ARM_DISARM (arm)", "disarm": "COMPONENT_ARM_DISARM (disarm)",
                    "disarm_force": "COMPONENT_ARM_DISARM (forced disarm)", "land": "NAV_LAND", "params": "PARAM_SET"}
"""What each command of :meth:`Profile.command` sends, by its name (for the messages that name it)."""
FORCE_DISARM = 21196.0
"""MAV_CMD_COMPONENT_ARM_DISARM param2: disarm whatever the vehicle's own checks say (PX4 and ArduPilot)."""
GUID_OPTIONS_THRUST_IS_THROTTLE = 8
"""ArduCopter GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is throttle, not a climb-rate demand."""


class Profile:
    """The wire facts of one autopilot family (module docstring). ``mav`` is the link's pymavlink encoder."""

    name = "generic"
    offboard_mode: int = 0
    needs_params = False
    spool_up_s = 0.0
    """After arming, how long the vehicle holds its motors before it flies what it is sent (the mission clock,
    the integrators and the learning wait that long, or until the vehicle climbs)."""
    uses_rate_feedforward = True
    """Whether the autopilot takes SET_ATTITUDE_TARGET's roll and pitch rates beside the attitude (as a
    feed-forward); when not, the flight loop folds them into the attitude setpoint."""
    imu_message_id = M.MAVLINK_MSG_ID_HIGHRES_IMU
    """The accelerometer message the autopilot sends (HIGHRES_IMU: m/s²)."""
    echoes_attitude_setpoint = False
    """Whether the autopilot's ATTITUDE_TARGET is the SET_ATTITUDE_TARGET it flies, unchanged, so that one the
    companion did not send is another source's (:mod:`companion.flight.echo`)."""
    echoes_setpoint_thrust = False
    """Whether its ATTITUDE_TARGET's thrust is the thrust it flies, unchanged (with the attitude or without it):
    the echo check runs on the thrust alone when the attitude is not echoed."""

    def is_offboard(self, custom_mode: int) -> bool:
        raise NotImplementedError

    def attitude_to_send(self, q_nb: Quaternion, rates_frd_rad_s: Vector3, lead_s: float) -> Quaternion:
        """The attitude setpoint for ``q_nb`` with its roll and pitch rate feed-forward (rad/s, FRD): ``q_nb``
        itself when the autopilot takes the rates, turned by them over ``lead_s`` (s) when it drops them
        (:func:`~mavlink_bridge.common.frames.fold_roll_pitch_rates`)."""
        return q_nb if self.uses_rate_feedforward else fold_roll_pitch_rates(q_nb, rates_frd_rad_s, lead_s)

    def setpoint(self, mav: Any, time_boot_ms: int, target: int, q_nb: tuple[float, float, float, float],
                 rates_frd_rad_s: tuple[float, float, float], thrust_normalized: float, type_mask: int) -> Any:
        """SET_ATTITUDE_TARGET to the autopilot (component 1) of system ``target``."""
        return mav.set_attitude_target_encode(time_boot_ms, target, 1, type_mask, list(q_nb), rates_frd_rad_s[0],
                                              rates_frd_rad_s[1], rates_frd_rad_s[2], thrust_normalized)

    params_read: tuple[str, ...] = ()
    """Parameters read before ``params`` sets them (so that only our bits change, and they are restored)."""

    def command(self, name: str, mav: Any, target: int, loop_rate_hz: float,
                params: dict[str, float] | None = None) -> tuple[list[Any], AcceptTest]:
        """The frames of the offboard machine's command ``name`` and the test that accepts its answer;
        ``params`` holds the vehicle's parameter values read so far."""

        def long(cmd: int, *p: float) -> Any:
            args = list(p) + [0.0] * (7 - len(p))
            return mav.command_long_encode(target, 1, cmd, 0, *args)

        if name == "intervals":  # the control telemetry at the loop rate
            interval_us = 1e6 / loop_rate_hz
            frames = [long(MavCmd.SET_MESSAGE_INTERVAL, mid, interval_us)
                      for mid in (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]
            # the landed state, which gates the controller's integrators (ArduPilot sends it only if asked)
            frames.append(long(MavCmd.SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000))
            return frames, ack_test(MavCmd.SET_MESSAGE_INTERVAL, needed=3)
        if name == "offboard":
            return [long(MavCmd.DO_SET_MODE, 1, self.offboard_mode)], ack_test(MavCmd.DO_SET_MODE)
        if name == "arm":
            return [long(MavCmd.COMPONENT_ARM_DISARM, 1)], ack_test(MavCmd.COMPONENT_ARM_DISARM)
        if name == "disarm":  # on the ground only (never forced): the companion never disarms in the air
            return [long(MavCmd.COMPONENT_ARM_DISARM, 0)], ack_test(MavCmd.COMPONENT_ARM_DISARM)
        if name == "disarm_force":  # only after a confirmed touchdown that the vehicle's own detector missed
            return [long(MavCmd.COMPONENT_ARM_DISARM, 0, FORCE_DISARM)], ack_test(MavCmd.COMPONENT_ARM_DISARM)
        if name == "land":
            nan = math.nan
            return [long(MavCmd.NAV_LAND, 0, 0, 0, nan, nan, nan, nan)], ack_test(MavCmd.NAV_LAND)
        if name == "params":
            return self.param_command(mav, target, params or {})
        raise ValueError(f"unknown command {name!r}")

    def param_command(self, mav: Any, target: int, known: dict[str, float]) -> tuple[list[Any], AcceptTest]:
        raise ValueError(f"the {self.name} profile sets no parameters")

    def restore_frames(self, mav: Any, target: int, original: dict[str, float]) -> list[Any]:
        """PARAM_SETs that put back what :meth:`param_command` changed (``original``: the values read)."""
        return []


class Px4Profile(Profile):
    """PX4: OFFBOARD is main mode 6 of ``custom_mode`` (px4-offboard-wire.md R2.4)."""

    name = "px4"
    offboard_mode = Px4Main.OFFBOARD
    # mavlink_receiver.cpp, handle_message_set_attitude_target: with the attitude given only body_yaw_rate is
    # kept (yaw_sp_move_rate); ArduCopter passes all three to set_angle (sitl/autopilot/modes.py has both)
    uses_rate_feedforward = False
    # the same handler publishes q and thrust unchanged as vehicle_attitude_setpoint in OFFBOARD, and
    # streams/ATTITUDE_TARGET.hpp sends that topic back (companion/flight/echo.py)
    echoes_attitude_setpoint = True
    echoes_setpoint_thrust = True

    def is_offboard(self, custom_mode: int) -> bool:
        return px4_decode(custom_mode)[0] == Px4Main.OFFBOARD


class ArduCopterProfile(Profile):
    """ArduCopter: GUIDED_NOGPS (mode 20), with GUID_OPTIONS bit 3 so that thrust is throttle."""

    name = "ardupilot"
    offboard_mode = CopterMode.GUIDED_NOGPS
    needs_params = True
    spool_up_s = 2.5  # ARMING_DELAY_SEC (2 s, ArduCopter/config.h) + MOT_SPOOL_TIME (0.5 s by default)
    imu_message_id = M.MAVLINK_MSG_ID_SCALED_IMU  # mG
    # ATTITUDE_TARGET's thrust is get_throttle_in(), the thrust received; its q the attitude controller's shaped
    # target (GCS_MAVLINK_Copter::send_attitude_target; companion/flight/echo.py). Sent only when asked for:
    # "intervals" asks 10 Hz (GCS_Common.cpp maps MAVLINK_MSG_ID_ATTITUDE_TARGET to MSG_ATTITUDE_TARGET)
    echoes_setpoint_thrust = True
    echo_interval_us = 100_000

    def command(self, name: str, mav: Any, target: int, loop_rate_hz: float,
                params: dict[str, float] | None = None) -> tuple[list[Any], AcceptTest]:
        frames, test = super().command(name, mav, target, loop_rate_hz, params)
        if name != "intervals":
            return frames, test
        frames.append(mav.command_long_encode(target, 1, MavCmd.SET_MESSAGE_INTERVAL, 0,
                                              M.MAVLINK_MSG_ID_ATTITUDE_TARGET, self.echo_interval_us, 0, 0, 0, 0, 0))
        return frames, ack_test(MavCmd.SET_MESSAGE_INTERVAL, needed=len(frames))

    def is_offboard(self, custom_mode: int) -> bool:
        return custom_mode == CopterMode.GUIDED_NOGPS

    params_read = ("GUID_OPTIONS",)

    def param_command(self, mav: Any, target: int, known: dict[str, float]) -> tuple[list[Any], AcceptTest]:
        """PARAM_SET GUID_OPTIONS with bit 3 added to the value read (the user's other bits kept), confirmed by
        the PARAM_VALUE that echoes it. Unread (the vehicle did not answer), bit 3 alone."""
        value = int(known.get("GUID_OPTIONS", 0)) | GUID_OPTIONS_THRUST_IS_THROTTLE
        frame = mav.param_set_encode(target, 1, b"GUID_OPTIONS", float(value), M.MAV_PARAM_TYPE_INT32)

        def accept(m: Any) -> bool | None:
            if m.get_type() != "PARAM_VALUE" or m.param_id != "GUID_OPTIONS":
                return None
            return int(m.param_value) & GUID_OPTIONS_THRUST_IS_THROTTLE == GUID_OPTIONS_THRUST_IS_THROTTLE

        return [frame], accept

    def restore_frames(self, mav: Any, target: int, original: dict[str, float]) -> list[Any]:
        if "GUID_OPTIONS" not in original:
            return []
        return [mav.param_set_encode(target, 1, b"GUID_OPTIONS", float(int(original["GUID_OPTIONS"])),
                                     M.MAV_PARAM_TYPE_INT32)]


PROFILES: dict[str, type[Profile]] = {"px4": Px4Profile, "ardupilot": ArduCopterProfile}
AUTOPILOT_PROFILES: dict[int, str] = {MavAutopilot.PX4: "px4", MavAutopilot.ARDUPILOTMEGA: "ardupilot"}


def profile_for(name: str) -> Profile:
    """The profile registered as ``name`` (``px4``, ``ardupilot``)."""
    return PROFILES[name]()

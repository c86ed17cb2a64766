"""Builders for the messages a PX4-style vehicle sends, with the unit conversions of the wire.

Inputs are SI and NED/FRD (``position_ned_m``, ``q_nb``); the builders do the scaling MAVLink wants
(GLOBAL_POSITION_INT: 1e-7 deg, mm, cm/s, cdeg). Geodetic position from a fixed home uses a local
flat-earth (equirectangular) approximation, good to centimetres within a few km of home.
"""
from __future__ import annotations

import math

from mavlink_bridge.common.frames import euler_from_quat
from mavlink_bridge.mavlink.wire import mavlink

__all__ = ["ned_to_geodetic", "sensor_bits", "SENSOR_BITS_ALL"]

EARTH_RADIUS_M = 6_378_137.0

S = mavlink
SENSOR_BITS_ALL = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | S.MAV_SYS_STATUS_SENSOR_GPS | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_BATTERY
                   | S.MAV_SYS_STATUS_PREARM_CHECK)


def sensor_bits(prearm_ok: bool) -> tuple[int, int, int]:
    """SYS_STATUS ``(present, enabled, health)``: all sensors healthy; PREARM_CHECK healthy only when armable
    (px4-offboard-wire.md R5.4–R5.6)."""
    health = SENSOR_BITS_ALL if prearm_ok else SENSOR_BITS_ALL & ~S.MAV_SYS_STATUS_PREARM_CHECK
    return SENSOR_BITS_ALL, SENSOR_BITS_ALL, health


def ned_to_geodetic(home_lat_deg: float, home_lon_deg: float, home_alt_m: float,
                    position_ned_m: tuple[float, float, float]) -> tuple[float, float, float]:
    """``(lat_deg, lon_deg, alt_m AMSL)`` of a NED position relative to home (flat earth)."""
    n, e, d = position_ned_m
    lat = home_lat_deg + math.degrees(n / EARTH_RADIUS_M)
    lon = home_lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg))))
    return lat, lon, home_alt_m - d


def heading_cdeg(q_nb: tuple[float, float, float, float]) -> int:
    """Heading 0..35999 cdeg (0 north, clockwise) from ``q_nb``."""
    return int(round(math.degrees(euler_from_quat(q_nb)[2]) * 100.0)) % 36000

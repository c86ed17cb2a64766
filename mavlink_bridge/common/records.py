"""Typed records shared by the simulator, the flight, the plots and the metrics: one definition of each.

- :class:`FlightLog`: the arrays of one run, by name (SI units, NED/FRD; one row per control step).
  The offline simulator (:mod:`companion.offline.sim`) and the MAVLink flight
  (:mod:`companion.flight.recorder`) write it; the plots (:mod:`mavlink_bridge.plots`), the metrics
  (:mod:`companion.offline.metrics`), the tlog reader and the MCAP reader read it. A TypedDict, so that
  mypy checks every ``log["..."]`` against these names.
- :class:`FlightLogRow`: one control step of a MAVLink flight, as the flight loop records it.
- :class:`Metrics`: what ``metrics.json`` holds for every run (simulated or flown).

Standard library only (numpy appears in annotations alone), so that every layer may use it.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple, TypedDict

if TYPE_CHECKING:
    import numpy as np

    Array = np.ndarray[Any, Any]
else:
    Array = Any

__all__ = ["FlightLog", "FlightLogRow", "Metrics", "CHANNELS", "ROW_FIELDS"]

CHANNELS = ("x", "y", "z", "roll", "pitch", "yaw")
"""The controller's channels in the order of every per-channel column (``xi_hat``, ``gains_rel``)."""


class _FlightLogRequired(TypedDict):
    t_s: Array                      # (n,) s since the start of the run or flight
    position_ned_m: Array           # (n, 3) measured (flight) or true (simulator) position
    reference_ned_m: Array          # (n, 3)


class FlightLog(_FlightLogRequired, total=False):
    """The arrays of one run (module docstring); the optional ones exist where the source has them."""

    vehicle_time_s: Array           # (n,) flight: the vehicle's clock (time_boot_ms / 1000) of the position used
    velocity_ned_m_s: Array         # (n, 3)
    euler_rad: Array                # (n, 3) roll, pitch, yaw
    reference_euler_rad: Array      # (n, 3) the attitude setpoint (roll, pitch) and yaw reference
    thrust_n: Array                 # (n,) collective thrust produced (simulator) or commanded (flight)
    thrust_cmd_n: Array             # (n,) collective thrust the controller asked for
    thrust_normalized: Array        # (n,) what SET_ATTITUDE_TARGET carried
    xi_hat: Array                   # (n, c) disturbance estimate per channel, m/s² or rad/s²
    gains_rel: Array                # (n, c, 3) k_p, k_d, k_i relative to nominal
    in_mission: Array               # (n,) bool: the mission segment proper (not takeoff or landing)
    torque_frd_n_m: Array           # (n, 3) produced by the rotors
    rotor_speed_cmd_rad_s: Array    # (n, 4)
    mixer_saturated: Array          # (n,) bool
    v_applied: Array                # (n, 6) what each channel's input really was after the limits
    wrench_applied: Array           # (n, 6) external force (N) and torque (N·m), mean over the period
    xi_external: Array              # (n, 6) the external part of ξ per channel
    xi_lumped: Array                # (n, 6) the whole ξ per channel (γ̈_true − v_applied)
    rates_frd_rad_s: Array          # (n, 3)


class FlightLogRow(NamedTuple):
    """One control step of a MAVLink flight (the fields of :class:`FlightLog` it fills)."""

    t_s: float
    vehicle_time_s: float
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    reference_ned_m: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    reference_euler_rad: tuple[float, float, float]
    thrust_cmd_n: float
    thrust_normalized: float
    xi_hat: tuple[float, ...]
    gains_rel: tuple[tuple[float, float, float], ...]
    in_mission: bool


ROW_FIELDS = FlightLogRow._fields


class Metrics(TypedDict, total=False):
    """``metrics.json`` of a run: tracking, effort, the observer's accuracy, and how the run went."""

    rmse_position_m: float
    max_error_position_m: float
    rmse_position_axis_m: dict[str, float]
    rmse_yaw_rad: float
    settle_time_after_disturbance_s: float | None
    settled_after_disturbance: bool
    settle_band_m: float
    control_effort_n2s: float
    rotor_saturation_fraction: float | None
    disturbance_estimate_rmse: dict[str, float]
    external_disturbance_estimate_rmse: dict[str, float]
    disturbance_estimate_units: str
    gain_range_rel: dict[str, list[float]]
    # how the run went (the simulator's and the flight's own keys)
    controller: str
    scenario: str
    mission: str
    duration_s: float
    controller_rate_hz: float
    physics_rate_hz: float
    plant_model: str
    nan_events: int
    dt_out_of_range_events: int
    wall_time_s: float
    sim_speed_x: float | None
    exit_code: int
    result: str
    vehicle: str
    observer_input: str
    tilt_max_deg: float
    tilt_p99_deg: float
    limit_cycle_s: float | None  # the position loop's first limit cycle (s; the flight's: flight time), or None
    limit_cycle_fallback: bool  # it flew the cautious bandwidths from there (companion.flight.safety)
    limit_cycle_axis: str | None  # what swung then: "tilt", "vertical" or "tilt and vertical"
    limit_cycles: int  # the split simulator's: how many times the guard tripped

"""The identification hover flown over MAVLink (``companion identify --connect``, or in the flight itself:
``companion fly --identify``), and the config tuned by what it finds (also what the offline zoo tools fly
with).

During the hover segment of an identification mission, after ``settle_s`` of plain hover, the doublets of
an :class:`~companion.control.identify.Excitation` are added to the setpoint: while one is active the
controller's last output on its channel (the roll, or the thrust) is held and the doublet added to it
(open loop for the pulse pair, so the response is the vehicle's alone); the other channel stays closed.
Offline, :func:`companion.offline.split.identify_vehicle` flies the same hover (:meth:`IdentificationRun.standalone`)
against a zoo vehicle. Every hover is flown with the gain networks not learning (:func:`without_learning`),
``fly --identify``'s too, whose mission gets the configured rate back (the retune, or on a refusal the
take-off config with it: :meth:`~companion.flight.loop.FlightLoop._restore_learning`).
Each control step records the roll and thrust sent and the roll and vertical velocity measured; the fit is
:func:`companion.control.identify.identify` (least squares of a dead time and a first-order lag).

Nothing holds the vehicle during an open-loop doublet: in calm air one strays 0.3 m at most (the bundled
SITL), but under a changing force it keeps going (the SITL's helix_disturbed: 0.46 m sideways, then 1.1 m
up). A vehicle that moves more than ``MAX_EXCURSION_M`` from where it was when an open-loop doublet began
ends the excitation there: the controller has it back at once, and the identification is refused (the
flight goes on without it), or, when the roll doublet was over and recorded before the guard tripped (in the
mission's air the roll doublet is closed loop, so only the thrust doublet can trip it), refused for the
thrust alone: ``fly --identify`` retunes the horizontal loop on the attitude's fit.

In the mission's own air (:meth:`IdentificationRun.in_flight`, what ``fly --identify`` flies, taking off on
:func:`cautious` before it knows the vehicle) three things differ, each measured against the bundled SITL
under the readme_mavlink scenarios; the dedicated hover (:meth:`IdentificationRun.standalone`) now shares the
third:

- the roll doublet is added to what the controller asks at every step (closed loop): the roll fit is the
  roll sent against the roll measured either way, and came out the same in calm air (τ 0.097 s after
  0.035 s, R² 0.998), while the open-loop roll doublet let the disturbed helix and turbulence carry the
  vehicle past 0.5 m;
- the pulses last 0.3 s, not 0.6 (the drift a pulse pair leaves grows with its square; the thrust's lag is
  25 ms here, 171 ms on the slowest zoo vehicle), and the thrust doublet is 10 %, not 6 %;
- the thrust is fitted over its doublet's samples alone (0.3 s before to 0.5 s after), with a quadratic
  drift beside it: a changing vertical force, and the loop's thrust against it, otherwise swamp the
  doublet (R² 0.33–0.41 in the disturbed helix over the whole record, 0.99 around the doublet); and it is
  fitted on the measured vertical velocity, not on its derivative (the zoo's 1 cm/s of velocity noise,
  differentiated at 100 Hz, left R² 0.22–0.47 on every zoo vehicle over MAVLink).

Pure: the flight loop feeds it and asks for the result.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from companion.config import CompanionConfig, ThrustMapConfig
from companion.control import ThrustAttitudeController, VehicleState, hover_reference
from companion.control.identify import (
    OBSERVER_RATIO,
    Excitation,
    IdentificationError,
    Identified,
    ThrustNotIdentified,
    bandwidths_for,
    corner_crossover_ratio,
    identify,
    identify_attitude,
    identify_in_flight,
    reference_bandwidth_for,
    vertical_bandwidths_for,
)
from mavlink_bridge.common.frames import euler_from_quat, quat_from_euler

__all__ = ["IdentificationRun", "fly_identification_hover", "tuned", "tuned_on_attitude", "cautious",
           "limit_cycle_fallback",
           "without_learning", "overlay_toml", "scenario_clock_args", "SETTLE_S", "MAX_EXCURSION_M",
           "SLOWEST_RESPONSE", "CAUTIOUS_OBSERVER_RATIO", "MIN_ROLL_DOUBLET_RAD", "MIN_THRUST_DOUBLET"]

SETTLE_S = 3.0
"""Plain hover before the first doublet, s: the take-off's transient gone."""
MAX_EXCURSION_M = 0.5
"""How far (m) from the hover reference the vehicle may stray while the excitation runs (module docstring)."""
IN_FLIGHT_PULSE_S = 0.3
IN_FLIGHT_THRUST_FRACTION = 0.1
IN_FLIGHT_DRIFT_ORDER = 2
IN_FLIGHT_TAIL_S = 4.0
"""``fly --identify`` (module docstring): 0.3 s pulses, a 10 % thrust doublet, its fit with a quadratic drift,
and 4 s of hover after the doublets on the retuned controller before the mission starts."""
ATTITUDE_TAIL_S = 0.5
"""How long after the roll doublet (s) the record must run for the attitude to be fitted on it alone, when
the guard ends the excitation later (:meth:`IdentificationRun.result`): the slowest zoo vehicle's τ + dead
time is 0.54 s, so its roll has answered the doublet's second pulse by then."""
THRUST_WINDOW_BEFORE_S = 0.3
THRUST_WINDOW_AFTER_S = 0.5
"""The thrust fit's window with a drift: from this long before the thrust doublet to this long after it, s."""


class IdentificationRun:
    """The doublets and the record of one identification hover (module docstring)."""

    def __init__(self, excitation: Excitation, settle_s: float = SETTLE_S, tail_s: float = 1.0,
                 max_excursion_m: float = MAX_EXCURSION_M, roll_closed: bool = False,
                 thrust_drift_order: int = 0) -> None:
        self.ex = excitation
        self.roll_closed = roll_closed
        self.thrust_drift_order = thrust_drift_order
        self.settle_s = settle_s
        self.tail_s = tail_s
        self.max_excursion_m = max_excursion_m
        self.strayed: str | None = None  # why the excitation was ended early
        self._error_at_open: tuple[float, float, float] | None = None  # position less the hover's at a doublet, m
        self._held = (0.0, 0.0)
        self.t_s: list[float] = []  # the vehicle's time of each recorded step
        self.roll_cmd: list[float] = []
        self.roll_meas: list[float] = []
        self.thrust_cmd: list[float] = []
        self.vz: list[float] = []

    @classmethod
    def in_flight(cls) -> IdentificationRun:
        """The hover ``fly --identify`` flies in the mission's own air (module docstring)."""
        return cls(Excitation(pulse_s=IN_FLIGHT_PULSE_S, thrust_fraction=IN_FLIGHT_THRUST_FRACTION),
                   tail_s=IN_FLIGHT_TAIL_S, roll_closed=True, thrust_drift_order=IN_FLIGHT_DRIFT_ORDER)

    @classmethod
    def standalone(cls, excitation: Excitation) -> IdentificationRun:
        """The hover ``companion identify --connect`` flies: the open-loop doublets of ``excitation``, and the
        thrust fitted as in the flight, on the measured vertical velocity over its doublet's window with the
        drift beside it. Fitted on the whole hover's differentiated velocity, as it was until this round,
        every zoo vehicle's 1 cm/s of telemetry noise refused it (os4 and heavy_550 in calm air: thrust R²
        0.20 and 0.23, the command exiting 2), while ``fly --identify`` identified the same vehicles."""
        return cls(excitation, thrust_drift_order=IN_FLIGHT_DRIFT_ORDER)

    @property
    def segment_s(self) -> float:
        """How long the hover segment must last: the settling, the doublets, and ``tail_s`` after (the
        vehicle back where it was before a mission starts)."""
        return self.settle_s + self.ex.duration_s + self.tail_s

    @property
    def excitation_end_s(self) -> float:
        """When the excitation is over, s into the hover segment."""
        return self.settle_s + self.ex.duration_s

    def step(self, t_segment_s: float, roll_rad: float, thrust_normalized: float, roll_measured_rad: float,
             vz_m_s: float, position_error_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[float, float]:
        """The roll (rad) and normalised thrust to send at ``t_segment_s`` into the hover segment, given what
        the controller asks for and the vehicle's position less the hover's (NED, m); records the step while
        the excitation runs. The guard watches the open-loop doublets alone (while the controller holds the
        vehicle, its wander is the controller's, on whatever bandwidths it flies): how far the vehicle moves,
        relative to the hover, from where it was when the doublet opened its channel."""
        t = t_segment_s - self.settle_s
        ex = self.ex
        active = 0.0 <= t <= ex.duration_s and self.strayed is None
        open_loop = active and ((ex.roll_offset(t) != 0.0 and not self.roll_closed) or ex.thrust_factor(t) != 1.0)
        if not open_loop:
            self._error_at_open = None
        elif self._error_at_open is None:
            self._error_at_open = position_error_ned_m
        else:
            moved_m = math.dist(position_error_ned_m, self._error_at_open)
            if moved_m > self.max_excursion_m:
                self.strayed = (f"the vehicle moved {moved_m:.2f} m during an open-loop doublet {t:.1f} s into the "
                                f"excitation (at most {self.max_excursion_m:.2f} m): a disturbance too strong to "
                                "identify in; the excitation was ended there")
        if t < 0.0 or t > self.ex.duration_s or self.strayed is not None:
            self._held = (roll_rad, thrust_normalized)
            return roll_rad, thrust_normalized
        # a doublet opens its own channel alone, from the output held at its start; the other stays closed.
        # (Holding both, the thrust doublet held a roll still recovering from the roll doublet: the bundled
        # SITL drifted 0.5 m sideways in calm air with a 30 % wrong thrust map)
        held_roll, held_thrust = self._held
        if ex.roll_offset(t) != 0.0:
            roll_rad = (roll_rad if self.roll_closed else held_roll) + ex.roll_offset(t)
        else:
            held_roll = roll_rad
        if ex.thrust_factor(t) != 1.0:
            thrust_normalized = min(max(held_thrust * ex.thrust_factor(t), 0.0), 1.0)
        else:
            held_thrust = thrust_normalized
        self._held = (held_roll, held_thrust)
        self.t_s.append(t_segment_s)
        self.roll_cmd.append(roll_rad)
        self.roll_meas.append(roll_measured_rad)
        self.thrust_cmd.append(thrust_normalized)
        self.vz.append(vz_m_s)
        return roll_rad, thrust_normalized

    def result(self, dt_s: float) -> Identified:
        """The fit over what was recorded (each command against the next step's measurement); raises
        :class:`IdentificationError` when the hover did not determine the response, and
        :class:`~companion.control.identify.ThrustNotIdentified` (the attitude's fit with it) when the
        excitation was ended after the roll doublet and its settling (:data:`ATTITUDE_TAIL_S`) were recorded:
        a guard tripped by the thrust doublet costs the thrust alone (``fly --identify`` then retunes the
        horizontal loop on the attitude, as for a thrust that does not fit).

        The steps are resampled onto a uniform ``dt_s`` grid of the vehicle's time first (the commands held
        from one step to the next, the measurements interpolated): over a link the steps are not evenly
        spaced (in lockstep at a 4 ms period they come 8 and 12 ms apart) and the fit assumes they are.
        (The misfit the MAVLink hover had, the bundled SITL's 0.1 s loop after 0.05 s taken for 0.052 s
        with no dead time, came from the roll it recorded, not from this; see the flight loop.)"""
        if self.strayed is not None:
            raise self._refusal_after_stray(dt_s)
        n = len(self.roll_cmd)
        if n < int(0.8 * self.ex.duration_s / dt_s):
            raise IdentificationError(f"the excitation was cut short: {n} steps recorded of "
                                      f"{int(self.ex.duration_s / dt_s)}")
        grid, roll_cmd, roll_meas, thrust, vz = self._resampled(dt_s)
        if self.thrust_drift_order > 0:  # the thrust doublet's samples alone (their times from the grid's start)
            ex, t_ex0 = self.ex, grid[0] - self.settle_s
            i0 = int(round((ex.thrust_start_s - THRUST_WINDOW_BEFORE_S - t_ex0) / dt_s))
            i1 = int(round((ex.thrust_start_s + 2.0 * ex.pulse_s + THRUST_WINDOW_AFTER_S - t_ex0) / dt_s))
            return identify_in_flight(dt_s, roll_cmd[:-1], roll_meas[1:], thrust[:-1], vz, (i0, i1),
                                      self.thrust_drift_order)
        az = np.diff(vz) / dt_s
        return identify(dt_s, roll_cmd[:-1], roll_meas[1:], thrust[:-1], az)

    def _resampled(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The record on a uniform ``dt_s`` grid (:meth:`result`): the grid's times (s into the hover
        segment), the roll and thrust sent (held), the roll and vertical velocity measured (interpolated)."""
        t = np.asarray(self.t_s)
        keep = np.append(np.diff(t) > 0.0, True)  # a step at a time already recorded: keep the newest of each
        t = t[keep]
        grid = np.arange(t[0], t[-1], dt_s)
        held = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, len(t) - 1)
        roll_cmd, thrust = np.asarray(self.roll_cmd)[keep][held], np.asarray(self.thrust_cmd)[keep][held]
        roll_meas = np.interp(grid, t, np.asarray(self.roll_meas)[keep])
        vz = np.interp(grid, t, np.asarray(self.vz)[keep])
        return grid, roll_cmd, roll_meas, thrust, vz

    def _refusal_after_stray(self, dt_s: float) -> IdentificationError:
        """What an excitation the guard ended leaves (:meth:`result`): the attitude's fit when the roll
        doublet and :data:`ATTITUDE_TAIL_S` after it were recorded and fit, else the plain refusal."""
        assert self.strayed is not None
        ex = self.ex
        roll_end_s = self.settle_s + ex.roll_start_s + 2.0 * ex.pulse_s + ATTITUDE_TAIL_S
        if len(self.t_s) < 2 or self.t_s[-1] < roll_end_s:
            return IdentificationError(self.strayed)
        _, roll_cmd, roll_meas, _, _ = self._resampled(dt_s)
        try:
            attitude = identify_attitude(dt_s, roll_cmd[:-1], roll_meas[1:])
        except IdentificationError as exc:
            return IdentificationError(f"{self.strayed}; the roll doublet before it: {exc}")
        return ThrustNotIdentified(f"{self.strayed}: the thrust is not identified", attitude)


MIN_ROLL_DOUBLET_RAD = math.radians(1.0)
MIN_THRUST_DOUBLET = 0.02
"""The smallest doublets :func:`fly_identification_hover` flies (rad, and a fraction of the hover thrust):
below them the response drowns in the hover's own motion."""

Measured = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float, float],
                 tuple[float, float, float]]
"""What a vehicle's estimator gives: NED position (m), NED velocity (m/s), ``q_nb``, FRD body rates (rad/s)."""


def fly_identification_hover(companion: CompanionConfig, measure: Callable[[], Measured],
                             send: Callable[[tuple[float, float, float, float], float], None],
                             advance: Callable[[float], None], excitation: Excitation | None = None,
                             control_rate_hz: float = 100.0, altitude_m: float = 2.0,
                             link_round_trip_s: float | None = None) -> Identified:
    """The identification hover of ``companion identify --connect`` (:meth:`IdentificationRun.standalone`),
    for any vehicle that can be stepped: the zoo's (:func:`companion.offline.split.identify_vehicle`), or a
    simulator of your own (docs/controller.md, "Identify a vehicle of your own"). The vehicle must be
    hovering, armed, at NED (0, 0, −``altitude_m``); each control period ``measure()`` gives what its estimator
    says, ``send(q_nb, thrust_normalized)`` takes the attitude and normalised thrust (``companion``'s thrust
    map, 0–1) to fly, and ``advance(dt_s)`` runs it one period on.

    It flies what an unknown vehicle takes off on (:func:`cautious` of ``companion``) with the gain networks
    not learning (:func:`without_learning`), holding the hover; after the settling each doublet holds the
    controller's last output on its own channel and adds the doublet to it (open loop for the pulse pair,
    so the response is the vehicle's alone), the other channel closed; the thrust is fitted on the measured
    vertical velocity over its doublet's window. ``link_round_trip_s``: the link's round trip when known
    (s; it splits the fit's dead time, :meth:`~companion.control.identify.Identified.response`). Raises
    :class:`~companion.control.identify.IdentificationError` when the doublets are too small or the
    response does not fit."""
    ex = excitation or Excitation()
    if ex.roll_rad < MIN_ROLL_DOUBLET_RAD or ex.thrust_fraction < MIN_THRUST_DOUBLET:
        raise IdentificationError(f"excitation too small: a roll doublet of {math.degrees(ex.roll_rad):.2f}° and a "
                                  f"thrust doublet of {100 * ex.thrust_fraction:.1f} % (at least "
                                  f"{math.degrees(MIN_ROLL_DOUBLET_RAD):.1f}° and {100 * MIN_THRUST_DOUBLET:.0f} %); "
                                  "the hover is held with the default bandwidths")
    dt = 1.0 / control_rate_hz
    run = IdentificationRun.standalone(ex)
    m_nom, g = companion.controller.model.mass_kg, companion.controller.model.gravity_m_s2
    ctl = ThrustAttitudeController(without_learning(cautious(companion)).controller, dt)
    ref = hover_reference(0.0, 0.0, altitude_m)
    for k in range(int(round(run.excitation_end_s * control_rate_hz)) + 1):
        t = k * dt
        pos, vel, q, rates = measure()
        sp = ctl.update(t, VehicleState(pos, vel, q, rates), ref, dt)
        thr = companion.thrust_map.normalise(sp.thrust_n, m_nom, g)
        error_ned_m = (pos[0], pos[1], pos[2] + altitude_m)  # from the hover's point
        roll, thr = run.step(t, sp.roll_rad, thr, euler_from_quat(q)[0], vel[2], error_ned_m)
        send(quat_from_euler(roll, sp.pitch_rad, sp.yaw_rad), thr)
        advance(dt)
    return dataclasses.replace(run.result(dt), link_round_trip_s=link_round_trip_s)


def scenario_clock_args(identify: bool) -> list[str]:
    """The SITL's arguments (``sitl run``) that pair a ``fly --identify`` flight with a plain one: its
    scenario's clock starts one in-flight identification hover late (``--scenario-start-s``), so a wind step
    or a payload at ``t0_s`` meets the mission at the same instant as the plain flight's, and sinusoids at the
    same phase (the turbulence's draws differ). Nothing without ``identify``."""
    return ["--scenario-start-s", f"{IdentificationRun.in_flight().segment_s:g}"] if identify else []


def tuned(companion: CompanionConfig, found: Identified, observer_ratio: float = OBSERVER_RATIO) -> CompanionConfig:
    """``companion`` flying with what the identification found: the response, the thrust map from the
    hover thrust, the attitude reference model's bandwidth from the vehicle's own attitude lag
    (:func:`~companion.control.identify.reference_bandwidth_for`), and horizontal and vertical bandwidths
    within their loops' lags (:func:`~companion.control.identify.bandwidths_for`, its ``observer_ratio``;
    :func:`~companion.control.identify.vertical_bandwidths_for`), at the gain box's fastest corner."""
    c = companion.controller
    b = c.bsnn
    # every kind flies the same identified bandwidths (the comparisons stay paired), with the margin at
    # the gain box's fastest corner: measured per kind instead (pid and ladrc at their nominal gains,
    # 1.26x faster), bsnn's box cost it 20-47 % against ladrc on every identified vehicle but the two
    # stiff ones the 1.4x cap holds (docs/controller.md)
    ratio = corner_crossover_ratio(c.position_xy.gains, b.kp_bounds, b.kd_bounds, b.ki_bounds)
    wr = reference_bandwidth_for(found, c.limits.attitude_reference_rad_s)
    wc, wo = bandwidths_for(found, c.position_xy.omega_c_rad_s, c.position_xy.omega_o_rad_s, wr, corner_ratio=ratio,
                            observer_ratio=observer_ratio)
    xy = dataclasses.replace(c.position_xy, omega_c_rad_s=wc, omega_o_rad_s=wo)
    ratio_z = corner_crossover_ratio(c.position_z.gains, b.kp_bounds, b.kd_bounds, b.ki_bounds)
    wcz, woz = vertical_bandwidths_for(found, c.position_z.omega_c_rad_s, c.position_z.omega_o_rad_s,
                                       corner_ratio=ratio_z)
    z = dataclasses.replace(c.position_z, omega_c_rad_s=wcz, omega_o_rad_s=woz)
    limits = dataclasses.replace(c.limits, attitude_reference_rad_s=wr)
    m, g = c.model.mass_kg, c.model.gravity_m_s2
    thrust_map = dataclasses.replace(companion.thrust_map, kind="linear",
                                     max_thrust_n=m * g / found.hover_thrust_normalized)
    return dataclasses.replace(companion, thrust_map=thrust_map,
                               controller=dataclasses.replace(c, position_xy=xy, position_z=z, limits=limits,
                                                                 response=found.response()))


SLOWEST_RESPONSE = Identified(attitude_time_constant_s=0.34, attitude_delay_s=0.195, thrust_time_constant_s=0.081,
                              thrust_delay_s=0.09, hover_thrust_normalized=0.5, attitude_r2=1.0, thrust_r2=1.0)
"""The slowest response the companion takes off into unidentified (``fly --identify``): the zoo's heavy_550 (a
0.3 s PX4-style attitude loop, 80 ms motors, 40 ms of link each way) as the offline hover read it until it
held one channel at a time (``companion identify --zoo heavy_550`` now reads the attitude as τ 0.182 s after
0.195 s: τ plus dead time 0.38 s, the loop's 1/P 0.30 s and the link's 0.08 s, where this says 0.54 s). Kept:
slower than the vehicle is safe to take off on, and it is what every MAVLink number was measured with. Its
hover thrust is not used."""
CAUTIOUS_OBSERVER_RATIO = 1.5
"""The horizontal observer of the :func:`cautious` config at 12 ω_c, not the identified 16 ω_c
(:data:`~companion.control.identify.OBSERVER_RATIO`): the faster observer is earned by a response that was
measured, and this one is a guess. At 16 ω_c the identification hover of bsnn on heavy_550 in the zoo's
turbulent circle (seed 2, over MAVLink) no longer fitted the attitude (R² 0.70, the hover held on this
config), where at 12 ω_c it identifies the vehicle."""


def tuned_on_attitude(companion: CompanionConfig, attitude: tuple[float, float, float],
                      thrust_map: ThrustMapConfig, link_round_trip_s: float | None = None) -> CompanionConfig:
    """``companion`` tuned on a fit of the attitude alone (τ s, dead time s, R²; the thrust refused:
    :class:`~companion.control.identify.ThrustNotIdentified`): the horizontal loop and the reference model
    from the vehicle's attitude, the vertical loop as for the :data:`SLOWEST_RESPONSE`, and ``thrust_map``
    (the one flown so far) kept. The link's delays are the measured ``link_round_trip_s`` (s, TIMESYNC)
    split evenly when given, else the slowest response's (45 ms each way)."""
    tau, delay, r2 = attitude
    partial = dataclasses.replace(SLOWEST_RESPONSE, attitude_time_constant_s=tau, attitude_delay_s=delay,
                                  attitude_r2=r2, thrust_r2=0.0, link_round_trip_s=link_round_trip_s)
    return dataclasses.replace(tuned(companion, partial), thrust_map=thrust_map)


def without_learning(companion: CompanionConfig) -> CompanionConfig:
    """``companion`` with its gain networks' learning off (η = 0: ``bsnn`` flies its nominal gains, the
    ``ladrc`` law): what every identification hover is flown on, so that it measures the vehicle and not
    the adaptation. The retune restores the configured rate (:func:`tuned` of the flight's own config)."""
    c = companion.controller
    return dataclasses.replace(companion, controller=dataclasses.replace(
        c, bsnn=dataclasses.replace(c.bsnn, learning_rate_per_s=0.0)))


def cautious(companion: CompanionConfig, link_round_trip_s: float | None = None) -> CompanionConfig:
    """``companion`` with the bandwidths and response model :func:`tuned` gives the :data:`SLOWEST_RESPONSE`,
    its own thrust map kept: what ``fly --identify`` takes off and flies its identification hover on, before
    it knows the vehicle, and what a flight falls back to on a limit cycle
    (:class:`~companion.flight.safety.LimitCycleDetector`), there with the link's round trip (s) measured so
    far (``link_round_trip_s``, split evenly; ``None``: the slowest response's). The defaults themselves
    limit-cycle behind heavy_550's loop (offline, steady wind: rotor saturation 53–73 %, 2–3 m; over MAVLink,
    impacts; both with the limit-cycle guard off); this flies it (bsnn 0.043 m) and the stiff ones too
    (racer_250 0.010 m, micro_30g 0.007 m, iris_450 0.017 m; ``companion sim --zoo NAME --scenario
    configs/scenarios/zoo_hover_wind.toml --config`` its overlay)."""
    slowest = dataclasses.replace(SLOWEST_RESPONSE, link_round_trip_s=link_round_trip_s)
    return dataclasses.replace(tuned(companion, slowest, observer_ratio=CAUTIOUS_OBSERVER_RATIO),
                               thrust_map=companion.thrust_map)


def limit_cycle_fallback(companion: CompanionConfig, link_round_trip_s: float | None = None,
                         vertical: bool = False) -> CompanionConfig | None:
    """What a flight on ``companion`` falls back to when its position loop limit-cycles
    (:class:`~companion.flight.safety.LimitCycleDetector`): :func:`cautious` of it, its thrust map and gain
    networks kept, with the link's measured ``link_round_trip_s`` (s), or ``None`` when the loop that swings,
    the horizontal one (or the vertical, ``vertical``), is no faster than that already (a cautious flight, or
    one tuned slower still: there is nothing slower to fall back to, and the vehicle's own LAND takes over)."""
    fallback = cautious(companion, link_round_trip_s)
    name = "position_z" if vertical else "position_xy"
    flown = getattr(companion.controller, name).omega_c_rad_s
    if getattr(fallback.controller, name).omega_c_rad_s >= flown * (1.0 - 1e-9):
        return None
    return fallback


def overlay_toml(companion: CompanionConfig, thrust_map: bool = True) -> str:
    """The overlay on default.toml that flies a tuned config (the keys :func:`tuned` changes; without
    ``thrust_map`` when the vehicle's spec gives it)."""
    c = companion.controller
    r = c.response
    return (f"[controller.position_xy]\nomega_c_rad_s = {c.position_xy.omega_c_rad_s:.3f}\n"
            f"omega_o_rad_s = {c.position_xy.omega_o_rad_s:.2f}\n\n"
            f"[controller.position_z]\nomega_c_rad_s = {c.position_z.omega_c_rad_s:.3f}\n"
            f"omega_o_rad_s = {c.position_z.omega_o_rad_s:.2f}\n\n[controller.limits]\n"
            f"attitude_reference_rad_s = {c.limits.attitude_reference_rad_s:.2f}\n\n[controller.response]\n"
            f"attitude_time_constant_s = {r.attitude_time_constant_s:.3f}\n"
            f"attitude_delay_s = {r.attitude_delay_s:.3f}\n"
            f"thrust_time_constant_s = {r.thrust_time_constant_s:.3f}\nsetpoint_delay_s = {r.setpoint_delay_s:.3f}\n"
            f"telemetry_delay_s = {r.telemetry_delay_s:.3f}\n"
            + (f"\n[thrust_map]\nkind = \"linear\"\nmax_thrust_n = {companion.thrust_map.max_thrust_n:.3f}\n"
               if thrust_map else ""))

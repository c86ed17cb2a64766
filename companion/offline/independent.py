"""A quadrotor written apart from ``sitl/physics``, to fly the controller through its public API alone.

Issue 9 began with the controller dropped into someone else's simulator and oscillating there, where the
product's own SITL had shown nothing. Every later number came from ``sitl/physics`` (the offline
simulator, the zoo, the SITL over MAVLink). This module is the other simulator again, built from textbook
parts and sharing no code with ``sitl``: what a user of ``ThrustAttitudeController(ControllerConfig(kind),
dt)`` would write to try it, with the defaults and only the mass and the thrust limits changed.

The vehicle (NED world, FRD body, ``q_nb`` Hamilton scalar-first, SI units):

- translation: ``m v̇ = m g e_z − T R(q) e_z + F_body + F_rotor``, with body drag
  ``F_body = −(c_1 + c_2 |v_a|) v_a`` on the air-relative velocity ``v_a = v − w`` and rotor drag
  ``F_rotor = −(T / (m g)) m R D Rᵀ v_a``, ``D = diag(d, d, 0)`` (the induced drag and blade flapping
  linear in the in-plane airspeed and in the thrust: Faessler, Franchi and Scaramuzza, "Differential
  flatness of quadrotor dynamics subject to rotor drag", RA-L 2018, which identified coefficients of a few
  tenths per second on their vehicle; this takes 0.3 /s);
- its own attitude loop, as an autopilot flies one: a rate command proportional to the attitude error,
  ``ω_cmd = k_att · 2 sgn(q_e0) q_e,vec`` (``q_e = q⁻¹ ⊗ q_sp``), which the body rates follow through the
  motors' first-order lag ``τ_m``; the collective thrust follows its command through the same lag, within
  ``[0, T_max]``. The setpoint's body-rate feed-forward is added to ``ω_cmd`` only by a vehicle that
  :attr:`~IndependentQuad.takes_rate_feedforward` (ArduCopter does); by default it is dropped, as PX4 drops
  the roll and pitch rates beside an attitude;
- or, flown on torques (the paper's six-channel scheme, :meth:`IndependentPlant.send_torques`), the rigid
  body's rotation ``J ω̇ = τ − ω × J ω`` on the torques produced, which follow their command through the
  motors' lag (no mixer: no rotor saturation);
- the link and the estimator, when set: setpoints and telemetry each delayed, white noise on position,
  velocity, attitude and rates, and the accelerometer's specific force (noise-free);
- wind: a steady vector plus, per NED axis, a first-order Gauss–Markov turbulence of std ``σ`` and
  correlation time ``τ_w`` (the low-order form of the Dryden model), sampled exactly at the physics step;
- integration: classical Runge–Kutta (RK4) at ``physics_hz`` with the inputs held over each control period,
  the quaternion renormalised after each step. (The product's simulator is RK4 at 1 kHz too, but of the
  rigid body's rotation with rotors, a mixer and a cascaded PID attitude loop; here the attitude is
  kinematic, the body rates following their command through the motors' lag, and the drag, the turbulence
  and the wind are this module's own.)

By default the controller sees the true state at its own rate, without noise or delay: what is measured is
how it answers dynamics it was not tuned on, not a noise floor.
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.config import CompanionConfig, load_companion
from companion.control import ControllerConfig, PaperController, Reference, ThrustAttitudeController, VehicleState
from companion.control.identify import Identified
from companion.flight.identification import fly_identification_hover, tuned

__all__ = ["IndependentQuad", "IndependentPlant", "Case", "CASES", "fly_independent", "controller_config_for",
           "companion_config_for", "identify_independent", "run_independent_bench", "VEHICLES",
           "attitude_mean_delay_s"]

G_M_S2 = 9.81


@dataclass(frozen=True, slots=True)
class IndependentQuad:
    """The vehicle (module docstring): a 1.2 kg quadrotor of thrust-to-weight 2.5 with a stiff attitude loop
    (23 rad/s, issue 9's) and 5 ms motors; body drag 0.57 N at 3 m/s (its quadratic part, 0.27 N, a
    drag area of about 0.05 m² at C_d 1: the order of a 450-class frame with its arms and battery), rotor drag
    d = 0.3 /s."""

    mass_kg: float = 1.2
    thrust_to_weight: float = 2.5
    attitude_gain_rad_s: float = 23.0
    motor_time_constant_s: float = 0.005
    drag_linear_n_s_m: float = 0.1
    drag_quadratic_n_s2_m2: float = 0.03
    rotor_drag_per_s: float = 0.3
    takes_rate_feedforward: bool = False
    inertia_kg_m2: tuple[float, float, float] = (0.012, 0.012, 0.022)
    """About the FRD axes (kg m²), used when the vehicle is flown on torques (:meth:`IndependentPlant.send_torques`):
    below PX4's Gazebo Iris (1.5 kg on a 0.22 m arm: 0.029, 0.029, 0.055, configs/zoo/iris_450.toml) for a
    lighter frame on a shorter arm."""
    setpoint_delay_s: float = 0.0
    telemetry_delay_s: float = 0.0
    position_noise_m: float = 0.0
    velocity_noise_m_s: float = 0.0
    attitude_noise_rad: float = 0.0
    rate_noise_rad_s: float = 0.0
    """The link (s each way; whole physics steps for setpoints, whole control periods for telemetry) and the
    estimator's white noise (stds per axis; the attitude's a small rotation about each body axis)."""

    @property
    def thrust_max_n(self) -> float:
        return self.thrust_to_weight * self.mass_kg * G_M_S2


@dataclass(frozen=True, slots=True)
class Case:
    """One flight: the reference (a circle of ``radius_m`` and ``period_s``, or a hover at radius 0) at 2 m,
    and the air (NED wind, m/s; turbulence std, m/s, and correlation time, s)."""

    name: str
    radius_m: float
    period_s: float
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_m_s: float = 0.0
    turbulence_time_s: float = 1.0
    duration_s: float = 20.0


CASES = (Case("circle_calm", 1.0, 6.0), Case("hover_wind", 0.0, 6.0, wind_ned_m_s=(3.0, 0.0, 0.0)),
         Case("circle_turbulence", 1.0, 6.0, wind_ned_m_s=(2.0, 0.0, 0.0), turbulence_m_s=1.0))
"""Issue 9's three cases: a 1 m circle of 6 s in calm air, a hover in a steady 3 m/s wind, the circle in
1 m/s of turbulence on a 2 m/s wind; 20 s each."""


def controller_config_for(vehicle: IndependentQuad, kind: str) -> ControllerConfig:
    """The defaults with only the mass and the thrust limits changed (the README's "own simulator" use; the
    limits as the zoo's, :meth:`~companion.control.config.LimitsConfig.for_vehicle_thrust`)."""
    cfg = ControllerConfig(kind=kind)
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, mass_kg=vehicle.mass_kg),
                               limits=cfg.limits.for_vehicle_thrust(vehicle.thrust_max_n))


# Written here rather than taken from mavlink_bridge.common.frames, which the controller itself uses: an error
# shared by the controller's frame math and the plant's would cancel and go unseen.
def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product ``a ⊗ b`` (scalar first)."""
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return np.array([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                     a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])


def _rot(q: np.ndarray) -> np.ndarray:
    """R(q_nb): body FRD → NED."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _reference(case: Case, t: float) -> Reference:
    """The circle about the origin at 2 m (NED z −2), from (r, 0) turning from north toward east, or the
    hover at the origin; position, velocity and acceleration exact."""
    if case.radius_m == 0.0:
        return Reference((0.0, 0.0, -2.0))
    w = 2.0 * math.pi / case.period_s
    r = case.radius_m
    c, s = math.cos(w * t), math.sin(w * t)
    return Reference((r * c, r * s, -2.0), (-r * w * s, r * w * c, 0.0), (-r * w * w * c, -r * w * w * s, 0.0))


def _turbulence(case: Case, n: int, dt: float, seed: int) -> np.ndarray:
    """(n, 3) NED gusts (m/s): per axis ``x_{k+1} = a x_k + σ √(1 − a²) w_k``, ``a = e^{−dt/τ_w}``, started
    stationary."""
    if case.turbulence_m_s == 0.0:
        return np.zeros((n, 3))
    rng = np.random.default_rng(seed)
    a = math.exp(-dt / case.turbulence_time_s)
    w = rng.standard_normal((n, 3)) * case.turbulence_m_s
    out = np.empty((n, 3))
    out[0] = w[0]
    b = math.sqrt(1.0 - a * a)
    for k in range(1, n):
        out[k] = a * out[k - 1] + b * w[k]
    return out


class IndependentPlant:
    """The vehicle of the module docstring, stepped as a user's simulator would be: :meth:`measured` (the true
    state), :meth:`send` (an attitude and a thrust to fly), :meth:`advance` (RK4 at ``physics_hz``, the inputs
    held). It starts hovering level at ``position_ned_m``, its thrust at the weight."""

    def __init__(self, vehicle: IndependentQuad, case: Case, seed: int = 1, physics_hz: float = 1000.0,
                 position_ned_m: tuple[float, float, float] = (0.0, 0.0, -2.0),
                 velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.vehicle = vehicle
        self.h_s = 1.0 / physics_hz
        self.wind_ned_m_s = np.asarray(case.wind_ned_m_s, float)
        self._gusts = _turbulence(case, int(round(case.duration_s * physics_hz)) + 2, self.h_s, seed)
        self._k = 0  # physics steps taken
        self._d_rotor = np.diag([vehicle.rotor_drag_per_s, vehicle.rotor_drag_per_s, 0.0])
        # x = [p(3), v(3), q(4), ω(3), T, τ(3)]: τ the torque produced, when flown on torques
        self.x = np.concatenate([position_ned_m, velocity_ned_m_s, [1.0, 0.0, 0.0, 0.0], np.zeros(3),
                                 [vehicle.mass_kg * G_M_S2], np.zeros(3)])
        self._inertia = np.asarray(vehicle.inertia_kg_m2, float)
        self._torque_cmd: np.ndarray | None = None  # None: the vehicle's own attitude loop flies
        self._q_sp = np.array([1.0, 0.0, 0.0, 0.0])
        self._rates_ff = np.zeros(3)
        self._thrust_cmd_n = vehicle.mass_kg * G_M_S2
        self._sent: deque[tuple[float, np.ndarray, np.ndarray, float, np.ndarray | None]] = deque()  # on their way
        self._seen: deque[tuple[float, np.ndarray, np.ndarray]] = deque(  # states on their way back, with
            [(0.0, self.x.copy(), np.array([0.0, 0.0, -G_M_S2]))])          # the specific force (FRD, m/s²)
        self._noise = np.random.default_rng([seed, 2])

    @property
    def t_s(self) -> float:
        return self._k * self.h_s

    def measured(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                tuple[float, float, float, float], tuple[float, float, float]]:
        """NED position (m), NED velocity (m/s), ``q_nb``, FRD body rates (rad/s): the state of
        ``telemetry_delay_s`` ago with the vehicle's noise (the truth, without a link or noise)."""
        veh = self.vehicle
        while len(self._seen) > 1 and self._seen[1][0] <= self.t_s - veh.telemetry_delay_s + 1e-9:
            self._seen.popleft()
        x = self._seen[0][1].copy()
        if veh.position_noise_m or veh.velocity_noise_m_s or veh.attitude_noise_rad or veh.rate_noise_rad_s:
            n = self._noise.standard_normal(12)
            x[0:3] += veh.position_noise_m * n[0:3]
            x[3:6] += veh.velocity_noise_m_s * n[3:6]
            half = 0.5 * veh.attitude_noise_rad * n[6:9]
            x[6:10] = _qmul(x[6:10], np.array([1.0, *half]))
            x[6:10] /= np.linalg.norm(x[6:10])
            x[10:13] += veh.rate_noise_rad_s * n[9:12]
        return (float(x[0]), float(x[1]), float(x[2])), (float(x[3]), float(x[4]), float(x[5])), \
            (float(x[6]), float(x[7]), float(x[8]), float(x[9])), (float(x[10]), float(x[11]), float(x[12]))

    def specific_force(self) -> tuple[float, float, float]:
        """The accelerometer (FRD, m/s²; ``(0, 0, −g)`` at hover), of the same instant as :meth:`measured`'s
        state, noise-free."""
        f = self._seen[0][2]
        return float(f[0]), float(f[1]), float(f[2])

    def send(self, q_nb: tuple[float, float, float, float], thrust_n: float,
             rates_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """The attitude setpoint (``q_nb``), collective thrust (N, clipped to ``[0, T_max]``) and body-rate
        feed-forward (FRD, rad/s; used when the vehicle :attr:`~IndependentQuad.takes_rate_feedforward`),
        flown ``setpoint_delay_s`` from now."""
        rates = np.asarray(rates_frd_rad_s, float) if self.vehicle.takes_rate_feedforward else np.zeros(3)
        self._sent.append((self.t_s + self.vehicle.setpoint_delay_s, np.asarray(q_nb, float), rates,
                           min(max(thrust_n, 0.0), self.vehicle.thrust_max_n), None))

    def send_torques(self, thrust_n: float, torque_frd_n_m: tuple[float, float, float]) -> None:
        """Fly on a collective thrust (N) and FRD body torques (N·m), as the paper's six-channel scheme
        commands (:class:`~companion.control.controller.PaperController`): the vehicle's own attitude loop is
        bypassed, the torques produced follow their command through the motors' lag and turn the rigid body,
        ``J ω̇ = τ − ω × J ω``; ``setpoint_delay_s`` from now."""
        self._sent.append((self.t_s + self.vehicle.setpoint_delay_s, self._q_sp, self._rates_ff,
                           min(max(thrust_n, 0.0), self.vehicle.thrust_max_n), np.asarray(torque_frd_n_m, float)))

    def tilt_deg(self) -> float:
        return math.degrees(math.acos(min(1.0, max(-1.0, _rot(self.x[6:10])[2, 2]))))

    def _deriv(self, x: np.ndarray, gust: np.ndarray) -> np.ndarray:
        veh = self.vehicle
        m = veh.mass_kg
        v, q, om, thrust_n = x[3:6], x[6:10], x[10:13], x[13]  # NED m/s, q_nb, FRD rad/s, N
        r = _rot(q)
        va = v - self.wind_ned_m_s - gust
        f_body = -(veh.drag_linear_n_s_m + veh.drag_quadratic_n_s2_m2 * float(np.linalg.norm(va))) * va
        f_rotor = -(thrust_n / (m * G_M_S2)) * m * (r @ self._d_rotor @ r.T @ va)
        acc_ned = np.array([0.0, 0.0, G_M_S2]) + (-thrust_n * r[:, 2] + f_body + f_rotor) / m
        qdot = 0.5 * _qmul(q, np.array([0.0, *om]))
        tau_motor_s = veh.motor_time_constant_s
        thrust_dot = (self._thrust_cmd_n - thrust_n) / tau_motor_s
        if self._torque_cmd is not None:  # the rigid body on the torques produced (FRD, N m)
            torque_n_m = x[14:17]
            omdot = (torque_n_m - np.cross(om, self._inertia * om)) / self._inertia
            torque_dot = (self._torque_cmd - torque_n_m) / tau_motor_s
            return np.concatenate([v, acc_ned, qdot, omdot, [thrust_dot], torque_dot])
        qe = _qmul(np.array([q[0], -q[1], -q[2], -q[3]]), self._q_sp)
        om_cmd = veh.attitude_gain_rad_s * 2.0 * math.copysign(1.0, qe[0]) * qe[1:] + self._rates_ff
        return np.concatenate([v, acc_ned, qdot, (om_cmd - om) / tau_motor_s, [thrust_dot], np.zeros(3)])

    def advance(self, dt_s: float) -> None:
        """Run ``dt_s`` on (whole physics steps) with the last inputs held."""
        h, x = self.h_s, self.x
        for _ in range(int(round(dt_s / h))):
            while self._sent and self._sent[0][0] <= self.t_s + 1e-9:
                _, self._q_sp, self._rates_ff, self._thrust_cmd_n, torque = self._sent.popleft()
                if torque is not None:
                    self._torque_cmd = torque
            k = min(self._k, len(self._gusts) - 2)
            g0, g1 = self._gusts[k], self._gusts[k + 1]
            gm = 0.5 * (g0 + g1)
            k1 = self._deriv(x, g0)
            k2 = self._deriv(x + 0.5 * h * k1, gm)
            k3 = self._deriv(x + 0.5 * h * k2, gm)
            k4 = self._deriv(x + h * k3, g1)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            x[6:10] /= np.linalg.norm(x[6:10])
            x[13] = min(max(x[13], 0.0), self.vehicle.thrust_max_n)
            self._k += 1
        if not np.isfinite(x).all():
            raise FloatingPointError("the independent vehicle's state left the reals")
        self.x = x
        k = min(self._k, len(self._gusts) - 1)
        acc_ned = self._deriv(x, self._gusts[k])[3:6]
        self._seen.append((self.t_s, x.copy(), _rot(x[6:10]).T @ (acc_ned - np.array([0.0, 0.0, G_M_S2]))))


def fly_independent(kind: str, case: Case, vehicle: IndependentQuad = IndependentQuad(), control_hz: float = 100.0,
                    physics_hz: float = 1000.0, seed: int = 1, config: ControllerConfig | None = None,
                    fold: bool = True, six_channel: bool = False) -> dict[str, float]:
    """Fly ``case`` with the controller ``kind`` on the defaults with only the mass and the thrust limits
    changed (:func:`controller_config_for`), or on ``config``; the vehicle starts hovering on the reference's
    first point. ``six_channel``: the paper's scheme (:class:`~companion.control.controller.PaperController`,
    its model's inertia the vehicle's) flies the vehicle on torques (:meth:`IndependentPlant.send_torques`)
    instead of sending its attitude loop an attitude. Returns the position RMSE (m) over the whole flight, the
    largest tilt (deg) over it and over its last half, the fraction of control periods whose thrust command
    reached a limit, the std of the thrust over the last half as a fraction of ``T_max``, and the RMS of the
    roll and pitch rates over the last half (rad/s; a limit cycle shows in those three)."""
    dt_c = 1.0 / control_hz
    steps = int(round(case.duration_s * control_hz))
    ref0 = _reference(case, 0.0)
    plant = IndependentPlant(vehicle, case, seed, physics_hz, ref0.position_ned_m, ref0.velocity_ned_m_s)
    cfg = config or controller_config_for(vehicle, kind)
    six = PaperController(dataclasses.replace(cfg, model=dataclasses.replace(
        cfg.model, inertia_kg_m2=vehicle.inertia_kg_m2)), dt_c) if six_channel else None
    ctl = six.outer if six is not None else ThrustAttitudeController(cfg, dt_c)
    err2, tilt_max, tilt_late, at_limit, thrust_late, rates_late = 0.0, 0.0, 0.0, 0, [], []
    t_max_n = vehicle.thrust_max_n
    lim = ctl.config.limits
    folded = fold and not vehicle.takes_rate_feedforward
    for k in range(steps):
        t = k * dt_c
        pos, vel, q, rates = plant.measured()
        state = VehicleState(pos, vel, q, rates, specific_force_frd_m_s2=plant.specific_force())
        ref = _reference(case, t)
        if six is not None:
            cmd = six.update(t, state, ref, dt_c)
            sp = cmd.setpoint
            plant.send_torques(cmd.thrust_n, cmd.torque_frd_n_m)
        else:
            sp = ctl.update(t, state, ref, dt_c)
            plant.send(ctl.attitude_without_rates(sp) if folded else sp.q_nb, sp.thrust_n, sp.body_rate_ff_frd_rad_s)
        at_limit += sp.thrust_n <= lim.thrust_min_n or sp.thrust_n >= lim.thrust_max_n
        plant.advance(dt_c)
        # scored against the reference at the step's end
        err2 += float(np.sum((plant.x[0:3] - np.asarray(_reference(case, t + dt_c).position_ned_m)) ** 2))
        tilt = plant.tilt_deg()
        tilt_max = max(tilt_max, tilt)
        if k >= steps // 2:
            tilt_late = max(tilt_late, tilt)
            thrust_late.append(min(max(sp.thrust_n, 0.0), t_max_n) / t_max_n)
            rates_late.append(plant.x[10:12].copy())
    return {"rmse_position_m": math.sqrt(err2 / steps), "max_tilt_deg": tilt_max, "max_tilt_late_deg": tilt_late,
            "thrust_limit_fraction": at_limit / steps, "thrust_std_late": float(np.std(thrust_late)),
            "rate_rms_late_rad_s": float(np.sqrt(np.mean(np.square(rates_late))))}


def companion_config_for(vehicle: IndependentQuad, kind: str) -> CompanionConfig:
    """default.toml's companion with :func:`controller_config_for`'s controller and a linear thrust map at
    ``T_max`` (what :func:`~companion.flight.identification.tuned` retunes)."""
    base = load_companion(None)
    return dataclasses.replace(base, controller=controller_config_for(vehicle, kind),
                               thrust_map=dataclasses.replace(base.thrust_map, kind="linear",
                                                              max_thrust_n=vehicle.thrust_max_n))


def identify_independent(vehicle: IndependentQuad, kind: str = "bsnn",
                         seed: int = 1) -> tuple[Identified, ControllerConfig]:
    """The identification hover (:func:`~companion.flight.identification.fly_identification_hover`) flown on
    the independent vehicle in calm air at 2 m, and the ``kind`` controller :func:`tuned` on what it found."""
    companion = companion_config_for(vehicle, kind)
    hover = IndependentPlant(vehicle, Case("hover_calm", 0.0, 6.0, duration_s=30.0), seed)
    t_max_n = vehicle.thrust_max_n  # the linear thrust map's full scale
    found = fly_identification_hover(companion, hover.measured, lambda q, thr: hover.send(q, thr * t_max_n),
                                     hover.advance,
                                     link_round_trip_s=vehicle.setpoint_delay_s + vehicle.telemetry_delay_s)
    return found, tuned(companion, found).controller


VEHICLES = {"stiff": IndependentQuad(),
            "sluggish": IndependentQuad(attitude_gain_rad_s=5.0, motor_time_constant_s=0.05),
            "sluggish, linked": IndependentQuad(attitude_gain_rad_s=5.0, motor_time_constant_s=0.05,
                                                setpoint_delay_s=0.02, telemetry_delay_s=0.02,
                                                position_noise_m=0.003, velocity_noise_m_s=0.01,
                                                attitude_noise_rad=0.002, rate_noise_rad_s=0.005)}
"""The bench's three: issue 9's stiff loop (23 rad/s, 5 ms motors); a sluggish one (5 rad/s, 50 ms motors, a
critically damped attitude response of 0.2 s: a PX4 loop at low gain); and the sluggish one behind 20 ms of
link each way with the zoo scenarios' white estimator noise (3 mm, 1 cm/s, 0.002 rad, 0.005 rad/s). All drop
the rate feed-forward, as PX4 does."""
KINDS = ("pid", "ladrc", "bsnn")


def attitude_mean_delay_s(vehicle: IndependentQuad) -> float:
    """The mean delay (s) from an attitude setpoint sent to the attitude measured: the link both ways and the
    vehicle's loop ``τ_m s² + s + k_att``, whose mean delay is ``1/k_att`` (−d/ds of its log at s = 0); what a
    lag and a dead time fitted to the response add up to (:class:`~companion.control.identify.Identified`)."""
    return 1.0 / vehicle.attitude_gain_rad_s + vehicle.setpoint_delay_s + vehicle.telemetry_delay_s


SIX_CHANNEL_MOTORS_S = (0.005, 0.02, 0.05)
"""The motor time constants the six-channel scheme is flown behind (the stiff vehicle on torques; s)."""
SIX_CHANNEL_HZ = 250.0
"""The six-channel scheme's control rate (the offline simulator's)."""
RAW_ERROR_KIND = "bsnn_raw_error"
"""The six-channel bench's ``bsnn`` with ``learning_filter = "none"``: its networks learning from the raw error."""


BenchJob = tuple[str, str, str, str, ControllerConfig | None, float | None]
"""(vehicle, config label, case, kind, the controller's config or None for the defaults, the six-channel
flight's motor time constant in s or None for a thrust-attitude flight)."""


def _bench_one(job: BenchJob) -> tuple[tuple[str, str, str, str], dict[str, float]]:
    vehicle, label, case, kind, cfg, motor_s = job
    by_name = {c.name: c for c in CASES}
    if motor_s is not None:
        v = dataclasses.replace(VEHICLES[vehicle], motor_time_constant_s=motor_s)
        if kind == RAW_ERROR_KIND:  # bsnn with its networks learning from the raw error
            base = controller_config_for(v, "bsnn")
            cfg = dataclasses.replace(base, bsnn=dataclasses.replace(base.bsnn, learning_filter="none"))
        return (vehicle, label, case, kind), fly_independent(
            "bsnn" if kind == RAW_ERROR_KIND else kind, by_name[case], v, control_hz=SIX_CHANNEL_HZ, config=cfg,
            six_channel=True)
    return (vehicle, label, case, kind), fly_independent(kind, by_name[case], VEHICLES[vehicle], config=cfg,
                                                         fold=label != "defaults, rates dropped")


def run_independent_bench(out_dir: str | Path = "out/bench", workers: int = 2) -> str:
    """Issue 9's table again, in this module's simulator: each vehicle of :data:`VEHICLES` on the defaults
    (mass and thrust limits changed) with the rate feed-forward dropped and with it folded into the attitude
    (:meth:`~companion.control.controller.ThrustAttitudeController.attitude_without_rates`), and after its
    identification hover; then the paper's six-channel scheme flying the stiff vehicle on torques behind
    motors of :data:`SIX_CHANNEL_MOTORS_S`. Writes ``independent.md`` and ``independent.json`` into
    ``out_dir``."""
    found = {v: identify_independent(q) for v, q in VEHICLES.items()}
    labels = ("defaults, rates dropped", "defaults", "identified")
    jobs: list[BenchJob] = [(v, label, c.name, k, found[v][1].with_kind(k) if label == "identified" else None, None)
                            for v in VEHICLES for label in labels for c in CASES for k in KINDS]
    six_labels = {f"six-channel {m:g}": m for m in SIX_CHANNEL_MOTORS_S}
    jobs += [("stiff", label, c.name, k, None, m) for label, m in six_labels.items() for c in CASES
             for k in (*KINDS, RAW_ERROR_KIND)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        res = dict(pool.map(_bench_one, jobs))
    lines = ["# The controller in a simulator apart from the product's", "",
             "companion.offline.independent: RK4 rigid-body translation with body and rotor drag, the vehicle's "
             "own P attitude loop on first-order motors, Gauss-Markov turbulence; the controller through "
             "`ThrustAttitudeController` alone, at 100 Hz, on the true state (the third vehicle's behind its link and "
             "noise). 1.2 kg, thrust-to-weight 2.5; issue 9's three cases, 20 s each, RMSE of position on the truth.",
             "",
             "| vehicle | identified τ + dead time [s] (the loop's mean delay) | hover thrust (truth) | "
             "ω_c xy, z [rad/s] |",
             "|---|---|---|---|"]
    for v, (f, cfg) in found.items():
        lines.append(f"| {v} | {f.attitude_time_constant_s + f.attitude_delay_s:.3f} "
                     f"({attitude_mean_delay_s(VEHICLES[v]):.3f}) | {f.hover_thrust_normalized:.4f} "
                     f"({1.0 / VEHICLES[v].thrust_to_weight:.4f}) | {cfg.position_xy.omega_c_rad_s:.2f}, "
                     f"{cfg.position_z.omega_c_rad_s:.2f} |")
    lines += ["", "| vehicle | config | case | pid [m] | ladrc [m] (÷ pid) | bsnn [m] (÷ pid) | "
              "bsnn: tilt, last 10 s [°] | bsnn: thrust std, last 10 s [T_max] |", "|---|---|---|---|---|---|---|---|"]
    for v in VEHICLES:
        for label in labels:
            for c in CASES:
                p, la, b = (res[(v, label, c.name, k)] for k in KINDS)
                pr = p["rmse_position_m"]
                lines.append(f"| {v} | {label} | {c.name} | {pr:.4f} | {la['rmse_position_m']:.4f} "
                             f"({la['rmse_position_m'] / pr:.2f}) | {b['rmse_position_m']:.4f} "
                             f"({b['rmse_position_m'] / pr:.2f}) | {b['max_tilt_late_deg']:.1f} | "
                             f"{b['thrust_std_late']:.4f} |")
    lines += ["", "## The paper's six-channel scheme on torques", "",
              f"`PaperController` at {SIX_CHANNEL_HZ:g} Hz flies the stiff vehicle on a thrust and body torques "
              "(the rigid body's rotation, J = diag(0.012, 0.012, 0.022) kg m² in the controller's model too, the "
              "torques through the motors' lag), the defaults with the mass, thrust limits and inertia changed. "
              "The roll and pitch rates' RMS over the last 10 s: the 1 m circle itself turns at 0.09 rad/s. "
              "`bsnn` learns on the error low-passed at each channel's ω_c (`learning_filter = \"auto\"` in this "
              "scheme); *raw* is `bsnn` learning from the error as measured (`\"none\"`).", "",
              "| motors [ms] | case | pid [m] | ladrc [m] (÷ pid) | bsnn [m] (÷ pid) | raw [m] (÷ pid) | rate RMS, "
              "last 10 s, pid / ladrc / bsnn / raw [rad/s] |", "|---|---|---|---|---|---|---|"]
    for label, motor_s in six_labels.items():
        for c in CASES:
            p, *rest = (res[("stiff", label, c.name, k)] for k in (*KINDS, RAW_ERROR_KIND))
            pr = p["rmse_position_m"]
            cells = " | ".join(f"{m['rmse_position_m']:.4f} ({m['rmse_position_m'] / pr:.2f})" for m in rest)
            rates = " / ".join(f"{m['rate_rms_late_rad_s']:.3f}" for m in (p, *rest))
            lines.append(f"| {1000 * motor_s:g} | {c.name} | {pr:.4f} | {cells} | {rates} |")
    text = "\n".join(lines) + "\n"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "independent.md").write_text(text)
    (out / "independent.json").write_text(json.dumps({
        "identified": {v: dataclasses.asdict(f) for v, (f, _) in found.items()},
        "flights": [{"vehicle": v, "config": label, "case": c, "kind": k, **m}
                    for (v, label, c, k), m in res.items()]}, indent=1) + "\n")
    return text

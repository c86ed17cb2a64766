"""The controller's public API: hover equilibrium, yaw handling, guards against non-finite input."""
import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control import (
    CONTROLLER_KINDS,
    ControllerConfig,
    PaperController,
    Reference,
    ResponseConfig,
    ThrustAttitudeController,
    VehicleState,
    controller_for_mass,
    hover_reference,
)
from mavlink_bridge.common.frames import euler_from_quat, quat_from_euler
from mavlink_bridge.common.schema import ConfigError

LEVEL = (1.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
@pytest.mark.parametrize("cls", [ThrustAttitudeController, PaperController])
def test_hover_equilibrium_gives_weight_and_level(kind, cls):
    cfg = ControllerConfig(kind=kind)
    ctl = cls(cfg, 0.01)
    state = VehicleState((1.0, 2.0, -3.0), (0.0, 0.0, 0.0), LEVEL)
    for k in range(100):
        out = ctl.update(k * 0.01, state, hover_reference(1.0, 2.0, 3.0), 0.01)
    sp = out if cls is ThrustAttitudeController else out.setpoint
    assert sp.thrust_n == pytest.approx(cfg.model.mass_kg * cfg.model.gravity_m_s2, rel=1e-9)
    assert sp.q_nb == pytest.approx(LEVEL, abs=1e-9)
    if cls is PaperController:
        assert out.torque_frd_n_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


@pytest.mark.parametrize("kind", ["ladrc", "bsnn"])
def test_hover_equilibrium_holds_through_a_modelled_thrust_lag_and_after_a_reset(kind):
    # the attitude observer input predicts with the thrust delayed by the round trip and lagged by the motors:
    # started (and restarted) in equilibrium it must believe the rotors already give the weight. Starting the lag
    # from zero thrust read the hover as held up by g: the thrust fell by a third, heavy_550 dropped 0.11 m
    response = ResponseConfig(thrust_time_constant_s=0.08, setpoint_delay_s=0.04, telemetry_delay_s=0.05)
    cfg = ControllerConfig(kind=kind, observer_input="attitude", response=response)
    weight = cfg.model.mass_kg * cfg.model.gravity_m_s2
    ctl = ThrustAttitudeController(cfg, 0.01)
    state = VehicleState((1.0, 2.0, -3.0), (0.0, 0.0, 0.0), LEVEL)
    for restart in range(2):
        thrusts = [ctl.update(k * 0.01, state, hover_reference(1.0, 2.0, 3.0), 0.01).thrust_n for k in range(60)]
        assert thrusts == pytest.approx([weight] * 60, rel=1e-6), restart
        ctl.reset(state)


def test_contract_every_kind_returns_finite_typed_output():
    state = VehicleState((0.3, -0.2, -1.8), (0.1, 0.0, 0.2), quat_from_euler(0.05, -0.03, 0.4), (0.1, 0.0, -0.1))
    ref = Reference((0.0, 0.0, -2.0), (0.5, 0.0, 0.0), (0.0, 0.2, 0.0), 0.5, 0.1)
    for kind in CONTROLLER_KINDS:
        out = PaperController(ControllerConfig(kind=kind), 0.004).update(0.0, state, ref, 0.004)
        values = (out.thrust_n, *out.torque_frd_n_m, *out.setpoint.q_nb, *out.setpoint.body_rate_ff_frd_rad_s)
        assert all(isinstance(v, float) and math.isfinite(v) for v in values)
        assert sum(q * q for q in out.setpoint.q_nb) == pytest.approx(1.0)


def _settle(ctl, state, ref, steps=50, dt=0.01):
    for k in range(steps):  # the setpoint passes a 20 rad/s reference model: give it 0.5 s
        sp = ctl.update(k * dt, state, ref, dt)
    return sp


def test_horizontal_command_is_rotated_by_the_reference_yaw():
    """Facing east (ψ* = 90°) and 1 m south of the reference: go north = to the left = roll left."""
    yaw = math.pi / 2
    sp = _settle(ThrustAttitudeController(ControllerConfig(kind="pid"), 0.01),
                 VehicleState((-1.0, 0.0, -2.0), (0.0, 0.0, 0.0), quat_from_euler(0.0, 0.0, yaw)),
                 hover_reference(0.0, 0.0, 2.0, yaw))
    roll, pitch, yaw_sp = euler_from_quat(sp.q_nb)
    assert roll < -0.05 and abs(pitch) < 1e-6 and yaw_sp == pytest.approx(yaw)
    # at ψ* = 0 the same error pitches the nose down (θ* < 0 accelerates north, eq. 7)
    sp0 = _settle(ThrustAttitudeController(ControllerConfig(kind="pid"), 0.01),
                  VehicleState((-1.0, 0.0, -2.0), (0.0, 0.0, 0.0), LEVEL), hover_reference(0, 0, 2.0))
    assert sp0.pitch_rad < -0.05 and abs(sp0.roll_rad) < 1e-6


def test_attitude_setpoint_is_shaped_with_a_consistent_rate_feed_forward():
    ctl = ThrustAttitudeController(ControllerConfig(kind="pid"), 0.01)
    state = VehicleState((-1.0, 0.0, -2.0), (0.0, 0.0, 0.0), LEVEL)
    prev = None
    for k in range(30):
        sp = ctl.update(k * 0.01, state, hover_reference(0, 0, 2.0), 0.01)
        if prev is not None and k > 2:
            # the pitch-rate feed-forward is the derivative of the pitch setpoint (within a step)
            fd = (sp.pitch_rad - prev.pitch_rad) / 0.01
            assert sp.body_rate_ff_frd_rad_s[1] == pytest.approx(fd, abs=0.1 * abs(fd) + 0.02)
        prev = sp


def test_tilt_and_thrust_limits_hold_and_integrators_freeze():
    cfg = dataclasses.replace(ControllerConfig(kind="ladrc"),
                              limits=dataclasses.replace(ControllerConfig().limits, tilt_max_deg=10.0))
    ctl = ThrustAttitudeController(cfg, 0.01)
    far = VehicleState((-50.0, 40.0, -2.0), (0.0, 0.0, 0.0), LEVEL)  # 64 m off at the right altitude
    for k in range(200):
        sp = ctl.update(k * 0.01, far, hover_reference(0, 0, 2.0), 0.01)
    assert abs(sp.roll_rad) == pytest.approx(cfg.tilt_max_rad) and abs(sp.pitch_rad) == pytest.approx(cfg.tilt_max_rad)
    assert cfg.limits.thrust_min_n <= sp.thrust_n <= cfg.limits.thrust_max_n
    st_ = ctl.status()
    assert st_.tilt_saturated and st_.channels["x"].saturated
    # saturated from the first step: the integrals never moved (conditional integration)
    assert st_.channels["x"].integral == 0.0 and st_.channels["y"].integral == 0.0


def test_thrust_limit_holds_far_below_the_reference():
    cfg = ControllerConfig(kind="pid")
    ctl = ThrustAttitudeController(cfg, 0.01)
    for k in range(50):
        sp = ctl.update(
            k * 0.01, VehicleState((0.0, 0.0, 40.0), (0.0, 0.0, 3.0), LEVEL), hover_reference(0, 0, 2.0), 0.01
        )
    assert sp.thrust_n <= cfg.limits.thrust_max_n
    assert sp.thrust_n == pytest.approx(cfg.model.mass_kg * (cfg.model.gravity_m_s2 + cfg.position_z.accel_limit))


def test_the_vertical_demand_is_the_share_of_the_vertical_limit_asked():
    """What the limit-cycle guard reads of the vertical loop: +1 asked the most upward (the z channel's
    accel_limit, or the thrust at its maximum), −1 the most downward (its accel_limit down, the vertical margin
    or the thrust at its minimum), and in between the command over the channel's limit; 0 at the hover."""
    def demand(cfg: ControllerConfig, down_m: float) -> float:
        ctl = ThrustAttitudeController(cfg, 0.01)
        for k in range(20):
            ctl.update(k * 0.01, VehicleState((0.0, 0.0, down_m), (0.0, 0.0, 0.0), LEVEL), hover_reference(0, 0, 2.0),
                       0.01)
        return ctl.position.vertical_demand

    cfg = ControllerConfig(kind="pid")
    assert demand(cfg, -2.0) == pytest.approx(0.0, abs=1e-9)
    assert demand(cfg, 40.0) == 1.0 and demand(cfg, -40.0) == -1.0  # 42 m below / 38 m above the reference
    assert 0.0 < demand(cfg, -1.99) < 0.05  # 1 cm low: a little up (NED z points down)
    weak = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, thrust_max_n=1.2 * 0.65 * 9.81))
    assert demand(weak, -1.8) == 1.0  # 0.2 m low on a thrust-to-weight of 1.2: the thrust at its maximum
    margin = dataclasses.replace(cfg, position_z=dataclasses.replace(cfg.position_z, accel_limit=12.0))
    assert demand(margin, -40.0) == -1.0  # down at 12 m/s²: g − v_z held at the 2 m/s² margin
    stage = ThrustAttitudeController(cfg, 0.01).position  # a step on non-finite numbers: no demand at all
    stage.update((0.0, 0.0, math.nan), (0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0),
                 (0.0, 0.0, 0.0), 0.0, 0.01, False)
    assert not math.isfinite(stage.vertical_demand)


def test_integrator_and_learning_freeze_while_landed():
    ctl = ThrustAttitudeController(ControllerConfig(kind="bsnn"), 0.01)
    state = VehicleState((0.2, 0.0, 0.0), (0.0, 0.0, 0.0), LEVEL, landed=True)
    for k in range(100):
        ctl.update(k * 0.01, state, hover_reference(0, 0, 0.0), 0.01)
    ch = ctl.status().channels["x"]
    assert ch.integral == 0.0 and not ch.adapting


finite = st.floats(-1e3, 1e3, allow_nan=False)
weird = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf))


@given(st.lists(st.tuples(st.tuples(weird, weird, weird), st.tuples(weird, weird, weird),
                          st.tuples(weird, weird, weird, weird), weird), min_size=1, max_size=30),
       st.sampled_from(CONTROLLER_KINDS))
@settings(max_examples=80, deadline=None)
def test_non_finite_measurements_or_dt_never_produce_non_finite_commands(steps, kind):
    ctl = PaperController(ControllerConfig(kind=kind), 0.01)
    bad = 0
    for k, (pos, vel, q, dt) in enumerate(steps):
        state = VehicleState(pos, vel, q, (0.0, 0.0, 0.0))
        out = ctl.update(k * 0.01, state, hover_reference(0, 0, 2.0), dt)
        values = (out.thrust_n, *out.torque_frd_n_m, *out.setpoint.q_nb, *out.setpoint.body_rate_ff_frd_rad_s)
        assert all(math.isfinite(v) for v in values)
        numbers = (*pos, *vel, *q, dt)
        if not all(math.isfinite(v) for v in numbers) or not dt > 0 or sum(x * x for x in q) <= 1e-6:
            bad += 1
            assert out.setpoint.held
    s = ctl.status()
    assert s.invalid_input_events + s.nonfinite_output_events >= bad


def test_dt_out_of_range_is_clamped_and_counted():
    ctl = ThrustAttitudeController(ControllerConfig(kind="bsnn"), 0.01)
    state = VehicleState((0.1, 0.0, -2.0), (0.0, 0.0, 0.0), LEVEL)
    ctl.update(0.0, state, hover_reference(0, 0, 2.0), 0.01)
    ctl.update(5.0, state, hover_reference(0, 0, 2.0), 5.0)  # a 5 s gap
    st_ = ctl.status()
    assert st_.dt_out_of_range_events == 1 and not st_.channels["x"].adapting


def test_controller_for_mass_builds_from_defaults():
    ctl = controller_for_mass(1.2, "ladrc", 0.01)
    sp = ctl.update(0.0, VehicleState((0, 0, -1), (0, 0, 0), LEVEL), hover_reference(0, 0, 1.0), 0.01)
    assert sp.thrust_n == pytest.approx(1.2 * 9.81)


def test_controller_for_mass_takes_the_thrust_limits_from_the_vehicles_thrust_or_refuses_a_weight_outside():
    micro = controller_for_mass(0.03, "bsnn", 0.01, max_thrust_n=0.6)
    assert micro.config.limits.thrust_min_n == pytest.approx(0.03) and micro.config.limits.thrust_max_n == 0.57
    sp = micro.update(0.0, VehicleState((0, 0, -1), (0, 0, 0), LEVEL), hover_reference(0, 0, 1.0), 0.01)
    assert sp.thrust_n == pytest.approx(0.03 * 9.81)  # hovers, where the default 0.5 N floor would climb away
    for mass, key in ((0.03, "limits.thrust_min_n"), (2.0, "limits.thrust_max_n")):
        with pytest.raises(ConfigError) as err:
            controller_for_mass(mass)
        assert err.value.key == key


def _fly_point_mass(ctl, state, thrust_gain, steps, t0=0.0, dt=0.01, push_n_m_s2=0.8):
    """A point mass that takes the commanded attitude at once and gives ``thrust_gain`` × the commanded thrust,
    in a steady push to the north; returns the last state, the largest distance from the hover point and the
    thrusts commanded."""
    m, g = ctl.config.model.mass_kg, ctl.config.model.gravity_m_s2
    ref = hover_reference(0.0, 0.0, 2.0)
    worst, thrusts = 0.0, []
    for k in range(steps):
        sp = ctl.update(t0 + k * dt, state, ref, dt)
        thrusts.append(sp.thrust_n)
        w, x, y, z = sp.q_nb
        f = thrust_gain * sp.thrust_n / m  # specific thrust along body −z, m/s²
        acc = (-2.0 * f * (x * z + w * y) + push_n_m_s2, -2.0 * f * (y * z - w * x),
               g - f * (w * w - x * x - y * y + z * z))
        vel = tuple(v + a * dt for v, a in zip(state.velocity_ned_m_s, acc))
        pos = tuple(p + v * dt for p, v in zip(state.position_ned_m, vel))
        state = VehicleState(pos, vel, sp.q_nb)
        worst = max(worst, math.dist(pos, ref.position_ned_m))
    return state, worst, thrusts


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
def test_a_retune_in_the_air_carries_the_estimates_over_bumpless(kind):
    # the in-flight identification's handover: a vehicle whose rotors give 15 % more than the old thrust map says
    # hovers in a push on ξ̂ (or pid's integral). Retuned (new bandwidths, the thrust map corrected: its newtons
    # are 1.15 of the old), the new controller must command the same rotor output and hold the hover; a new
    # controller started from the measurement (ξ̂ = 0, no integral) drops and drifts. (pid has no observer: its
    # shift comes from the commands, and goes into its integral)
    old_cfg = ControllerConfig(kind=kind, observer_input="attitude")
    xy, z = old_cfg.position_xy, old_cfg.position_z
    new_cfg = dataclasses.replace(
        old_cfg, position_xy=dataclasses.replace(xy, omega_c_rad_s=1.3 * xy.omega_c_rad_s, omega_o_rad_s=40.0),
        position_z=dataclasses.replace(z, omega_c_rad_s=1.4 * z.omega_c_rad_s, omega_o_rad_s=50.0))
    gain = 1.15
    old = ThrustAttitudeController(old_cfg, 0.01)
    state, _, thrusts = _fly_point_mass(old, VehicleState((0.0, 0.0, -2.0), (0.0, 0.0, 0.0), LEVEL), gain, 1500)
    assert math.dist(state.position_ned_m, (0.0, 0.0, -2.0)) < 2e-3  # settled in the push, on the old map
    carried = ThrustAttitudeController(new_cfg, 0.01)
    carried.carry_from(old, thrust_scale=gain)
    _, worst, after = _fly_point_mass(carried, state, 1.0, 300, t0=15.0)
    assert after[0] == pytest.approx(gain * thrusts[-1], rel=2e-3)  # the same rotor output, in the new newtons
    assert worst < 2e-4
    fresh = ThrustAttitudeController(new_cfg, 0.01)
    _, worst_fresh, _ = _fly_point_mass(fresh, state, 1.0, 300, t0=15.0)
    assert worst_fresh > 5.0 * worst

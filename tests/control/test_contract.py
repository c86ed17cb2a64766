"""The controller contract (companion/control/template.py), run for every registered kind in both forms,
and a new kind registered from outside the package to show the plug-in point needs no edit inside it."""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import pytest

from companion.control import (
    ControllerConfig,
    PaperController,
    Reference,
    ThrustAttitudeController,
    TorqueCommand,
    VehicleState,
    hover_reference,
)
from companion.control.channel import AdaptivePidChannel, ChannelStatus
from companion.control.config import ChannelConfig
from companion.control.registry import CONTROLLERS, ControllerKind, controller_kinds, register_controller
from companion.control.template import Channel
from mavlink_bridge.common.schema import ConfigError, build

LEVEL = (1.0, 0.0, 0.0, 0.0)
FORMS: dict[str, Any] = {"thrust_attitude": ThrustAttitudeController, "six_channel": PaperController}


def _make(kind: str, form: str):
    return FORMS[form](ControllerConfig(kind=kind), 0.01)


def _state(z: float = -1.9, q: tuple[float, float, float, float] = LEVEL) -> VehicleState:
    return VehicleState((0.1, -0.1, z), (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.0))


def _finite(cmd: object) -> bool:
    sp = cmd.setpoint if isinstance(cmd, TorqueCommand) else cmd
    values = [sp.thrust_n, *sp.q_nb, *sp.body_rate_ff_frd_rad_s, sp.roll_rad, sp.pitch_rad]  # type: ignore[attr-defined]
    if isinstance(cmd, TorqueCommand):
        values += list(cmd.torque_frd_n_m)
    return all(math.isfinite(v) for v in values)


@pytest.fixture(params=[(k, f) for k in ("pid", "ladrc", "bsnn") for f in FORMS], ids=lambda p: f"{p[0]}-{p[1]}")
def controller(request: pytest.FixtureRequest):
    return _make(*request.param)


def test_the_three_baselines_are_registered():
    assert {"pid", "ladrc", "bsnn"} <= set(controller_kinds())
    assert (CONTROLLERS["pid"].observer, CONTROLLERS["ladrc"].observer, CONTROLLERS["bsnn"].adaptive) == \
        (False, True, True)


def test_a_step_gives_a_finite_command_that_pushes_toward_the_reference(controller):
    ref = hover_reference(0.0, 0.0, 2.0)
    cmd = controller.update(0.0, _state(z=-1.9), ref, 0.01)
    assert _finite(cmd)
    sp = cmd.setpoint if isinstance(cmd, TorqueCommand) else cmd
    m, g = controller.config.model.mass_kg, controller.config.model.gravity_m_s2
    assert sp.thrust_n > m * g  # 10 cm low: climb
    st = controller.status()
    assert set(st.channels) >= {"x", "y", "z"} and all(isinstance(c, ChannelStatus) for c in st.channels.values())


@pytest.mark.parametrize("bad", ["nan_position", "zero_quaternion", "zero_dt", "nan_reference"])
def test_invalid_input_holds_the_last_safe_output_and_is_counted(controller, bad):
    good = controller.update(0.0, _state(), hover_reference(0, 0, 2.0), 0.01)
    state, ref, dt = _state(), hover_reference(0, 0, 2.0), 0.01
    if bad == "nan_position":
        state = state._replace(position_ned_m=(math.nan, 0.0, -2.0))
    elif bad == "zero_quaternion":
        state = state._replace(q_nb=(0.0, 0.0, 0.0, 0.0))
    elif bad == "zero_dt":
        dt = 0.0
    else:
        ref = Reference((0.0, math.inf, -2.0))
    held = controller.update(0.01, state, ref, dt)
    assert _finite(held)
    sp, sp0 = [c.setpoint if isinstance(c, TorqueCommand) else c for c in (held, good)]
    assert sp.held and sp.thrust_n == sp0.thrust_n and sp.q_nb == sp0.q_nb
    assert controller.invalid_input_events == 1


def test_a_dt_out_of_range_is_clamped_counted_and_freezes_learning(controller):
    controller.update(0.0, _state(), hover_reference(0, 0, 2.0), 0.01)
    cmd = controller.update(1.0, _state(), hover_reference(0, 0, 2.0), 1.0)
    assert _finite(cmd) and controller.dt_out_of_range_events == 1
    assert not any(c.adapting for c in controller.status().channels.values())


def test_learning_and_integrators_freeze_while_landed(controller):
    landed = _state(z=0.0)._replace(landed=True)
    for k in range(20):
        controller.update(0.01 * k, landed, hover_reference(0, 0, 2.0), 0.01)
    assert all(c.integral == 0.0 and not c.adapting for c in controller.status().channels.values())


class _PdChannel:
    """A new channel law from outside the package: PD with feed-forward, no integral, no observer."""

    def __init__(self, cfg: ChannelConfig) -> None:
        self.inner = AdaptivePidChannel(dataclasses.replace(cfg, integral_limit=0.0), None, use_observer=False,
                                        compensate=False, feedback_observer=False, extension=1, dt=0.01)
        self.nominal = self.inner.nominal
        self.v_applied = 0.0

    def reset(self, measured: float, measured_rate: float) -> None:
        self.inner.reset(measured, measured_rate)

    def update(self, measured: float, measured_rate: float, ref: float, ref_rate: float, ref_accel: float,
               dt: float, adapt: bool) -> float:
        self.v_applied = self.inner.update(measured, measured_rate, ref, ref_rate, ref_accel, dt, adapt)
        return self.v_applied

    def apply(self, v_applied: float) -> None:
        self.inner.apply(v_applied)
        self.v_applied = v_applied

    def observe(self, realised: float, xi_measured: float | None = None) -> None:
        self.inner.observe(realised, xi_measured)

    def carry_from(self, old: Channel, disturbance_shift: float, v_applied: float) -> None:
        self.inner.carry_from(old.inner if isinstance(old, _PdChannel) else old, disturbance_shift, v_applied)
        self.v_applied = v_applied

    @property
    def status(self) -> ChannelStatus:
        return self.inner.status

    @property
    def status_row(self) -> tuple[float | bool, ...]:
        return self.inner.status_row


@pytest.fixture
def pd_kind() -> Iterator[str]:
    def make(kind: ControllerKind, config: ControllerConfig, cfg: ChannelConfig, dt: float, wrap: bool) -> Channel:
        return _PdChannel(cfg)

    register_controller(ControllerKind("pd_test", "PD without integral (a plug-in test)", observer=False,
                                       adaptive=False, make_channel=make))
    yield "pd_test"
    del CONTROLLERS["pd_test"]


@pytest.mark.parametrize("form", list(FORMS))
def test_a_kind_registered_from_outside_is_selectable_by_config_and_flies(pd_kind, form):
    cfg = build(ControllerConfig, {"kind": pd_kind})
    ctl = FORMS[form](cfg, 0.01)
    assert isinstance(ctl.position.x, _PdChannel)
    cmd = ctl.update(0.0, _state(), hover_reference(0, 0, 2.0), 0.01)
    assert _finite(cmd)
    assert ctl.status().channels["z"].integral == 0.0


def test_an_unregistered_kind_is_refused_naming_the_registered_ones():
    with pytest.raises(ConfigError) as err:
        build(ControllerConfig, {"kind": "mpc"})
    assert err.value.key == "kind" and "pid" in err.value.reason and "bsnn" in err.value.reason

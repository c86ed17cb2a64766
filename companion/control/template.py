"""The controller contract, stated once: what a controller and a channel must do (RotorPy's template idea).

A **controller** (:class:`Controller`) turns a measured :class:`~companion.control.VehicleState` and a
:class:`~companion.control.Reference` into a command, ``update(t, state, reference, dt)``:

- ``t`` and ``dt`` in s; ``state`` NED position (m) and velocity (m/s), ``q_nb`` (Hamilton, scalar first,
  body FRD → NED), FRD body rates (rad/s), armed and landed flags; ``reference`` NED position, velocity,
  acceleration, yaw (rad) and yaw rate;
- it returns :class:`~companion.control.ThrustAttitudeSetpoint` (what a companion sends over MAVLink)
  or :class:`~companion.control.TorqueCommand` (thrust and FRD torques, the offline six-channel form);
- it never returns a non-finite number: on non-finite input, a zero quaternion or a non-positive dt it
  changes nothing and returns the last safe output with ``held`` set, and counts the event;
- ``dt`` is clamped to the config's ``[dt_min_s, dt_max_s]``; integrators and learning freeze when it
  was outside, while disarmed and while landed;
- ``reset(state)`` restarts from a measurement; ``status()`` is a
  :class:`~companion.control.ControllerStatus` (per-channel :class:`~companion.control.channel.ChannelStatus`).

A **channel** (:class:`Channel`) is one disturbed double integrator ``γ̈ = v + ξ`` (paper eq. 12);
``update`` returns the virtual control ``v`` (m/s² or rad/s²), ``apply`` reports the input really
applied after downstream limits, ``observe`` what the plant realised (the acceleration of the measured
attitude and thrust, and the accelerometer's disturbance) for the next step's observer, ``carry_from``
takes over a flight from another channel (a retune in the air: its estimates, with ξ̂ moved by a change
of model), ``status`` the last step's record.

Adding a controller: register a :class:`~companion.control.registry.ControllerKind` with
:func:`~companion.control.registry.register_controller`. Most are configurations of the existing
blocks (observer on or off, gain networks on or off: that is all ``pid``, ``ladrc`` and ``bsnn`` are);
one with a new channel law gives a ``make_channel`` that returns its own :class:`Channel`. The contract
test ``tests/control/test_contract.py`` runs every registered kind through this contract, in both
forms, and needs no edit.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, TypeVar

from companion.control.channel import ChannelStatus

if TYPE_CHECKING:
    from companion.control.controller import ControllerStatus, Reference, VehicleState

__all__ = ["Controller", "Channel"]

Command_co = TypeVar("Command_co", covariant=True)


class Controller(Protocol[Command_co]):
    """A controller (module docstring); ``Command_co`` is its output type."""

    def reset(self, state: VehicleState) -> None: ...

    def update(self, t: float, state: VehicleState, reference: Reference, dt: float) -> Command_co: ...

    def status(self) -> ControllerStatus: ...


class Channel(Protocol):
    """One channel of the adaptive PID law (module docstring)."""

    nominal: tuple[float, float, float]
    v_applied: float

    def reset(self, measured: float, measured_rate: float) -> None: ...

    def update(self, measured: float, measured_rate: float, ref: float, ref_rate: float, ref_accel: float,
               dt: float, adapt: bool) -> float: ...

    def apply(self, v_applied: float) -> None: ...

    def observe(self, realised: float, xi_measured: float | None = None) -> None: ...

    def carry_from(self, old: Channel, disturbance_shift: float, v_applied: float) -> None: ...

    @property
    def status(self) -> ChannelStatus: ...

    @property
    def status_row(self) -> tuple[float | bool, ...]: ...

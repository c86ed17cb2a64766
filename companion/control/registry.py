"""The registry of controller kinds: ``pid``, ``ladrc`` and ``bsnn`` are registered configurations.

A kind names which blocks a channel uses (CONTROL.md §7; the contract is :mod:`companion.control.template`):

========= ============== =========== ======================================
kind      gains           observer    what it is
========= ============== =========== ======================================
``pid``   fixed nominal   none        PID with feed-forward, ξ̂ = 0
``ladrc`` fixed nominal   LESO        linear ADRC (paper ref. [25])
``bsnn``  B-spline nets   LESO        the paper's adaptive neural scheme
========= ============== =========== ======================================

``ControllerConfig.kind`` accepts any registered name; the position and attitude stages build their
channels with the kind's ``make_channel``. Register a new kind with :func:`register_controller`.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from companion.control.config import ChannelConfig, ControllerConfig
    from companion.control.template import Channel

__all__ = ["ControllerKind", "register_controller", "controller_kinds", "controller_kind", "CONTROLLERS"]

ChannelFactory = Callable[["ControllerKind", "ControllerConfig", "ChannelConfig", float, bool], "Channel"]


def adaptive_pid_channel(kind: ControllerKind, config: ControllerConfig, channel: ChannelConfig, dt: float,
                         wrap: bool) -> Channel:
    """The adaptive PID channel (paper eq. 8, 12) with the blocks ``kind`` switches on."""
    from companion.control.channel import AdaptivePidChannel

    observer = kind.observer or config.feedback == "observer"
    return AdaptivePidChannel(channel, config.bsnn if kind.adaptive else None, use_observer=observer,
                              compensate=kind.observer, feedback_observer=config.feedback == "observer",
                              extension=config.observer_extension, dt=dt, wrap=wrap,
                              observer_output=config.observer_output)


@dataclass(frozen=True, slots=True)
class ControllerKind:
    """A controller kind: its name, what it is, and the blocks its channels use.

    Attributes
    ----------
    name : str
        What ``controller.kind`` and ``--controller`` select.
    description : str
        One line for the docs and ``--help``.
    observer : bool
        Run the LESO and cancel its ξ̂ in the law.
    adaptive : bool
        Schedule the gains with the B-spline networks.
    make_channel : callable
        ``(kind, config, channel_config, dt, wrap) -> Channel``; the adaptive PID channel by default.
    """

    name: str
    description: str
    observer: bool
    adaptive: bool
    make_channel: ChannelFactory = adaptive_pid_channel


CONTROLLERS: dict[str, ControllerKind] = {}


def register_controller(kind: ControllerKind) -> ControllerKind:
    """Add a kind (its name must be new); returns it."""
    if kind.name in CONTROLLERS:
        raise ValueError(f"controller kind {kind.name!r} is registered already")
    CONTROLLERS[kind.name] = kind
    return kind


def controller_kinds() -> tuple[str, ...]:
    """The registered names, in registration order."""
    return tuple(CONTROLLERS)


def controller_kind(name: str) -> ControllerKind:
    return CONTROLLERS[name]


register_controller(ControllerKind("pid", "PID with feed-forward, fixed nominal gains, no observer",
                                   observer=False, adaptive=False))
register_controller(ControllerKind("ladrc", "linear ADRC: fixed nominal gains with the LESO",
                                   observer=True, adaptive=False))
register_controller(ControllerKind("bsnn", "the paper's scheme: B-spline network gains with the LESO",
                                   observer=True, adaptive=True))

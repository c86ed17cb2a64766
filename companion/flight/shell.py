"""The companion flying over MAVLink: the process shell around :class:`~companion.flight.loop.FlightLoop`.

:func:`fly` opens the link (retrying a refused TCP connect until the connect timeout), the tlog and
the Zenoh publisher, picks the clock (:class:`~companion.flight.loop.LockstepClock` for a lockstep
SITL, :class:`~companion.flight.loop.WallClock` otherwise), and runs the loop: wait on the socket for
at most :meth:`~companion.flight.loop.FlightLoop.wait_s`, hand what arrived to
:meth:`~companion.flight.loop.FlightLoop.tick`, until the loop returns its result. Everything with a
clock, a socket or a thread is here; the loop itself is tested on its own (``tests/flight/``). An exception out
of the loop while it flies the vehicle (a bug, a callback's, a second Ctrl-C) asks the vehicle's LAND, blind,
before it propagates (:meth:`~companion.flight.loop.FlightLoop.land_on_failure`).
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

from companion.config import CompanionConfig
from companion.flight.identification import IdentificationRun
from companion.flight.loop import FlightLoop, FlightResult, LockstepClock, WallClock
from companion.flight.recorder import FlightRecorder
from companion.flight.view import FlightError
from companion.guidance.mission import MissionConfig
from mavlink_bridge.mavlink.client import VehicleLink
from mavlink_bridge.mavlink.signing import Signing, SigningKeyError, load_key
from mavlink_bridge.telemetry.publisher import TelemetryPublisher

__all__ = ["fly", "FlightResult", "FlightError", "LinkError"]

RECONNECT_PERIOD_S = 0.2
log = logging.getLogger(__name__)


class LinkError(RuntimeError):
    """The link could not be opened (a TCP server that never accepted, a port in use): exit status 4."""


def _open_link(connection: str, config: CompanionConfig) -> VehicleLink:
    """Open the link; a refused TCP connect is retried until ``offboard.connect_timeout_s`` (the vehicle
    may not be up yet), then :class:`LinkError`. Anything else that fails (a port in use) fails now."""
    deadline = time.monotonic() + config.offboard.connect_timeout_s
    signing = _signing(config)
    while True:
        try:
            return VehicleLink(connection, config.link.system_id, config.link.component_id, signing=signing)
        except (ConnectionRefusedError, TimeoutError) as exc:
            if time.monotonic() >= deadline:
                raise LinkError(f"cannot connect to {connection} within {config.offboard.connect_timeout_s:.0f} s: "
                                f"{exc.strerror or exc}") from None
            time.sleep(RECONNECT_PERIOD_S)  # the shell's reconnect pacing
        except OSError as exc:
            raise LinkError(f"cannot open {connection}: {exc.strerror or exc}") from None


def _signing(config: CompanionConfig) -> Signing | None:
    """The signing state of ``[link] signing_key_file`` (timestamps persisted beside it), or None."""
    path = config.link.signing_key_file
    if not path:
        return None
    try:
        key = load_key(path)
    except SigningKeyError as exc:
        raise FlightError(f"link.signing_key_file: {exc}") from None
    return Signing(key, config.link.signing_state_file or f"{path}.timestamps.json")


def fly(config: CompanionConfig, mission_config: MissionConfig, *, connection: str | None = None,
        tlog_path: Path | None = None, stop: Callable[[], bool] = lambda: False,
        progress: Callable[[str], None] | None = None, wall_timeout_s: float = 600.0,
        identification: IdentificationRun | None = None, retune: bool = False,
        tune_from: CompanionConfig | None = None) -> FlightResult:
    """Connect, take control in offboard, fly the mission, land; returns the exit code and the records
    (with ``identification``, the identification hover's result too; with ``retune``, the rest of the
    mission flown on it: :class:`~companion.flight.loop.FlightLoop`)."""
    link = _open_link(connection or config.link.connection, config)
    # keys are uav/<the vehicle's sysid>/...: the alive/stats keys use the configured target (1) until
    # the vehicle's HEARTBEAT came
    publisher = TelemetryPublisher(config.zenoh, link.target, "companion") if config.zenoh.enabled else None
    recorder = FlightRecorder(tlog_path, (config.link.system_id, config.link.component_id), publisher)
    link.listeners.append(recorder.received)
    clock = LockstepClock() if config.link.lockstep else WallClock()
    loop = FlightLoop(config, mission_config, link, clock, recorder, stop=stop, progress=progress,
                      wall_timeout_s=wall_timeout_s, identification=identification, retune=retune,
                      tune_from=tune_from)
    try:
        while True:
            msgs = link.poll(loop.wait_s())
            link.backlog.clear()  # nothing here waits on the backlog
            result = loop.tick(msgs)
            if result is not None:
                return result
    except BaseException:  # a bug, a callback's exception, a second Ctrl-C: the vehicle must not fly on unflown
        if loop.land_on_failure():
            log.error("the companion failed in flight: the vehicle was asked to LAND")
        raise
    finally:
        recorder.close()
        link.close()
        if publisher is not None:
            publisher.close()

"""Whose setpoints the vehicle flies: the autopilot's echo of its attitude setpoint against what the companion
sent. Pure: what was sent and what came back, with the loop's clock (s), in; a verdict out.

A vehicle in its offboard mode flies the last SET_ATTITUDE_TARGET it received from *anyone*: a second client on
another port (a ground station's script, a forgotten node on the companion computer, a forged stream) that
streams its own is obeyed between the companion's, and the vehicle flies a mix of the two while the
companion's telemetry shows only the result. PX4 says whose it flies: in OFFBOARD its MAVLink receiver
publishes the received attitude as ``vehicle_attitude_setpoint.q_d`` and the thrust as ``thrust_body``
unchanged (MavlinkReceiver::handle_message_set_attitude_target, src/modules/mavlink/mavlink_receiver.cpp:
``q.copyTo(attitude_setpoint.q_d)``, ``fill_thrust``; published only while nav_state is OFFBOARD), and its
ATTITUDE_TARGET stream sends that topic back, ``q`` = ``q_d`` and ``thrust`` = ``|thrust_body|``, on each
update (src/modules/mavlink/streams/ATTITUDE_TARGET.hpp), at 10 Hz on an onboard link
(``configure_stream_local("ATTITUDE_TARGET", 10.0f)``, MAVLINK_MODE_ONBOARD, src/modules/mavlink/
mavlink_main.cpp). Every ATTITUDE_TARGET of a vehicle flown by the companion alone is one of the
setpoints it sent in the last round trip and stream period, to float32 rounding.

:class:`SetpointEcho` keeps what was sent for :data:`ECHO_WINDOW_S` and counts an echo that matches none of
it as foreign; :data:`FOREIGN_ECHOES` of them within :data:`FOREIGN_WINDOW_S` is another source commanding the
vehicle (one foreign echo is not: a corrupted or forged frame, the setpoint of the mode before OFFBOARD). The
flight loop watches while it streams to a vehicle that is armed and in OFFBOARD (after
:data:`ECHO_GRACE_S`) and hands the vehicle to its own LAND when the verdict comes: out of OFFBOARD it flies
neither source. ArduCopter's ATTITUDE_TARGET is no such echo: it reports its attitude controller's own
target and throttle (GCS_MAVLINK_Copter::send_attitude_target, ArduCopter/GCS_Mavlink.cpp:
``attitude_control->get_attitude_target_quat()``, ``get_throttle_in()``), which its input shaping and, in
GUIDED_NOGPS, its climb-rate loop and spool-up make of the setpoint received (this SITL's ArduPilot personality
alike), so the check is the PX4 profile's (:attr:`~companion.flight.profiles.Profile.echoes_attitude_setpoint`).
"""
from __future__ import annotations

import math
from collections import deque

__all__ = ["SetpointEcho", "ECHO_WINDOW_S", "ECHO_TOLERANCE", "FOREIGN_ECHOES", "FOREIGN_WINDOW_S",
           "ECHO_GRACE_S", "MAX_SENT"]

ECHO_WINDOW_S = 2.0
"""s of the companion's setpoints an echo may repeat: the round trip the position loop tolerates (200 ms at
the default bandwidth, ``FlightLoop._uncompensated_round_trip_budget_s``) and the stream's 0.1 s period, with
room for an uplink that lost a second of setpoints (PX4 leaves OFFBOARD after COM_OF_LOSS_T, 1 s by
default, and then nothing is checked)."""
ECHO_TOLERANCE = 1e-5
"""Per component of ``q`` and of the thrust: the wire carries float32 (a relative rounding of 6e-8), and PX4
copies the values unchanged; a second source's setpoint differs by far more."""
FOREIGN_ECHOES = 3
"""Foreign echoes within :data:`FOREIGN_WINDOW_S` that make another source: 0.3 s of a vehicle flown by someone
else alone, about 1 s when a second source streams beside the companion at its rate."""
FOREIGN_WINDOW_S = 2.0
"""s within which :data:`FOREIGN_ECHOES` foreign echoes count together."""
ECHO_GRACE_S = 0.5
"""s after the watch begins (the vehicle seen armed in OFFBOARD while the companion streams) before echoes count:
one sent before it was armed, or by the mode before OFFBOARD, may still be on its way."""
MAX_SENT = 4096
"""At most this many setpoints are kept (a loop at 1 kHz fills :data:`ECHO_WINDOW_S` with 2000)."""


def _close(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(abs(x - y) <= ECHO_TOLERANCE for x, y in zip(a, b, strict=True))


class SetpointEcho:
    """The companion's recent setpoints and the foreign echoes among the vehicle's (module docstring)."""

    def __init__(self) -> None:
        self._sent: deque[tuple[float, tuple[float, ...]]] = deque(maxlen=MAX_SENT)
        self._foreign: deque[float] = deque()
        self._watch_since: float | None = None
        self.foreign_echoes = 0  # counted over the flight
        self.echoes = 0  # compared over the flight
        self.last_foreign: tuple[float, ...] | None = None  # (w, x, y, z, thrust) of the newest foreign echo

    def sent(self, t_s: float, q_nb: tuple[float, float, float, float], thrust_normalized: float) -> None:
        """A SET_ATTITUDE_TARGET the companion sent at ``t_s`` (loop clock, s): ``q_nb`` and its thrust (0–1)."""
        self._sent.append((t_s, (*q_nb, thrust_normalized)))
        while self._sent and self._sent[0][0] < t_s - ECHO_WINDOW_S:
            self._sent.popleft()

    def watch(self, t_s: float, watching: bool) -> None:
        """Whether echoes count at ``t_s``: the vehicle armed in OFFBOARD and the companion streaming to it. The
        grace (:data:`ECHO_GRACE_S`) starts anew each time the watch does."""
        if not watching:
            self._watch_since = None
        elif self._watch_since is None:
            self._watch_since = t_s

    def echo(self, t_s: float, q_nb: tuple[float, float, float, float], thrust_normalized: float) -> bool:
        """An ATTITUDE_TARGET at ``t_s``: True when it was counted foreign (watched, past the grace, and none of
        the setpoints sent in the last :data:`ECHO_WINDOW_S`). A non-finite one is foreign: the companion never
        sends one."""
        if self._watch_since is None or t_s - self._watch_since < ECHO_GRACE_S:
            return False
        self.echoes += 1
        values = (*q_nb, thrust_normalized)
        if math.isfinite(sum(values)) and any(_close(values, s) for _, s in reversed(self._sent)):
            return False
        self.foreign_echoes += 1
        self.last_foreign = values
        self._foreign.append(t_s)
        return True

    def intruded(self, t_s: float) -> bool:
        """Another source commands the vehicle: :data:`FOREIGN_ECHOES` foreign echoes within the last
        :data:`FOREIGN_WINDOW_S` before ``t_s``."""
        while self._foreign and self._foreign[0] < t_s - FOREIGN_WINDOW_S:
            self._foreign.popleft()
        return len(self._foreign) >= FOREIGN_ECHOES

"""Whose setpoints the vehicle flies: the autopilot's echo of its attitude setpoint against what the companion
sent. Pure: what was sent and what came back, on the vehicle's clock (s, so that a lockstep flight counts
the same every run), in; a verdict out.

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

:class:`SetpointEcho` keeps what was sent for :data:`ECHO_WINDOW_S` and counts an echo that matches none of it as
foreign; :data:`FOREIGN_ECHOES` of them within :data:`FOREIGN_WINDOW_S` is another source commanding the vehicle
(one foreign echo is not: a corrupted or forged frame, the setpoint of the mode before OFFBOARD), once a HEARTBEAT
that came after the newest of them still says OFFBOARD. A vehicle that leaves OFFBOARD (a pilot, a failsafe)
echoes its own loop's setpoints at once, up to a HEARTBEAT period before its HEARTBEAT says so: taken for another
source, the pilot's HOLD was answered with a LAND (over the SITL, a "pilot" switching to HOLD). The watch ends on
that HEARTBEAT, and the foreign echoes with it. The flight loop watches while it streams to a vehicle that is
armed and in OFFBOARD (after :data:`ECHO_GRACE_S`) and hands the vehicle to its own LAND when the verdict comes:
out of OFFBOARD it flies neither source.

ArduCopter's ATTITUDE_TARGET echoes the thrust alone (``thrust_only``): its ``q`` is its attitude controller's own
target (GCS_MAVLINK_Copter::send_attitude_target, ArduCopter/GCS_Mavlink.cpp:
``attitude_control->get_attitude_target_quat()``), which its input shaping makes of the attitude received, but
its ``thrust`` is ``get_throttle_in()``, which in GUIDED_NOGPS with GUID_OPTIONS bit 3 is the thrust received
(GCS_MAVLINK_Copter::handle_message_set_attitude_target takes ``constrain_float(packet.thrust, -1.0f, 1.0f)``;
ModeGuided::angle_control_run, ArduCopter/mode_guided.cpp, ``set_throttle_out(guided_angle_state.thrust_norm,
true, ...)``; AC_AttitudeControl_Multi::set_throttle_out stores it in ``_throttle_in`` before the angle boost).
Where the mode zeroes the throttle itself (disarmed, landed, the arming delay and the spool-up:
``make_safe_ground_handling``, ``zero_throttle_and_relax_ac``) it reports 0, so an echo of zero thrust is not
compared; and it streams the value at the rate asked (SET_MESSAGE_INTERVAL, the ArduCopter profile asks 10 Hz)
whether a new setpoint came or not, which repeats one the companion sent. A second source streaming beside
the companion is seen by its thrust; one that sends the companion's thrust with its own attitude is not, and
a relay that alters the companion's thrust reads as another source (the attitude that tells the two apart is
not echoed: :attr:`SetpointEcho.altered` stays False).
"""
from __future__ import annotations

import math
from collections import deque

from mavlink_bridge.common.frames import tilt_rad

__all__ = ["SetpointEcho", "ECHO_WINDOW_S", "ECHO_TOLERANCE", "FOREIGN_ECHOES", "FOREIGN_WINDOW_S",
           "ECHO_GRACE_S", "ECHO_SILENT_S", "MAX_SENT", "ALTERED_MIN_TILT_RAD"]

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
else alone, about 1 s when a second source streams beside the companion at its rate; then the HEARTBEAT that
says it is still OFFBOARD, up to a second more (:meth:`SetpointEcho.intruded`)."""
FOREIGN_WINDOW_S = 2.0
"""s within which :data:`FOREIGN_ECHOES` foreign echoes count together."""
ECHO_GRACE_S = 0.5
"""s after the watch begins (the vehicle seen armed in OFFBOARD while the companion streams) before echoes count:
one sent before it was armed, or by the mode before OFFBOARD, may still be on its way."""
ALTERED_MIN_TILT_RAD = 1e-3
"""The tilt (rad) an attitude of the companion's must have for an echo of it at another thrust to be its setpoint
altered on the way (:meth:`SetpointEcho.intruded`): a level one is what the vehicle's own loop asks for too (a
HOLD at the heading it has, in a calm simulation to the last bit), a tilted one to float32 never."""
ECHO_SILENT_S = 5.0
"""s of a watch past its grace without one echo compared after which the vehicle is taken to send none (50 at
PX4's 10 Hz; an ArduCopter that refused the interval asked, a PX4 link in a mode that does not stream it): a
second source would go unseen (:meth:`SetpointEcho.silent`)."""
MAX_SENT = 4096
"""At most this many setpoints are kept (a loop at 1 kHz fills :data:`ECHO_WINDOW_S` with 2000)."""


def _close(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(abs(x - y) <= ECHO_TOLERANCE for x, y in zip(a, b, strict=True))


class SetpointEcho:
    """The companion's recent setpoints and the foreign echoes among the vehicle's (module docstring);
    ``thrust_only``: the echo's thrust alone is compared, and a zero one not at all (ArduCopter)."""

    def __init__(self, thrust_only: bool = False) -> None:
        self.thrust_only = thrust_only
        self._sent: deque[tuple[float, tuple[float, ...]]] = deque(maxlen=MAX_SENT)
        self._foreign: deque[tuple[float, bool]] = deque()  # (t s, the companion's attitude at another thrust)
        self._heartbeats_at_newest = 0  # the vehicle's HEARTBEATs seen when the newest foreign echo came
        self._watch_since: float | None = None
        self.foreign_echoes = 0  # counted over the flight
        self.echoes = 0  # compared over the flight
        self.last_foreign: tuple[float, ...] | None = None  # (w, x, y, z, thrust) of the newest foreign echo
        self.altered = False  # whether the verdict is on the companion's own setpoints, altered (:meth:`intruded`)

    def sent(self, t_s: float, q_nb: tuple[float, float, float, float], thrust_normalized: float) -> None:
        """A SET_ATTITUDE_TARGET the companion sent at ``t_s`` (the vehicle's clock, s): ``q_nb`` and its thrust
        (normalised, 0–1)."""
        self._sent.append((t_s, (*q_nb, thrust_normalized)))
        while self._sent and self._sent[0][0] < t_s - ECHO_WINDOW_S:
            self._sent.popleft()

    def watch(self, t_s: float, watching: bool) -> None:
        """Whether echoes count at ``t_s``: the vehicle armed in OFFBOARD and the companion streaming to it. The
        grace (:data:`ECHO_GRACE_S`) starts anew each time the watch does; a watch that ends forgets its
        foreign echoes (a vehicle that left OFFBOARD echoes its own loop)."""
        if not watching:
            self._watch_since = None
            self._foreign.clear()
        elif self._watch_since is None:
            self._watch_since = t_s

    def silent(self, t_s: float) -> bool:
        """True when the watch has run :data:`ECHO_SILENT_S` past its grace by ``t_s`` (s) and not one echo
        was compared in the flight: the check sees nothing."""
        since = self._watch_since
        return since is not None and self.echoes == 0 and t_s - since >= ECHO_GRACE_S + ECHO_SILENT_S

    def echo(self, t_s: float, q_nb: tuple[float, float, float, float], thrust_normalized: float,
             heartbeats: int = 0) -> bool:
        """An ATTITUDE_TARGET at ``t_s``, with ``heartbeats`` of the vehicle's HEARTBEATs seen so far: True when
        it was counted foreign (watched, past the grace, and none of the setpoints sent in the last
        :data:`ECHO_WINDOW_S`). A non-finite one is foreign: the companion never sends one. One whose attitude
        is one the companion sent, at another thrust, is the companion's setpoint altered on its way."""
        if self._watch_since is None or t_s - self._watch_since < ECHO_GRACE_S:
            return False
        if self.thrust_only and thrust_normalized == 0.0:
            return False  # ArduCopter's own zero throttle (module docstring)
        self.echoes += 1
        values = (*q_nb, thrust_normalized)
        finite = math.isfinite(sum(values))
        first = 4 if self.thrust_only else 0  # the thrust alone, or q and the thrust
        if finite and any(_close(values[first:], s[first:]) for _, s in reversed(self._sent)):
            return False
        self.foreign_echoes += 1
        self.last_foreign = values
        altered = (finite and not self.thrust_only and tilt_rad(q_nb) > ALTERED_MIN_TILT_RAD
                   and any(_close(values[:4], s[:4]) for _, s in reversed(self._sent)))
        self._foreign.append((t_s, altered))
        self._heartbeats_at_newest = heartbeats
        return True

    def intruded(self, t_s: float, heartbeats: int = 0) -> bool:
        """Another source commands the vehicle: :data:`FOREIGN_ECHOES` foreign echoes within the last
        :data:`FOREIGN_WINDOW_S` before ``t_s``, and a HEARTBEAT since the newest (``heartbeats`` seen now
        against then) while the watch lasts, that is one that still said OFFBOARD. Or as many of them the
        companion's own attitude at another thrust (:attr:`altered`): no mode of the vehicle's flies the
        companion's attitude to float32, so that is its stream rewritten on the way (a relay that lies) and
        needs no HEARTBEAT (waiting for one, a forged full thrust had climbed to 7.7 m/s first)."""
        while self._foreign and self._foreign[0][0] < t_s - FOREIGN_WINDOW_S:
            self._foreign.popleft()
        if len(self._foreign) < FOREIGN_ECHOES:
            return False
        self.altered = sum(a for _, a in self._foreign) >= FOREIGN_ECHOES
        return self.altered or heartbeats > self._heartbeats_at_newest

"""The companion flying over MAVLink, in parts (imported from their modules, not from here):

- :mod:`.offboard`: the offboard state machine (pure: a view of the vehicle in, a decision out);
- :mod:`.view`: the vehicle's state as telemetry tells it (message cache, clocks, profile);
- :mod:`.profiles`: SET_ATTITUDE_TARGET and the mode commands per autopilot profile;
- :mod:`.safety`: touchdowns, impacts and limit cycles from the telemetry (pure);
- :mod:`.identification`: the identification hover and the retune on what it found;
- :mod:`.echo`: whose setpoints the vehicle flies (pure: what was sent and the vehicle's echo in);
- :mod:`.recorder`: the tlog, the flight log rows and the Zenoh records, from typed status records;
- :mod:`.loop`: :class:`~.loop.FlightLoop`, one ``tick`` at a time on an injected clock;
- :mod:`.shell`: :func:`~.shell.fly`, which opens the link and runs the loop.
"""

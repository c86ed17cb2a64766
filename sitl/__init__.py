"""The bundled software-in-the-loop vehicle: plant, disturbances, (later) autopilot and MAVLink shell.

``sitl`` never imports ``companion``; both share :mod:`mavlink_bridge`.
"""

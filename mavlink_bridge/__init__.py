"""What the companion and the SITL vehicle share.

The pure modules here (:mod:`mavlink_bridge.common.frames`, :mod:`mavlink_bridge.common.schema`) import only the
standard library, so that the control core and the plant can use them without pulling in pymavlink,
sockets or zenoh. The wire modules import pymavlink; only this package does.
"""

"""The project's configuration files, installed as the package ``bsnn_configs`` (package data).

``companion/`` controller and link configs (``default.toml`` and overlays that list only what differs
from it), ``vehicles/`` vehicle truth for the SITL and the offline simulator, ``scenarios/``
disturbances, ``missions/`` what the companion flies. Found through
:func:`mavlink_bridge.common.configfile.builtin_config`, from any working directory.
"""

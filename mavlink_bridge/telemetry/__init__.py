"""Telemetry over Zenoh: the key scheme and record schema (:mod:`.keys`), the non-blocking publisher
(:mod:`.publisher`), the live monitor (:mod:`.monitor`) and the MCAP recorder (:mod:`.recorder`). The
only package that imports zenoh. (Named for its job, not ``zenoh``: a subpackage of that name would
read like, and in relative imports shadow, the zenoh library itself.)"""

"""Argument types shared by the command lines (``companion``, ``sitl``, ``mavlink-bridge``): every number a
user types is finite and bounded, and a bad one fails at once with the option's name (exit 2)."""
from __future__ import annotations

import argparse
import math
from typing import Any

__all__ = ["LOG_LEVELS", "bounded_float", "log_level"]

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def bounded_float(name: str, lo: float, hi: float, *, allow_inf: bool = False) -> Any:
    """An argparse ``type``: a finite number in (``lo``, ``hi``] (``inf`` too when ``allow_inf``), else a
    clear error naming the option. Every duration, rate and size a user types has a finite bound."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if allow_inf and v == math.inf:
            return v
        if not (math.isfinite(v) and lo < v <= hi):
            raise argparse.ArgumentTypeError(f"{name} must be > {lo:g} and <= {hi:g}, got {text!r}")
        return v

    return parse


def log_level(text: str) -> str:
    """An argparse ``type`` for ``--log-level``: one of :data:`LOG_LEVELS`, any case."""
    level = text.upper()
    if level not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"--log-level must be one of {', '.join(LOG_LEVELS)}, got {text!r}")
    return level

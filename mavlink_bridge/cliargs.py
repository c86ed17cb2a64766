"""Argument types shared by the command lines (``companion``, ``sitl``, ``mavlink-bridge``): every number a
user types is finite and bounded, and a bad one fails at once with the option's name (exit 2)."""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from mavlink_bridge.common.schema import ConfigError

__all__ = ["LOG_LEVELS", "bounded_float", "log_level", "output_dir", "output_file", "check_output_dir"]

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


def check_output_dir(path: str | Path, option: str) -> Path:
    """Refuse an output folder that cannot be created (a file, or under one) without creating it."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise ConfigError(option, f"{p}: {q} is a file, not a folder")
            break
    return p


def output_dir(path: str | Path, option: str) -> Path:
    """Create the output folder ``path`` now (parents too), or a :class:`ConfigError` naming ``option``:
    under a file, not writable, or a file itself. Before any work, so nothing is lost at the end."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise ConfigError(option, f"{p} is a file, not a folder") from None
    except NotADirectoryError:
        raise ConfigError(option, f"{p}: a part of the path is a file, not a folder") from None
    except OSError as exc:
        raise ConfigError(option, f"{p}: cannot create the folder: {exc.strerror}") from None
    return p


def output_file(path: str | Path, option: str) -> Path:
    """The output file ``path`` with its folder created (as :func:`output_dir`); a folder there is refused."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(option, f"{p} is a folder, not a file")
    output_dir(p.parent, option)
    return p

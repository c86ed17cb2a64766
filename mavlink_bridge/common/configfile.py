"""Reading configuration files: TOML with :mod:`tomllib`, into the dataclasses of :mod:`.schema`.

The only place in the project that opens a config file. Errors carry the file, the key path and
the reason (``configs/companion/x.toml: bsnn.learning_rate_per_s: must be > 0``).

The bundled configs are package data (the checkout's ``configs/``, installed as ``bsnn_configs``):
:func:`builtin_config` finds them from any working directory. A config may be an *overlay*: with
``base``, :func:`load` merges the file over the base table (tables merge key by key; any other value,
arrays of tables included, replaces the base's), so a vehicle- or link-specific file lists only what
differs from ``default.toml``.
"""
from __future__ import annotations

import importlib.resources
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from mavlink_bridge.common.schema import ConfigError, build

__all__ = ["read_table", "load", "merge_tables", "builtin_config", "builtin_config_dir"]

T = TypeVar("T")


def read_table(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file into a table; a missing or unparsable file is a :class:`ConfigError`."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError("", "file not found", str(p)) from None
    except IsADirectoryError:
        raise ConfigError("", "is a directory, not a TOML file", str(p)) from None
    except UnicodeDecodeError:
        raise ConfigError("", "is not a text file (TOML must be UTF-8)", str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"not valid TOML: {exc}", str(p)) from None
    except OSError as exc:
        raise ConfigError("", f"cannot be read: {exc.strerror}", str(p)) from None


def builtin_config_dir() -> Path:
    """The folder of the bundled configs (the checkout's ``configs/``, or the installed package data)."""
    return Path(str(importlib.resources.files("bsnn_configs")))


def builtin_config(relative: str) -> Path:
    """A bundled config by its path below ``configs/`` (``"companion/default.toml"``)."""
    return builtin_config_dir() / relative


def merge_tables(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    """``overlay`` over ``base``: tables merge recursively, every other value replaces (a new dict)."""
    out = dict(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def load(cls: type[T], path: str | Path, section: str | None = None, base: str | Path | None = None) -> T:
    """Load ``cls`` from the TOML file ``path`` (or from its table ``section``), merged over the file
    ``base`` when given (module docstring). Errors name ``path``: the base is validated on its own first."""
    table = read_table(path)
    if base is not None and Path(base).resolve() != Path(path).resolve():
        base_table = read_table(base)
        try:
            build(cls, base_table.get(section, {}) if section else base_table, prefix=section or "")
        except ConfigError as exc:
            raise exc.within(file=str(base)) from None
        table = merge_tables(base_table, table)
    prefix = ""
    if section is not None:
        sub = table.get(section, {})
        if not isinstance(sub, dict):
            raise ConfigError(section, "must be a table", str(path))
        table, prefix = sub, section
    try:
        return build(cls, table, prefix=prefix)
    except ConfigError as exc:
        raise exc.within(file=str(path)) from None

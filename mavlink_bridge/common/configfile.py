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
import json
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from mavlink_bridge.common.schema import ConfigError, build

__all__ = ["read_table", "write_table", "dump_table", "write_json_atomic", "write_npz_atomic", "load", "merge_tables",
           "builtin_config", "builtin_config_dir"]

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


def _toml_value(v: Any, key: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v != v or v in (float("inf"), float("-inf")):
            raise ValueError(f"{key}: TOML has no value for {v!r} here")
        return repr(v)  # shortest round-trip form
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string (escapes included)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x, key) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x, key)}" for k, x in v.items()) + " }"
    raise TypeError(f"{key}: cannot write {type(v).__name__} to TOML")


def dump_table(table: dict[str, Any], prefix: str = "") -> str:
    """A table as TOML text that :func:`read_table` parses back to an equal table (values first, then
    sub-tables and arrays of tables). Floats are written in their round-trip form."""
    lines: list[str] = []
    subs: list[str] = []
    for k, v in table.items():
        name = f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k)
        if isinstance(v, dict):
            subs.append(f"[{name}]\n" + dump_table(v, name))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            subs += [f"[[{name}]]\n" + dump_table(x, name) for x in v]
        else:
            lines.append(f"{json.dumps(k)} = {_toml_value(v, name)}")
    return "\n".join(lines) + ("\n" if lines else "") + "".join("\n" + s for s in subs)


def write_table(path: str | Path, table: dict[str, Any]) -> Path:
    """Write ``table`` as a TOML file (:func:`dump_table`); returns the path."""
    p = Path(path)
    p.write_text(dump_table(table))
    return p


def write_json_atomic(path: str | Path, data: Any, indent: int | None = None) -> Path:
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename: a reader never sees half
    a file, and a crash mid-write leaves the old one. Errors (OSError) are the caller's."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent) + "\n")
    tmp.replace(p)
    return p


def write_npz_atomic(path: str | Path, arrays: dict[str, Any]) -> Path:
    """Write ``arrays`` as a compressed NumPy ``.npz`` to ``path`` exactly (no suffix added), through a
    temporary file and a rename, as :func:`write_json_atomic`. Errors (OSError) are the caller's."""
    import numpy as np

    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez_compressed(f, **arrays)
    tmp.replace(p)
    return p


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

"""Typed, validated configuration: frozen dataclasses built from TOML tables.

Every field of a config dataclass is declared with :func:`param`, which records its unit, its bounds
and a one-line description (the PX4 parameter-metadata idea). :func:`build` turns a parsed table
into the dataclass and refuses unknown keys, wrong types and values out of range, naming the key
path (``bsnn.learning_rate_per_s``) and the reason. Cross-field rules live in a ``check()`` method
on the dataclass that raises :class:`ConfigError` with a key path relative to that table.

This module does no file I/O (see :mod:`mavlink_bridge.common.configfile` for that), so pure cores may
declare their configs with it.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value was refused.

    Attributes
    ----------
    key : str
        Dotted key path inside the file (``companion.bsnn.learning_rate_per_s``), or ``""``.
    reason : str
        Why it was refused.
    file : str or None
        The file it came from, when known.
    """

    def __init__(self, key: str, reason: str, file: str | None = None) -> None:
        self.key = key
        self.reason = reason
        self.file = file
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = f"{self.file}: " if self.file else ""
        key = f"{self.key}: " if self.key else ""
        return f"{where}{key}{self.reason}"

    def within(self, prefix: str = "", file: str | None = None) -> ConfigError:
        """The same error with ``prefix`` put in front of the key path and ``file`` filled in."""
        key = ".".join(p for p in (prefix, self.key) if p)
        return ConfigError(key, self.reason, self.file or file)


def param(
    default: Any = dataclasses.MISSING,
    *,
    unit: str = "",
    doc: str = "",
    min: float | None = None,  # noqa: A002 - the natural name in a schema
    max: float | None = None,  # noqa: A002
    gt: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | typing.Callable[[], tuple[Any, ...]] | None = None,
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with schema metadata.

    ``min``/``max`` are inclusive bounds, ``gt``/``lt`` exclusive ones; for tuples they apply to
    every element. ``choices`` is a tuple, or a function that returns one (a registry's names).
    """
    meta = {"unit": unit, "doc": doc, "min": min, "max": max, "gt": gt, "lt": lt, "choices": choices}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _check_number(value: float, meta: dict[str, Any], key: str) -> None:
    if not math.isfinite(value):
        raise ConfigError(key, f"must be finite, got {value!r}")
    lo, hi, gt, lt = meta.get("min"), meta.get("max"), meta.get("gt"), meta.get("lt")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if lo is not None and value < lo:
        raise ConfigError(key, f"must be >= {lo}{unit}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(key, f"must be <= {hi}{unit}, got {value!r}")
    if gt is not None and not value > gt:
        raise ConfigError(key, f"must be > {gt}{unit}, got {value!r}")
    if lt is not None and not value < lt:
        raise ConfigError(key, f"must be < {lt}{unit}, got {value!r}")


def _convert(tp: Any, value: Any, meta: dict[str, Any], key: str, base: Any = None) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"unsupported union {tp!r} at {key}")
        return _convert(args[0], value, meta, key)
    if _is_dataclass_type(tp):
        if not isinstance(value, dict):
            raise ConfigError(key, f"must be a table, got {type(value).__name__}")
        return build(tp, value, prefix=key, base=base)
    if origin is tuple:
        elems = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(key, f"must be an array, got {type(value).__name__}")
        if len(elems) == 2 and elems[1] is Ellipsis:
            elem_types = [elems[0]] * len(value)
        else:
            if len(value) != len(elems):
                raise ConfigError(key, f"must have {len(elems)} elements, got {len(value)}")
            elem_types = list(elems)
        return tuple(_convert(t, v, meta, f"{key}[{i}]") for i, (t, v) in enumerate(zip(elem_types, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"must be an integer, got {value!r}")
        _check_number(value, meta, key)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"must be a number, got {value!r}")
        value = float(value)
        _check_number(value, meta, key)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"must be a string, got {value!r}")
        choices = meta.get("choices")
        if callable(choices):  # a registry's names, read when the value is checked
            choices = choices()
        if choices is not None and value not in choices:
            raise ConfigError(key, f"must be one of {', '.join(map(str, choices))}; got {value!r}")
        return value
    raise TypeError(f"unsupported field type {tp!r} at {key}")


def build(cls: type[T], table: dict[str, Any], prefix: str = "", base: T | None = None) -> T:
    """Build the frozen dataclass ``cls`` from a parsed TOML table, validating every key.

    Keys the table leaves out take the value of ``base`` when given, else the field's default. A
    nested table is built over its field's default *instance*, so a partial ``[controller.attitude_rp]``
    keeps the attitude defaults for the keys it does not name (not the generic class defaults).

    Raises
    ------
    ConfigError
        On an unknown key, a missing required key, a wrong type, a value out of its bounds, or a
        failed ``check()``; the key path is relative to the file (``prefix`` + key).
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    for name in table:
        if name not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(_join(prefix, name), f"unknown key (known keys: {known})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = _join(prefix, name)
        inherited = getattr(base, name) if base is not None else None
        if name in table:
            nested_base = inherited
            if nested_base is None and f.default_factory is not dataclasses.MISSING:
                nested_base = f.default_factory()
            kwargs[name] = _convert(hints[name], table[name], dict(f.metadata), key,
                                    nested_base if _is_dataclass_type(hints[name]) else None)
        elif base is not None:
            kwargs[name] = inherited
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(key, "is required")
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        raise exc.within(prefix) from None
    check = getattr(obj, "check", None)
    if callable(check):
        try:
            check()
        except ConfigError as exc:
            raise exc.within(prefix) from None
    return obj


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """``(key, default, unit, doc)`` rows for every field, recursively: a parameter reference."""
    rows: list[tuple[str, str, str, str]] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = _join(prefix, f.name)
        tp = hints[f.name]
        if _is_dataclass_type(tp):
            rows.extend(describe(tp, key))
            continue
        default = f.default if f.default is not dataclasses.MISSING else "(required)"
        rows.append((key, repr(default), f.metadata.get("unit", ""), f.metadata.get("doc", "")))
    return rows

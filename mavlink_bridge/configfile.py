"""Reading configuration files: TOML with :mod:`tomllib`, into the dataclasses of :mod:`.schema`.

The only place in the project that opens a config file. Errors carry the file, the key path and
the reason (``configs/companion/x.toml: bsnn.learning_rate_per_s: must be > 0``).
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

from .schema import ConfigError, build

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
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"not valid TOML: {exc}", str(p)) from None
    except OSError as exc:
        raise ConfigError("", f"cannot be read: {exc.strerror}", str(p)) from None


def load(cls: type[T], path: str | Path, section: str | None = None) -> T:
    """Load ``cls`` from the TOML file ``path`` (or from its table ``section``)."""
    table = read_table(path)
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

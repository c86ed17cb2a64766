"""The campaign's results: a Parquet dataset (``DIR/runs/part-*.parquet``), one row per run.

Rows are buffered and written in parts (every ``batch_rows`` rows or ``batch_s`` seconds, and on
close); each part is written to a temporary name and renamed, so an interrupted campaign leaves only
whole parts. A key is stored once: :meth:`RunStore.add` ignores a key it already holds (a run that a
dead worker's replacement finished again), and :func:`read_rows` keeps the first row of a key. The one
exception is a retried failure (``companion campaign --retry-failed``): an ``ok`` row of a key whose
stored row failed or timed out is stored too, and supersedes it (the first ``ok`` row of a key wins).
"""
from __future__ import annotations

import os
import time
import uuid
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["RunStore", "read_rows", "read_table", "RUNS_DIR"]

RUNS_DIR = "runs"


def _normalise(row: dict[str, Any]) -> dict[str, Any]:
    """Metric integers as floats, so a column keeps one type across parts (bools stay bools)."""
    return {k: float(v) if k.startswith("metric.") and isinstance(v, int) and not isinstance(v, bool) else v
            for k, v in row.items()}


def _parts(out_dir: Path) -> list[Path]:
    d = out_dir / RUNS_DIR
    return sorted(d.glob("part-*.parquet")) if d.is_dir() else []


def read_table(out_dir: str | Path) -> pa.Table:
    """Every part of the dataset as one table (columns unified across parts; a key once)."""
    parts = [pq.read_table(p) for p in _parts(Path(out_dir))]
    if not parts:
        return pa.table({"key": pa.array([], pa.string())})
    table = pa.concat_tables(parts, promote_options="permissive")
    keys = table.column("key").to_pylist()
    status = table.column("status").to_pylist() if "status" in table.column_names else ["ok"] * len(keys)
    first: dict[str, int] = {}
    for i, k in enumerate(keys):
        first.setdefault(k, i)
    for i, k in enumerate(keys):  # a retried failure: its first ok row supersedes it
        if status[i] == "ok" and status[first[k]] != "ok":
            first[k] = i
    keep = [first[k] == i for i, k in enumerate(keys)]
    return table.filter(pa.array(keep)) if not all(keep) else table


def read_rows(out_dir: str | Path) -> list[dict[str, Any]]:
    """The dataset's rows as dicts (a key once)."""
    rows: list[dict[str, Any]] = read_table(out_dir).to_pylist()
    return rows


class RunStore:
    """Appends rows to the dataset in ``out_dir`` (module docstring)."""

    def __init__(self, out_dir: str | Path, batch_rows: int = 256, batch_s: float = 10.0) -> None:
        self.dir = Path(out_dir) / RUNS_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self.batch_rows, self.batch_s = batch_rows, batch_s
        self._keys: set[str] = set()
        self._failed: set[str] = set()  # keys held only by failed or timed-out rows
        for p in _parts(Path(out_dir)):
            t = pq.read_table(p, columns=[c for c in ("key", "status") if c in pq.read_schema(p).names])
            status = t.column("status").to_pylist() if "status" in t.column_names else None
            for i, k in enumerate(t.column("key").to_pylist()):
                ok = status is None or status[i] == "ok"
                if k not in self._keys and not ok:
                    self._failed.add(k)
                elif ok:
                    self._failed.discard(k)
                self._keys.add(k)
        self._buffer: list[dict[str, Any]] = []
        self._last_flush = time.monotonic()
        self.duplicates = 0

    def keys(self) -> set[str]:
        """The keys stored or buffered."""
        return set(self._keys)

    def failed_keys(self) -> set[str]:
        """The keys held only by failed or timed-out rows (what ``--retry-failed`` runs again)."""
        return set(self._failed)

    def add(self, row: dict[str, Any]) -> bool:
        """Buffer ``row``; False (and nothing stored) if its key is already held, unless only by failed
        rows (a retry: stored whatever its outcome; an ``ok`` one supersedes them)."""
        key, ok = row["key"], row.get("status") == "ok"
        if key in self._keys and key not in self._failed:
            self.duplicates += 1
            return False
        self._keys.add(key)
        if ok:
            self._failed.discard(key)
        self._buffer.append(_normalise(row))
        if len(self._buffer) >= self.batch_rows or time.monotonic() - self._last_flush >= self.batch_s:
            self.flush()
        return True

    def flush(self) -> None:
        """Write the buffered rows as one part (atomically: a temporary name, then a rename)."""
        self._last_flush = time.monotonic()
        if not self._buffer:
            return
        names = list(dict.fromkeys(k for row in self._buffer for k in row))  # the union, in first-seen order
        table = pa.table({k: pa.array([row.get(k) for row in self._buffer]) for k in names})
        name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
        tmp = self.dir / f".{name}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, self.dir / name)
        self._buffer.clear()

    def close(self) -> None:
        self.flush()

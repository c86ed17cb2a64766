"""Running a campaign on Dask: a local cluster of worker processes by default, or a running cluster.

``run_campaign(spec, out_dir)``:

1. expands and validates the spec (nothing starts if one run's configs are bad);
2. connects: a ``LocalCluster`` of one single-threaded worker process per core on 127.0.0.1 (the user
   sets nothing up), or ``scheduler="tcp://HOST:8786"``: a running ``dask scheduler`` with its
   ``dask worker``\\ s. A scheduler that does not answer, or has no worker, within
   ``connect_timeout_s`` is a :class:`CampaignError` before anything is written;
3. skips the keys the dataset in ``out_dir`` already holds (resumable; with ``retry_failed``, the keys
   whose only row failed or timed out run again, and a success supersedes the failure), and submits the rest through a
   bounded window of futures (a 10⁴-run campaign never holds 10⁴ pickled runs on the scheduler);
4. stores each row as it arrives (:class:`~companion.campaign.store.RunStore`). A run that raises or
   times out is a ``failed``/``timeout`` row (the runner catches it). A worker that dies has its runs
   rescheduled by Dask on the others; a run that kills ``allowed-failures`` workers in a row is
   recorded as failed with that reason. A key is stored once, whoever finished it.

A live progress bar (``rich``) shows done / failed / remaining and an ETA on a terminal; elsewhere a line
every 10 %. Ctrl-C stores what has finished and stops (exit 130 from the CLI); a rerun goes on.
"""
from __future__ import annotations

import contextlib
import itertools
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.campaign.runner import execute_run, identity
from companion.campaign.spec import CampaignSpec, Run
from companion.campaign.store import RunStore

__all__ = ["run_campaign", "CampaignError", "CampaignResult", "CAMPAIGN_FILE"]

CAMPAIGN_FILE = "campaign.json"
log = logging.getLogger("companion.campaign")


class CampaignError(Exception):
    """The campaign cannot run (no scheduler, no workers): nothing was written."""


@dataclass
class CampaignResult:
    """What one invocation did."""

    total: int
    skipped: int
    ok: int
    failed: int
    wall_s: float
    workers: int
    duplicates: int
    dashboard: str | None
    run_wall_s: float = 0.0
    """From the first submission to the last row stored (the cluster's start and stop left out)."""


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int | None, connect_timeout_s: float) -> Iterator[tuple[Any, str | None]]:
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"no Dask scheduler answered at {scheduler} within {connect_timeout_s:g} s: "
                                f"{exc}") from None
        try:
            try:
                client.wait_for_workers(1, timeout=connect_timeout_s)
            except (OSError, TimeoutError) as exc:
                raise CampaignError(f"the scheduler at {scheduler} has no worker after {connect_timeout_s:g} s "
                                    f"(start one: dask worker {scheduler})") from exc
            services = client.scheduler_info().get("services", {})
            yield client, (client.dashboard_link if "dashboard" in services else None)
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    try:
        import bokeh  # noqa: F401 - the dashboard needs it; without it there is none

        dashboard: str | None = "127.0.0.1:0"
    except ImportError:
        dashboard = None
    import dask

    # a worker's statistical profiler samples every thread's stack every 10 ms, taking the GIL from the
    # run: it cost each run 7-15 % (the campaign bench, bare loop against one worker). Its event-loop tick,
    # memory and system monitors were measured too and cost nothing that could be seen.
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               scheduler_port=0, dashboard_address=dashboard, silence_logs=logging.ERROR)
    try:
        client = Client(cluster, set_as_default=False)
        try:
            yield client, (client.dashboard_link if dashboard else None)
        finally:
            client.close()
    finally:
        cluster.close()


def _warm_up() -> None:
    """Prepare a worker process for its runs (once per worker, not per run): import the simulators; move
    what the worker holds so far (Dask's state, every module) out of the cycle collector's sight
    (``gc.freeze``), so that its full collections stop walking it; and let the run's thread keep the GIL
    50 ms at a time instead of 5 (``sys.setswitchinterval``), so that the worker's event loop, which wakes
    every 20 ms, interrupts a run less often (a heartbeat waits at most 50 ms more). Measured on one
    worker, 24 runs: 3.26–3.36 s as the worker comes, 3.08–3.12 s with both, 3.04–3.10 s in a bare loop.
    """
    import gc

    import companion.campaign.runner  # noqa: F401
    import companion.offline.sim  # noqa: F401
    import companion.offline.split  # noqa: F401

    gc.collect()
    gc.freeze()
    sys.setswitchinterval(0.05)


class _Progress:
    """done / failed / remaining with an ETA: a rich bar on a terminal, a line every 10 % elsewhere."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.done = self.failed = 0
        self.t0 = time.monotonic()
        self._next_line = 0.1
        self._bar: Any = None
        if enabled and sys.stderr.isatty() and total:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(TextColumn("campaign"), BarColumn(),
                                 TextColumn("{task.fields[done]} done · {task.fields[failed]} failed · "
                                            "{task.fields[left]} remaining"),
                                 TextColumn("ETA"), TimeRemainingColumn(), console=Console(stderr=True))
            self._bar.start()
            self._task = self._bar.add_task("runs", total=total, done=0, failed=0, left=total)

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, done=self.done - self.failed, failed=self.failed,
                             left=self.total - self.done)
        elif self.enabled and self.done / self.total >= self._next_line:
            rate = self.done / max(time.monotonic() - self.t0, 1e-9)
            eta = (self.total - self.done) / rate
            print(f"campaign: {self.done - self.failed} done, {self.failed} failed, {self.total - self.done} "
                  f"remaining, ETA {eta:.0f} s", file=sys.stderr, flush=True)
            self._next_line += 0.1

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _write_campaign_file(spec: CampaignSpec, out: Path, total: int) -> None:
    """``campaign.json``: what the report needs (the sweep keys, the axes) and a copy of the spec."""
    meta = {"name": spec.name, "description": spec.description, "spec": spec.path, "runners": spec.runners,
            "controllers": spec.controllers, "vehicles": spec.vehicles, "scenarios": spec.scenarios,
            "seeds": len(spec.seeds), "sweep_keys": spec.sweep_keys, "runs": total}
    (out / CAMPAIGN_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    shutil.copyfile(spec.path, out / "spec.toml")


def _killed_row(run: Run, exc: BaseException) -> dict[str, Any]:
    row = identity(run)
    row.update({"status": "failed", "error": f"{type(exc).__name__}: {exc}", "wall_s": None, "worker": None,
                "metrics_json": "{}"})
    return row


def run_campaign(spec: CampaignSpec, out_dir: str | Path, *, scheduler: str | None = None,
                 workers: int | None = None, connect_timeout_s: float = 10.0, progress: bool = True,
                 on_row: Callable[[dict[str, Any], Any], None] | None = None, window: int | None = None,
                 batch_rows: int = 256, batch_s: float = 10.0, runs: list[Run] | None = None,
                 retry_failed: bool = False) -> CampaignResult:
    """Run every run of ``spec`` not yet in ``out_dir`` (module docstring); returns the counts.

    ``on_row(row, client)`` (optional) is called after each stored row (tests use it to kill a worker).
    ``runs`` (optional) replaces ``spec.runs()``: an explicit list of runs under the spec's name.
    Raises :class:`~mavlink_bridge.common.schema.ConfigError` for a bad spec and :class:`CampaignError`
    when there is nothing to run on; neither writes anything.
    """
    runs = spec.runs() if runs is None else runs
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CampaignError(f"{out} is a file, not a folder")
    wall0 = time.perf_counter()
    with _client(scheduler, workers, connect_timeout_s) as (client, dashboard):
        if dashboard:
            print(f"campaign: Dask dashboard at {dashboard}", file=sys.stderr)
        out.mkdir(parents=True, exist_ok=True)
        store = RunStore(out, batch_rows=batch_rows, batch_s=batch_s)
        done = store.keys() - (store.failed_keys() if retry_failed else set())
        pending = [r for r in runs if r.key not in done]
        _write_campaign_file(spec, out, len(runs))
        n_workers = len(client.scheduler_info().get("workers", {})) or 1
        client.run(_warm_up)
        bar = _Progress(len(pending), progress)
        ok = failed = 0
        by_key = {f"run-{r.key}": r for r in pending}
        todo = iter(pending)
        from distributed import as_completed

        def submit(r: Run) -> Any:
            return client.submit(execute_run, r, key=f"run-{r.key}", pure=False, retries=0)

        t_runs = time.perf_counter()
        first = [submit(r) for r in itertools.islice(todo, window or max(8, 4 * n_workers))]
        futures = as_completed(first, loop=client.loop)
        try:
            for fut in futures:
                run = by_key[fut.key]
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker and the like: the run is recorded
                    row = _killed_row(run, exc)
                fut.release()
                if store.add(row):
                    good = row["status"] == "ok"
                    ok, failed = ok + good, failed + (not good)
                    bar.update(good)
                    if on_row is not None:
                        on_row(row, client)
                nxt = next(todo, None)
                if nxt is not None:
                    futures.add(submit(nxt))
        finally:
            run_wall = time.perf_counter() - t_runs
            bar.close()
            store.close()
    return CampaignResult(run_wall_s=run_wall, total=len(runs), skipped=len(runs) - len(pending), ok=ok, failed=failed,
                          wall_s=time.perf_counter() - wall0, workers=n_workers, duplicates=store.duplicates,
                          dashboard=dashboard)

"""One way to run many independent jobs: in this process, a local process pool, or any
``concurrent.futures.Executor`` (a Dask cluster's ``Client.get_executor()``).

``compare`` and ``campaign`` both run through ``run_unordered``: the job function is the same
wherever it runs, so a result cannot depend on where it ran.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed, wait
from typing import TypeVar

from etv_hil.tools.runtime.interruption import RunInterruptedError, die_with

Job = TypeVar("Job")
Result = TypeVar("Result")


def default_workers() -> int:
    """The CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


GRACE_S = 10.0
"""After a signal, runs in flight that finish within this are kept; the others are stopped."""


def _worker_start(parent: int) -> None:
    """A pool worker dies with its parent, and leaves a terminal's Ctrl-C to it (the parent keeps
    what finishes within its grace)."""
    die_with(parent, signal.SIGKILL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_unordered(
    function: Callable[[Job], Result],
    jobs: Sequence[Job],
    workers: int,
    on_done: Callable[[int, Result], None],
    executor: Executor | None = None,
    grace_s: float = GRACE_S,
) -> None:
    """Call ``function`` on every job; ``on_done(index, result)`` in this process as each finishes.

    ``executor`` None: ``workers`` <= 1 runs the jobs here one after the other, more a process pool
    of that size. An exception from a job (or a signal here) cancels the jobs not started and is
    raised once the pool has stopped; what ``on_done`` was given before stays given. After a
    signal the jobs in flight get ``grace_s`` to finish (and go to ``on_done``); the pool's
    workers still running then are stopped."""
    if executor is None and workers <= 1:
        for index, job in enumerate(jobs):
            on_done(index, function(job))
        return
    own = executor is None
    pool = _process_pool(workers) if executor is None else executor
    futures: dict[Future[Result], int] = {}
    try:
        for index, job in enumerate(jobs):
            futures[pool.submit(function, job)] = index
        for future in as_completed(futures):
            on_done(futures[future], future.result())
    except RunInterruptedError:
        _keep_graceful(futures, on_done, grace_s)
        if own:
            # workers still running past the grace are stopped, not waited for (60 s it took)
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
        raise
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    finally:
        if own:
            pool.shutdown(wait=True, cancel_futures=True)


def _process_pool(workers: int) -> ProcessPoolExecutor:
    """A local pool of ``workers`` processes. Spawned, not forked: a fresh interpreter per worker on
    every platform, nothing inherited from a parent that may hold threads or open buses. Each
    worker dies with this process: a SIGKILLed campaign or compare left its workers behind."""
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_start,
        initargs=(os.getpid(),),
    )


def _keep_graceful(
    futures: dict[Future[Result], int], on_done: Callable[[int, Result], None], grace_s: float
) -> None:
    """After a signal: cancel the jobs not started, and give ``on_done`` those in flight that
    finish within ``grace_s``."""
    for future in futures:
        future.cancel()
    finished, _ = wait([f for f in futures if not f.cancelled()], timeout=grace_s)
    for future in finished:
        with contextlib.suppress(Exception):  # a run that failed in its grace is not kept
            on_done(futures[future], future.result())

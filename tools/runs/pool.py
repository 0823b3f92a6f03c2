"""One way to run many independent jobs: in this process, a local process pool, or any
``concurrent.futures.Executor`` (a Dask cluster's ``Client.get_executor()``).

``compare`` and ``campaign`` both run through ``run_unordered``: the job function is the same
wherever it runs, so a result cannot depend on where it ran.

The local pool's workers stay warm: started from a fork server that imported the job function's
module once (where the platform has one; spawned elsewhere), each runs its ``warm`` once and then
job after job; jobs go out in chunks of ``chunk_size`` and each chunk's results come back as it
finishes.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed, wait
from multiprocessing import forkserver
from multiprocessing.context import BaseContext
from typing import TypeVar

from etv_hil.tools.runtime.interruption import RunInterruptedError, die_with

Job = TypeVar("Job")
Result = TypeVar("Result")


def default_workers() -> int:
    """The CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


GRACE_S = 10.0
"""After a signal, runs in flight that finish within this are kept; the others are stopped."""


def _worker_start(
    parent: int, environment: dict[str, str], forked: bool, warm: Callable[[], object] | None
) -> None:
    """A pool worker dies with its parent, and leaves a terminal's Ctrl-C to it (the parent keeps
    what finishes within its grace); it sees the parent's environment of now and runs ``warm``.

    A worker ``forked`` by the fork server is the server's child: it watches the server, which
    exits when its one client, ``parent``, does. The server was started with the environment of
    the first pool of this process: a worker takes the one of its own pool's start, as a spawned
    worker would (its working directory and ``sys.path`` multiprocessing hands over itself)."""
    if forked:
        # multiprocessing hands each forked process the write end of the pipe by which the server
        # knows its client lives: a worker holding it kept the server, and so itself, alive
        # after a SIGKILL of the parent (the server exits when every holder has closed it)
        os.close(forkserver._forkserver._forkserver_alive_fd)  # type: ignore[attr-defined]
        forkserver._forkserver._forkserver_alive_fd = None  # type: ignore[attr-defined]
        die_with(os.getppid(), signal.SIGKILL)
        try:
            os.kill(parent, 0)
        except ProcessLookupError:
            sys.exit(128 + signal.SIGKILL)
    else:
        die_with(parent, signal.SIGKILL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if environment != os.environ:
        os.environ.clear()
        os.environ.update(environment)
    if warm is not None:
        warm()


def _run_chunk(
    function: Callable[[Job], Result], chunk: Sequence[tuple[int, Job]]
) -> list[tuple[int, Result]]:
    """The jobs of one chunk, in this worker, one after the other (module level: pickled by name)."""
    return [(index, function(job)) for index, job in chunk]


def chunks(jobs: Sequence[Job], size: int) -> list[list[tuple[int, Job]]]:
    """The jobs with their indices, ``size`` at a time."""
    numbered, size = list(enumerate(jobs)), max(1, size)
    return [numbered[start : start + size] for start in range(0, len(numbered), size)]


def run_unordered(
    function: Callable[[Job], Result],
    jobs: Sequence[Job],
    workers: int,
    on_done: Callable[[int, Result], None],
    executor: Executor | None = None,
    grace_s: float = GRACE_S,
    chunk_size: int = 1,
    warm: Callable[[], object] | None = None,
) -> None:
    """Call ``function`` on every job; ``on_done(index, result)`` in this process as each finishes.

    ``executor`` None: ``workers`` <= 1 runs the jobs here one after the other, more a process pool
    of that size whose workers each run ``warm`` first (a module-level function: it is pickled).
    Jobs are handed out ``chunk_size`` at a time (any executor; one chunk's results come back
    together, when it finishes). An exception from a job (or a signal here) cancels the jobs not
    started and is raised once the pool has stopped; what ``on_done`` was given before stays
    given. After a signal the chunks in flight get ``grace_s`` to finish (and go to ``on_done``);
    the pool's workers still running then are stopped."""
    if executor is None and workers <= 1:
        for index, job in enumerate(jobs):
            on_done(index, function(job))
        return
    own = executor is None
    pool = _process_pool(workers, function, warm) if executor is None else executor
    futures: dict[Future[list[tuple[int, Result]]], int] = {}

    def give(future: Future[list[tuple[int, Result]]]) -> None:
        for index, result in future.result():
            on_done(index, result)

    try:
        for number, chunk in enumerate(chunks(jobs, chunk_size)):
            futures[pool.submit(_run_chunk, function, chunk)] = number
        for future in as_completed(futures):
            give(future)
    except RunInterruptedError:
        _keep_graceful(futures, give, grace_s)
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


def _start_method() -> BaseContext:
    """The fork server where the platform has one (Linux, macOS) and its workers can let it go
    (``_worker_start``), else spawn."""
    server = "forkserver" in multiprocessing.get_all_start_methods() and hasattr(
        getattr(forkserver, "_forkserver", None), "_forkserver_alive_fd"
    )
    return multiprocessing.get_context("forkserver" if server else "spawn")


def _process_pool(
    workers: int, function: Callable[..., object], warm: Callable[[], object] | None
) -> ProcessPoolExecutor:
    """A local pool of ``workers`` processes, each a fresh interpreter's: forked by the fork server
    (itself a new interpreter, started once per process, that imported ``function``'s module and
    nothing of this process: no thread, no open bus), else spawned. 2 spawned workers took 1.3 s to
    start on a quiet machine and up to 4.0 s at load 3 (each imports), 0.2-0.6 s to exit; forked
    from the server, 1.2-1.4 s (its imports, once) and 0.01-0.02 s, and the next pool of this
    process starts warm. Each worker dies with this process: a SIGKILLed campaign or compare left
    its workers behind."""
    context = _start_method()
    forked = context.get_start_method() == "forkserver"
    if forked:
        # heeded by the server's first start only: a later pool's module is imported by its worker
        context.set_forkserver_preload([function.__module__])  # type: ignore[attr-defined]
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_worker_start,
        initargs=(os.getpid(), dict(os.environ), forked, warm),
    )


def _keep_graceful(
    futures: dict[Future[list[tuple[int, Result]]], int],
    give: Callable[[Future[list[tuple[int, Result]]]], None],
    grace_s: float,
) -> None:
    """After a signal: cancel the chunks not started, and ``give`` those in flight that finish
    within ``grace_s``."""
    for future in futures:
        future.cancel()
    finished, _ = wait([f for f in futures if not f.cancelled()], timeout=grace_s)
    for future in finished:
        with contextlib.suppress(Exception):  # a chunk that failed in its grace is not kept
            give(future)

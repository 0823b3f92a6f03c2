"""A Dask cluster as a ``concurrent.futures`` executor: the campaign's task function runs there as it
does in the local pool. Dask's ``distributed`` is the optional extra ``etv-hil[dask]``.

``--scheduler local`` starts a LocalCluster of ``workers`` single-threaded worker processes bound to
127.0.0.1 (stopped with the campaign); ``--scheduler tcp://HOST:PORT`` connects to a running
scheduler (``dask scheduler``) whose workers (``dask worker tcp://HOST:PORT``) have etv-hil installed.
"""

from __future__ import annotations

import contextlib
import importlib.util
import re
from collections.abc import Iterator
from concurrent.futures import Executor

from etv_hil.tools.runs.folder import RunError

LOCAL = "local"
ADDRESS = re.compile(r"tcp://[^\s:/]+:\d{1,5}")
INSTALL_HINT = "pip install 'etv-hil[dask]'"
CONNECT_TIMEOUT_S = 10.0


def available() -> bool:
    return importlib.util.find_spec("distributed") is not None


def valid_scheduler(text: str) -> bool:
    return text == LOCAL or ADDRESS.fullmatch(text) is not None


@contextlib.contextmanager
def dask_executor(scheduler: str, workers: int) -> Iterator[Executor]:
    """An executor on the Dask cluster ``scheduler`` names; the LocalCluster it may start stops after."""
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        if scheduler == LOCAL:
            # one thread a worker: a run is pure Python, threads would only share one GIL
            cluster = stack.enter_context(
                LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    # None does not turn the dashboards off (they default to :8787, every
                    # interface): a free port on 127.0.0.1 keeps every socket of the cluster local
                    dashboard_address="127.0.0.1:0",
                    worker_dashboard_address="127.0.0.1:0",
                )
            )
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout=CONNECT_TIMEOUT_S))
            except OSError as exc:  # TimeoutError included: no scheduler there
                raise RunError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        # pure=False: two runs are never the same task to Dask, whatever their arguments
        yield client.get_executor(pure=False)

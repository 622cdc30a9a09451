"""The cells of a study on a Dask cluster (`dask.distributed`): a `LocalCluster` of worker
processes on this machine, or a running cluster reached by its scheduler's address.

Each cell is one task (`task.run_cell`), submitted with the study's shared settings; results
come back in any order and are returned in grid order, so the table does not depend on how many
workers ran it or which finished first. A worker lost in mid-study (killed, out of memory, its
machine gone) loses no result: the scheduler runs its tasks again on another worker (Dask's
`distributed.scheduler.allowed-failures`, 3 by default, bounds how often one task may take a
worker down with it before the study stops as a fault).

The local cluster binds to 127.0.0.1 only, has no dashboard, and its workers run one thread
each (the cells are CPU-bound numpy: processes, not threads, give the parallelism). A remote
cluster's workers must run the same version of this project.

Not done here: choosing the number of workers of a remote cluster, or adapting it.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from calib import InputError
from daq.boundary import CommandFaultError
from daq.study.grid import Cell
from daq.study.task import Shared, run_cell

log = logging.getLogger("daq.study")

LOCAL_HOST = "127.0.0.1"
CONNECT_TIMEOUT_S = 10.0


def default_workers() -> int:
    """One worker a core of this machine."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1)


@contextlib.contextmanager
def client_for(scheduler: str | None, n_workers: int, *, verbose: int = 0) -> Iterator[Any]:
    """A Dask client: of a new `LocalCluster` of `n_workers` processes (closed on exit, its
    workers with it), or of the running cluster at `scheduler` (left running). Dask's own
    INFO lines (workers starting and leaving) are shown with `verbose` > 1 only."""
    from distributed import Client

    # importing distributed set its loggers' levels from Dask's configuration
    logging.getLogger("distributed").setLevel(logging.INFO if verbose > 1 else logging.WARNING)

    if scheduler is None:
        cluster = _local_cluster(n_workers)
        try:
            with Client(cluster) as client:
                yield client
        except BaseException:
            _quiet_distributed()
            raise
        finally:
            cluster.close()
        return
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError("--scheduler", scheduler, f"cannot connect: {exc}") from None
    with client:
        yield client


def _quiet_distributed() -> None:
    """Dask's loggers at ERROR: after an interruption, the workers (in this process group, they
    got the signal too) exit, and the nannies' warnings about how they did are not news."""
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.ERROR)


def _local_cluster(n_workers: int) -> Any:
    """A new LocalCluster on 127.0.0.1; one interrupted while starting (SIGINT, SIGTERM) is
    closed here, its started workers with it, before the interruption goes on (left to Dask's
    own exit handler, its close fails loudly at the interpreter's exit)."""
    from distributed import LocalCluster
    from distributed.deploy.spec import SpecCluster

    before = set(SpecCluster._instances)
    try:
        return LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            host=LOCAL_HOST,
            dashboard_address=None,
            # the scheduler's HTTP endpoints (health, metrics; no dashboard) on a free port
            # of 127.0.0.1, never on 8787 of every interface
            scheduler_kwargs={"dashboard": False, "dashboard_address": f"{LOCAL_HOST}:0"},
            # the workers' own log lines: what goes wrong in a cell reaches the client as the
            # cell's exception, a lost worker as KilledWorker (a CommandFaultError here); what a
            # worker logs at ERROR by itself is its heartbeat failing while the cluster closes
            # (SIGINT, SIGTERM), a traceback under the one line of the interruption
            silence_logs=logging.CRITICAL,
        )
    except BaseException:
        # the startup's own tasks, cut short, would each log "Task exception was never
        # retrieved" on the way out: the interruption is the one line the user sees
        logging.getLogger("asyncio").setLevel(logging.CRITICAL)
        _quiet_distributed()
        for started in set(SpecCluster._instances) - before:
            with contextlib.suppress(Exception):
                started.close(timeout=10)
            SpecCluster._instances.discard(started)
        raise


def run_cells(
    client: Any,
    cells: Sequence[Cell],
    shared: Shared,
    on_result: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """Every cell's row, in grid order; `on_result(done)` after each result arrives."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    futures = client.map(run_cell, list(cells), shared=shared, pure=False)
    index = {f.key: c.index for f, c in zip(futures, cells, strict=True)}
    rows: dict[int, dict[str, Any]] = {}
    try:
        for done, (future, row) in enumerate(as_completed(futures, with_results=True), 1):
            rows[index[future.key]] = row
            if on_result is not None:
                on_result(done)
    except KilledWorker as exc:
        raise CommandFaultError(
            f"a campaign of the study took down every worker that ran it ({exc})"
        ) from None
    finally:
        client.cancel(futures)
    return [rows[c.index] for c in cells]

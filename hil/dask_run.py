"""A sweep's chunks on a Dask cluster (dask.distributed, the optional ``cluster`` extra).

``--dask ADDRESS`` connects to a running scheduler; ``--dask local`` starts a LocalCluster of
worker processes on this machine, listening on the loopback interface only. Chunks are submitted
a few at a time (memory stays bounded on both sides), their rows handed to the sinks in variant
order, and a stop cancels the chunks in flight on the cluster.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import UsageError
from .sweep_run import ChunkId, Outcome, Sink, Sweep, run_chunk


class Cluster:
    """A client of a scheduler, and the LocalCluster behind it when this process started one."""

    def __init__(self, client: Any, local: Any, threads: int | None) -> None:
        self.client, self.local, self.threads = client, local, threads

    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def describe(self) -> str:
        where = "local" if self.local is not None else self.client.scheduler.address
        return f"{where}, {self.workers()} workers"

    def close(self) -> None:
        self.client.close()
        if self.local is not None:
            self.local.close()


def connect(address: str, workers: int) -> Cluster:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--dask needs dask.distributed: pip install 'hil[cluster]'") from None
    if address == "local":
        # Worker processes, one kernel thread each (the processes are the parallelism).
        local = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                             host="127.0.0.1", dashboard_address=None, silence_logs=40)
        return Cluster(Client(local), local, 1)
    if "://" not in address and ":" not in address:
        raise UsageError(f"--dask {address}: expected a scheduler address (tcp://HOST:PORT) or "
                         "'local'")
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError) as e:
        raise UsageError(f"--dask {address}: cannot reach the scheduler: {e}") from None
    return Cluster(client, None, None)


def cluster_chunk(sweep: Sweep, cid: ChunkId, engine: str,
                  threads: int | None) -> NDArray[np.float64]:
    """run_chunk on a worker, with the kernel on ``threads`` threads (None: its cores)."""
    from . import kernel

    if kernel.available():
        kernel.set_threads(threads or os.cpu_count() or 1)
    return run_chunk(sweep, cid, engine)


def first_chunk(cluster: Cluster, sweep: Sweep, cid: ChunkId,
                engine: str) -> tuple[NDArray[np.float64], float]:
    """One chunk on one worker and the seconds it took there, round trip included: it times
    the cluster for the estimate. The worker runs one variant first, so that its compile (or
    cache load) of the kernel is not counted."""
    client = cluster.client
    worker = next(iter(client.scheduler_info().get("workers", {})), None)
    pin = {"workers": [worker], "allow_other_workers": False} if worker else {}
    client.submit(cluster_chunk, sweep, (cid[0], cid[1], cid[1] + 1), engine, cluster.threads,
                  pure=False, **pin).result()
    t0 = time.monotonic()
    cols = client.submit(cluster_chunk, sweep, cid, engine, cluster.threads, pure=False,
                         **pin).result()
    return np.asarray(cols), time.monotonic() - t0


def run_dask(cluster: Cluster, sweep: Sweep, chunks: Sequence[ChunkId], engine: str, sink: Sink,
             stop: threading.Event, progress: Callable[[int], None]) -> Outcome:
    from distributed import wait

    client = cluster.client
    t0 = time.monotonic()
    shared = client.scatter(sweep, broadcast=True)
    window = max(2, 2 * max(1, cluster.workers()))
    pending: dict[Any, int] = {}  # future -> position in chunks
    done: dict[int, NDArray[np.float64]] = {}
    submitted = written = 0
    out = Outcome()
    try:
        while written < len(chunks):
            while submitted < len(chunks) and len(pending) < window:
                fut = client.submit(cluster_chunk, shared, chunks[submitted], engine,
                                    cluster.threads, pure=False)
                pending[fut] = submitted
                submitted += 1
            if stop.is_set():
                out.interrupted = True
                break
            try:
                finished, _ = wait(list(pending), timeout=0.2, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue  # nothing done yet: look at the stop request again
            for fut in finished:
                position = pending.pop(fut)
                done[position] = fut.result()
            while written in done:
                cols = done.pop(written)
                sink(chunks[written], cols)
                out.rows += cols.shape[0]
                written += 1
                progress(out.rows)
    finally:
        if pending:
            client.cancel(list(pending))
    out.seconds = time.monotonic() - t0
    return out

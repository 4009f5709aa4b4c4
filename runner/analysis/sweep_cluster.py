"""Running a sweep's chunk tasks on Dask: a local cluster of worker processes or a scheduler's.

Dask (``distributed``) is imported only when a cluster is asked for.
"""

from __future__ import annotations

import hashlib
import time

from runner.analysis.sweep_chunk import ChunkResult, ChunkTask, _release_process, run_chunk
from runner.analysis.sweep_design import SweepError

CONNECT_TIMEOUT = 5.0
"""Seconds to reach a ``--scheduler`` before giving up."""
WORKER_TIMEOUT = 30.0
"""Seconds to wait for a ``--scheduler`` to have at least one worker."""


class ClusterError(RuntimeError):
    """A Dask cluster that failed while the sweep ran (a worker lost, a task that failed)."""


def _run_on_client(client, tasks: list[ChunkTask], progress) -> list[ChunkResult]:
    from distributed import as_completed

    token = hashlib.sha256(repr((tasks[0].sha256, tasks[0].sweep_seed, time.time_ns())).encode()).hexdigest()[:12]
    futures = [client.submit(run_chunk, task, key=f"sweep-{token}-chunk-{task.chunk}", pure=False)
               for task in tasks]
    done = 0
    try:
        for future in as_completed(futures):
            if future.status == "error":
                exc = future.exception()
                if isinstance(exc, SweepError):
                    raise exc
                raise ClusterError(f"chunk {futures.index(future)} failed on the cluster: "
                                   f"{type(exc).__name__}: {exc}")
            done += 1
            if progress:
                progress(done, len(tasks))
        return client.gather(futures)
    finally:
        try:
            client.run(_release_process)
        except Exception:  # a cluster already gone has no instances left to free
            pass


def _require_distributed(option: str) -> None:
    from importlib.util import find_spec

    if find_spec("distributed") is None:
        raise SweepError(f"{option} needs Dask: pip install 'dask[distributed]' (the project's sweep extra)")


def _run_local_cluster(tasks: list[ChunkTask], workers: int, progress) -> list[ChunkResult]:
    import logging

    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        return _run_on_client(client, tasks, progress)


def connect(address: str):
    """A Dask Client of the scheduler at ``address`` that has a worker; raise SweepError."""
    from distributed import Client

    try:
        client = Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"--scheduler {address}: cannot connect ({' '.join(str(exc).split())})") from None
    try:
        client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
    except (OSError, TimeoutError):
        client.close()
        raise SweepError(f"--scheduler {address}: no worker joined within {WORKER_TIMEOUT:g} s") from None
    return client

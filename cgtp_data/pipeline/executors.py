"""Executors: how chunk tasks are run (serially, in worker processes through joblib, or on a Dask cluster).

Every executor runs the same picklable, pure chunk function (:func:`cgtp_data.pipeline.chunks.run_chunk`)
over the same chunks, so the store's files and rows do not depend on which one ran them.
"""

from __future__ import annotations

import functools
import logging
import os
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Final, Protocol, TypeVar

from cgtp_data.errors import ConfigError

logger = logging.getLogger(__name__)

EXECUTORS: Final = ("auto", "serial", "joblib", "dask")
"""Names accepted by :func:`make_executor` (``cgtp-preprocess --executor``)."""

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    """Runs a picklable, pure function over work items; results come back in any order."""

    @property
    def num_workers(self) -> int: ...

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]: ...


class SerialExecutor:
    """Everything in the calling process (debugging, tests, ``-j 1``)."""

    num_workers = 1

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        for item in items:
            yield fn(item)


DRIVER_POLL_S: Final = 0.5
"""How often a worker process checks that the driver that started it is still alive."""
_watched_driver: int | None = None


def _exit_when_orphaned(driver_pid: int) -> None:
    """Ends this worker process once its parent is no longer ``driver_pid`` (the driver died, even by SIGKILL).

    loky's workers otherwise outlive a killed driver: each sleeps on its task queue forever, holding 150+ MiB and
    keeping the resource trackers alive with it. A worker killed here is mid-chunk at worst, and every write of a
    chunk is atomic, so the resumed run redoes that chunk from its journal.
    """
    import threading
    import time

    def watch() -> None:
        while os.getppid() == driver_pid:
            time.sleep(DRIVER_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="cgtp-driver-watch", daemon=True).start()


def _call_in_worker(driver_pid: int, fn: Callable[[T], R], item: T) -> R:
    """``fn(item)`` in a worker process, which first starts watching its driver (once per process)."""
    global _watched_driver
    if _watched_driver != driver_pid and os.getppid() == driver_pid:
        _watched_driver = driver_pid
        _exit_when_orphaned(driver_pid)
    return fn(item)


class JoblibExecutor:
    """Worker processes through joblib's loky backend; items are dispatched one at a time.

    Each worker exits on its own when the driver dies (:func:`_exit_when_orphaned`), so a killed run leaves no
    processes behind.
    """

    def __init__(self, n_jobs: int) -> None:
        if n_jobs < 1:
            raise ValueError(f"n_jobs must be >= 1, got {n_jobs}")
        self._n_jobs = n_jobs

    @property
    def num_workers(self) -> int:
        return self._n_jobs

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=self._n_jobs, backend="loky", batch_size=1, return_as="generator_unordered")
        call = functools.partial(_call_in_worker, os.getpid(), fn)
        yield from parallel(delayed(call)(item) for item in items)


LOCAL_WORKER_CONFIG: Final = {"distributed.worker.profile.enabled": False}
"""Dask settings of the workers of the LocalCluster ``DaskExecutor`` starts (a user's own cluster keeps its own).

The worker's statistical profiler samples every thread's stack every 10 ms (it feeds the dashboard, which a
LocalCluster here does not serve); on chunk tasks that hold the GIL for seconds it cost 20-30 % of the worker's
CPU (24,000 Argoverse 1 scenes, -j 2, alternating runs at one machine speed: 64.3 user CPU-s with it, 50.2
without; ``benchmarks/README.md``, issue 22).
"""


class DaskExecutor:
    """Chunk tasks as futures on a Dask cluster (``distributed``): an existing one, or a LocalCluster.

    Args:
        scheduler: ``tcp://host:8786`` (or any address ``distributed.Client`` takes), or the path of a
            scheduler file (``dask scheduler --scheduler-file``, dask-jobqueue); None starts a
            ``LocalCluster`` of ``n_workers`` processes with one thread each on 127.0.0.1.
        n_workers: LocalCluster size (ignored with ``scheduler``).
        window: tasks in flight per worker thread (the rest wait in the driver, so the scheduler
            never holds the whole plan of a 500k-scene run).

    Tasks are submitted with ``pure=False`` and no retries on exceptions (a chunk that raises fails
    the same way twice). A worker that *dies* mid-task is another matter: the scheduler reruns the
    task on another worker (up to ``distributed.scheduler.allowed-failures`` times), and the rerun
    resumes from the chunk's journal, so no row is written twice. Every worker must see the raw data
    and the store at the same paths or URLs as the driver (see ``docs/scale.md``).
    """

    def __init__(self, scheduler: str | None = None, n_workers: int = 1, window: int = 2) -> None:
        if n_workers < 1:
            raise ValueError(f"n_workers must be >= 1, got {n_workers}")
        self.scheduler = scheduler
        self.n_workers = n_workers
        self.window = max(1, window)
        self._num_workers: int | None = None
        self._client: Any = None
        self._cluster: Any = None

    @property
    def num_workers(self) -> int:
        """Worker threads of the cluster (LocalCluster: ``n_workers``; else counted on first connect)."""
        if self._num_workers is None:
            if self.scheduler is None:
                return self.n_workers
            self._connect()
        assert self._num_workers is not None
        return self._num_workers

    def _connect(self) -> Any:
        if self._client is not None:
            return self._client
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise ConfigError("--executor dask needs dask.distributed: pip install 'cgtp[dask]' "
                              "(or pip install distributed)") from exc
        if self.scheduler is None:
            import dask

            # the nannies copy the dask settings in force when they are made into their workers
            with dask.config.set(LOCAL_WORKER_CONFIG):
                self._cluster = LocalCluster(n_workers=self.n_workers, threads_per_worker=1, processes=True,
                                             host="127.0.0.1", scheduler_port=0, dashboard_address=None,
                                             silence_logs=logging.WARNING)
            self._client = Client(self._cluster)
        elif os.path.isfile(self.scheduler):
            self._client = Client(scheduler_file=self.scheduler)
        else:
            try:
                self._client = Client(self.scheduler, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"--scheduler {self.scheduler}: cannot reach the Dask scheduler ({exc})") from exc
        threads = sum(self._client.nthreads().values())
        self._num_workers = max(threads, 1) if self.scheduler is not None else self.n_workers
        logger.info("dask: %s, %d worker thread(s)", self._client.scheduler.address, threads)
        return self._client

    def close(self) -> None:
        """Disconnect (and stop the LocalCluster this executor started)."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        if not items:
            return
        from distributed import as_completed

        client = self._connect()
        run = uuid.uuid4().hex[:8]
        queue = list(enumerate(items))
        queue.reverse()

        def submit() -> Any:
            i, item = queue.pop()
            key = f"cgtp-chunk-{getattr(item, 'chunk', i):05d}-{run}"
            return client.submit(fn, item, key=key, pure=False, retries=0)

        in_flight = max(1, self.window * max(self.num_workers, 1))
        futures = as_completed([submit() for _ in range(min(in_flight, len(queue)))])
        try:
            for future in futures:
                result = future.result()  # re-raises the task's exception here
                future.release()
                if queue:
                    futures.add(submit())
                yield result
        finally:
            self.close()


def make_executor(num_workers: int, kind: str = "auto", scheduler: str | None = None) -> Executor:
    """The executor of ``--executor``: ``auto`` is serial for 1 worker and joblib otherwise.

    Raises:
        ConfigError: an unknown name, or ``scheduler`` without ``dask``.
    """
    if kind not in EXECUTORS:
        raise ConfigError(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}")
    if scheduler is not None and kind != "dask":
        raise ConfigError("--scheduler is for --executor dask")
    if kind == "dask":
        return DaskExecutor(scheduler, n_workers=max(num_workers, 1))
    if kind == "serial" or (kind == "auto" and num_workers <= 1):
        return SerialExecutor()
    return JoblibExecutor(num_workers)

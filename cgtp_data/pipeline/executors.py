"""Executors: how chunk tasks are run (serially, or in worker processes through joblib).

Every executor runs the same picklable, pure chunk function (:func:`cgtp_data.pipeline.chunks.run_chunk`)
over the same chunks, so the store's files and rows do not depend on which one ran them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Protocol, TypeVar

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


class JoblibExecutor:
    """Worker processes through joblib's loky backend; items are dispatched one at a time."""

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
        yield from parallel(delayed(fn)(item) for item in items)


def make_executor(num_workers: int) -> Executor:
    """Serial for 1 worker, joblib otherwise."""
    return SerialExecutor() if num_workers <= 1 else JoblibExecutor(num_workers)

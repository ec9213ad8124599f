"""Loader throughput: collated samples/s from a store into PairBatch tensors, in-process and with workers.

    python benchmarks/bench_loader.py [--shards STORE] [--samples 2000] [--batch-size 64] [--workers 0 1 2]
                                      [--epochs 3] [--no-slots] [--read-ahead {auto,on,off}] [--persistent]

Without --shards it builds a store of ``--samples`` synthetic samples at the paper's dims
(T_obs 20, T_fut 30, O 14, P 6, G 200) with the test store builder, in a temporary directory.
Lane-segment ids are not read (training does not need them). "workers 0" reads in the main
process (one core); per-core figures divide by max(1, workers).

For each setting it prints the best epoch of ``--epochs``:

- samples/s over the whole epoch (worker start-up included) and in steady state (from the first
  batch on, i.e. without the fork and first read of the workers);
- the main process's CPU time (user + system, all its threads, not the workers') per batch in
  steady state, and as a share of one core: what receiving batches costs the process that trains;
- the workers' CPU time per batch over the epoch (start-up included; not with --persistent), which
  compares with the main process's CPU per batch in-process: the cost of producing a batch.

``--no-slots`` sends batches the old way (one new shared-memory segment per batch) for comparison;
``--read-ahead on`` also gives the in-process reader a read-ahead thread (default: workers only);
``--persistent`` keeps one loader (and its workers) for all epochs, as ``cgtp-train`` does;
``--read-ahead-units N`` sets how many row groups the read-ahead decodes at once (default 2).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import cgtp_model.data as data_module  # noqa: E402
from cgtp_data.store.schema import StoreDims  # noqa: E402
from cgtp_model.data import StoreDataset, make_loader  # noqa: E402

PAPER_DIMS = StoreDims(t_obs=20, t_fut=30, num_others=14, num_lanes=6, goals_per_lane=200, goal_spacing_m=0.5)


@dataclass(frozen=True)
class Result:
    epoch_rate: float  # samples/s, whole epoch
    steady_rate: float  # samples/s after the first batch
    main_ms_per_batch: float  # main-process CPU per batch after the first batch
    main_core_share: float  # that CPU time / wall time
    worker_ms_per_batch: float  # CPU of the worker processes per batch, whole epoch (0 in-process)
    main_peak_mib: float  # peak resident memory of this process so far (VmHWM)
    worker_peak_mib: float  # largest peak resident memory of a worker process (0 in-process)


def _cpu_s(who: int = resource.RUSAGE_SELF) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


class WorkerMemory:
    """Peak resident memory of this process's child processes (the DataLoader workers), sampled every 0.1 s from
    their ``VmHWM`` (Linux ``/proc``; nothing elsewhere). Use as a context manager around the epochs."""

    def __init__(self) -> None:
        self.peak_kib: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _sample(self) -> None:
        me = os.getpid()
        try:
            children = Path(f"/proc/{me}/task/{me}/children").read_text().split()
        except OSError:
            return
        for pid in map(int, children):
            try:
                for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                    if line.startswith("VmHWM:"):
                        self.peak_kib[pid] = max(self.peak_kib.get(pid, 0), int(line.split()[1]))
            except OSError:
                continue  # it exited meanwhile

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self._sample()

    def __enter__(self) -> WorkerMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._sample()
        self._stop.set()
        self._thread.join()

    @property
    def max_mib(self) -> float:
        return max(self.peak_kib.values(), default=0) / 1024


def _own_peak_mib() -> float:
    """This process's peak resident memory so far (``VmHWM``; ``ru_maxrss`` where there is no ``/proc``)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure(store: Path, batch_size: int, workers: int, epochs: int, slots: bool,
            read_ahead: bool | None, persistent: bool) -> Result:
    ds = StoreDataset(store, batch_size=batch_size, shuffle=True, shuffle_buffer=1024, seed=0, lane_ids=False,
                      read_ahead=read_ahead)
    runs: list[Result] = []
    kept = make_loader(ds, num_workers=workers, shared_slots=slots, persistent_workers=workers > 0) \
        if persistent else None
    with WorkerMemory() as memory:
        for _ in range(epochs):
            runs.append(_epoch(ds, len(runs), batch_size, workers, slots, persistent, kept))
    # Rates: the best epoch (the machine is shared: the least disturbed one); main-process CPU: the median.
    return Result(max(r.epoch_rate for r in runs), max(r.steady_rate for r in runs),
                  statistics.median(r.main_ms_per_batch for r in runs),
                  statistics.median(r.main_core_share for r in runs),
                  statistics.median(r.worker_ms_per_batch for r in runs), _own_peak_mib(), memory.max_mib)


def _epoch(ds: StoreDataset, epoch: int, batch_size: int, workers: int, slots: bool, persistent: bool,
           kept: Any) -> Result:
    """One timed pass over ``ds``, through ``kept`` (persistent) or a new loader."""
    ds.set_epoch(epoch)
    loader = kept if kept is not None else make_loader(ds, num_workers=workers, shared_slots=slots)
    start, w0 = time.perf_counter(), _cpu_s(resource.RUSAGE_CHILDREN)
    it = iter(loader)
    first = next(it)
    n, batches = len(first), 0
    del first
    t1, c1 = time.perf_counter(), _cpu_s()
    for batch in it:
        n += len(batch)
        batches += 1
    end, c2 = time.perf_counter(), _cpu_s()
    del it
    if not persistent:
        del loader  # its workers exit and are reaped: their CPU time shows in RUSAGE_CHILDREN
    steady_n = n - batch_size
    result = Result(n / (end - start), steady_n / max(end - t1, 1e-9), 1000 * (c2 - c1) / max(batches, 1),
                    (c2 - c1) / max(end - t1, 1e-9),
                    1000 * (_cpu_s(resource.RUSAGE_CHILDREN) - w0) / (batches + 1), 0.0, 0.0)
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shards", type=Path, default=None)
    p.add_argument("--samples", type=int, default=2000)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--epochs", type=int, default=3, help="passes per setting; the best is reported")
    p.add_argument("--no-slots", action="store_true", help="one new shared-memory segment per batch (the old way)")
    p.add_argument("--read-ahead", choices=["auto", "on", "off"], default="auto",
                   help="background read of the next row group: auto = in workers only")
    p.add_argument("--persistent", action="store_true", help="one loader and its workers for all epochs")
    p.add_argument("--read-ahead-units", type=int, default=None,
                   help="row groups decoded ahead with read-ahead (default: cgtp_model.data.READ_AHEAD_UNITS)")
    args = p.parse_args()
    if args.read_ahead_units is not None:
        data_module.READ_AHEAD_UNITS = args.read_ahead_units  # workers are forked: they inherit it
    read_ahead = {"auto": None, "on": True, "off": False}[args.read_ahead]
    with tempfile.TemporaryDirectory() as tmp:
        store = args.shards
        if store is None:
            from tests.cgtp_model.store_builder import build_store

            t0 = time.perf_counter()
            store = build_store(Path(tmp) / "store", args.samples, PAPER_DIMS, rows_per_shard=1024,
                                rows_per_row_group=256)
            print(f"built {args.samples} samples in {time.perf_counter() - t0:.1f} s at {store}")
        for w in args.workers:
            r = measure(store, args.batch_size, w, args.epochs, not args.no_slots, read_ahead, args.persistent)
            print(f"workers={w}: {r.epoch_rate:,.0f} samples/s per epoch, {r.steady_rate:,.0f} in steady state "
                  f"({r.steady_rate / max(1, w):,.0f} per worker process); main process {r.main_ms_per_batch:.2f} ms "
                  f"CPU per batch, {100 * r.main_core_share:.0f}% of a core"
                  + (f"; workers {r.worker_ms_per_batch:.2f} ms CPU per batch" if w and not args.persistent else "")
                  + f"; peak memory: main process {r.main_peak_mib:.0f} MiB (so far)"
                  + (f", each worker at most {r.worker_peak_mib:.0f} MiB" if w else ""))


if __name__ == "__main__":
    main()

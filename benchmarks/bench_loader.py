"""Loader throughput: collated samples/s from a store into PairBatch tensors, for 1 and 2 workers.

    python benchmarks/bench_loader.py [--shards STORE] [--samples 2048] [--batch-size 64] [--workers 0 1 2]

Without --shards it builds a store of ``--samples`` synthetic samples at the paper's dims
(T_obs 20, T_fut 30, O 14, P 6, G 200) with the test store builder, in a temporary directory.
Lane-segment ids are not read (training does not need them). "workers 0" reads in the main
process (one core); per-core figures divide by max(1, workers).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cgtp_data.store.schema import StoreDims  # noqa: E402
from cgtp_model.data import StoreDataset, make_loader  # noqa: E402

PAPER_DIMS = StoreDims(t_obs=20, t_fut=30, num_others=14, num_lanes=6, goals_per_lane=200, goal_spacing_m=0.5)


def measure(store: Path, batch_size: int, workers: int, epochs: int) -> float:
    ds = StoreDataset(store, batch_size=batch_size, shuffle=True, shuffle_buffer=1024, seed=0, lane_ids=False)
    best = 0.0
    for epoch in range(epochs):
        ds.set_epoch(epoch)
        loader = make_loader(ds, num_workers=workers)
        n = 0
        start = time.perf_counter()
        for batch in loader:
            n += len(batch)
        best = max(best, n / (time.perf_counter() - start))
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shards", type=Path, default=None)
    p.add_argument("--samples", type=int, default=2048)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--epochs", type=int, default=2, help="passes per setting; the best is reported")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = args.shards
        if store is None:
            from tests.cgtp_model.store_builder import build_store

            t0 = time.perf_counter()
            store = build_store(Path(tmp) / "store", args.samples, PAPER_DIMS, rows_per_shard=1024,
                                rows_per_row_group=256)
            print(f"built {args.samples} samples in {time.perf_counter() - t0:.1f} s at {store}")
        for w in args.workers:
            rate = measure(store, args.batch_size, w, args.epochs)
            print(f"workers={w}: {rate:,.0f} samples/s ({rate / max(1, w):,.0f} per worker process)")


if __name__ == "__main__":
    main()

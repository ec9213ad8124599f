"""Training step throughput (samples/s) of CGTP and TNT on CPU (or CUDA), with the paper's dims.

    python benchmarks/bench_train.py [--shards STORE] [--model cgtp tnt] [--batch-size 64] [--steps 5]
                                      [--threads N] [--device cpu]

Times forward + losses + backward + Adam step on batches from the loader (the first step is a warm-up
and not timed). Without --shards it builds a small synthetic store at the paper's dims.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

from cgtp_data.store.schema import StoreDims  # noqa: E402
from cgtp_model.config import RunConfig  # noqa: E402
from cgtp_model.data import StoreDataset  # noqa: E402
from cgtp_model.losses import compute_losses  # noqa: E402
from cgtp_model.registry import build_model  # noqa: E402

PAPER_DIMS = StoreDims(t_obs=20, t_fut=30, num_others=14, num_lanes=6, goals_per_lane=200, goal_spacing_m=0.5)


def bench(store: Path, model_name: str, batch_size: int, steps: int, device: torch.device, amp: bool) -> float:
    cfg = RunConfig()
    ds = StoreDataset(store, batch_size=batch_size, shuffle=False)
    batches = []
    for b in ds:
        if len(b) == batch_size:
            batches.append(b.to(device))
        if len(batches) >= 2:
            break
    torch.manual_seed(0)
    model = build_model(model_name, ds.dims, cfg.model, cfg.loss).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr)
    timed = 0.0
    for i in range(steps + 1):
        batch = batches[i % len(batches)]
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
            out = model(batch)
        loss = compute_losses(out, batch, cfg.loss).total
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i > 0:
            timed += time.perf_counter() - t0
    return steps * batch_size / timed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shards", type=Path, default=None)
    p.add_argument("--model", nargs="+", default=["cgtp", "tnt"])
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast (CUDA, or CPU with avx512_bf16/AMX)")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    print(f"torch {torch.__version__}, device {device}"
          f"{' (' + torch.cuda.get_device_name(device) + ')' if device.type == 'cuda' else ''},"
          f" threads {torch.get_num_threads()}, batch {args.batch_size}")
    with tempfile.TemporaryDirectory() as tmp:
        store = args.shards
        if store is None:
            from tests.cgtp_model.store_builder import build_store

            store = build_store(Path(tmp) / "store", 2 * args.batch_size, PAPER_DIMS, rows_per_shard=1024,
                                rows_per_row_group=args.batch_size)
        for name in args.model:
            rate = bench(store, name, args.batch_size, args.steps, device, args.amp)
            print(f"{name}: {rate:.1f} training samples/s")


if __name__ == "__main__":
    main()

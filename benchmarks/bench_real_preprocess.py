"""Preprocessing throughput on the real dataset samples (Argoverse 1, Argoverse 2, Waymo), per core.

Two measurements per dataset, both with the real adapter, ``build_sample`` for both agents of the pair and
the Arrow conversion (plus, for the second, the shard writer and manifest):

1. **warm, in-process**: every real scene loaded and featurized ``--repeat`` times in one process after a
   warm-up; best-of-5 mean per scene. Maps are parsed per scene where the dataset ships them per scene
   (Argoverse 2, Waymo), so nothing is cached across scenes that a real run could not cache.
2. **many copies**: a raw dir of ``--copies`` symlinked copies of the real files, run through
   ``run_preprocess`` (the same code as ``cgtp-preprocess``) at ``-j 1``; scenes/s from its summary.
   Bytes per sample come from a store of one copy (identical copies would compress into each other).

Usage::

    python benchmarks/bench_real_preprocess.py                     # all three datasets
    python benchmarks/bench_real_preprocess.py --dataset argoverse2 --copies 250 --repeat 50

Argoverse 1 runs with ``--no-map`` (the real HD maps are not available here). Real samples come from
``CGTP_SHARED_DATA`` (default ``../shared/data``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from cgtp_data.config import default_config_path, load_preprocess_config
from cgtp_data.datasets.base import AdapterOptions, adapter_class
from cgtp_data.errors import CgtpError
from cgtp_data.features.sample import build_sample
from cgtp_data.pipeline import PreprocessRequest, run_preprocess
from cgtp_data.store.schema import sample_schema, samples_to_record_batch

ROOT = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("CGTP_SHARED_DATA", ROOT.parent / "shared" / "data"))
RAW = {
    "argoverse": SHARED / "argoverse1" / "forecasting_sample",
    "argoverse2": SHARED / "argoverse2",
    "waymo": SHARED / "waymo",
}
SPLIT = {"argoverse": "train", "argoverse2": "val", "waymo": "val"}


def _config(dataset: str):  # type: ignore[no-untyped-def]
    cfg = load_preprocess_config(default_config_path(dataset))
    # Every pair type: the real Waymo pairs are a vehicle with a pedestrian, which the shipped
    # [pairs] types = ["vehicle"] would leave out (filtered scenes are never featurized).
    cfg = replace(cfg, split=SPLIT[dataset], pairs=replace(cfg.pairs, types=()))
    if dataset == "argoverse":
        cfg = replace(cfg, features=replace(cfg.features, use_map=False))
    return cfg


def warm(dataset: str, repeat: int) -> tuple[float, int]:
    """Best-of-5 mean seconds per scene (load + both agents' features + Arrow batch), and scene count."""
    cfg = _config(dataset)
    f = cfg.features
    options = AdapterOptions(RAW[dataset], None, f.use_map, cfg.split, f.t_obs, f.t_fut, f.min_history_points)
    adapter = adapter_class(dataset)(options)
    sources = []
    for source in adapter.list_sources():
        try:
            build_sample(adapter.load_scene(source), f)
            sources.append(source)
        except CgtpError:
            continue  # e.g. the tf.Example record: not a scene
    schema = sample_schema(f.store_dims())
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(repeat):
            samples = [build_sample(adapter.load_scene(s), f) for s in sources]
            samples_to_record_batch(samples, schema)
        best = min(best, (time.perf_counter() - t) / (repeat * len(sources)))
    return best, len(sources)


def copies(dataset: str, num_copies: int, work: Path) -> tuple[float, int, float, float]:
    """(scenes/s, scenes, bytes/sample, scenes per CPU-second) of ``run_preprocess`` -j 1 over symlinked copies.

    The run is in this process (serial executor), so ``time.process_time`` over it is the CPU time of the
    whole pipeline run (listing, reading, features, writes, journals), a figure that the other jobs of a
    shared machine disturb less than the wall time.
    """
    raw = work / f"{dataset}-raw"
    src = RAW[dataset]
    for k in range(num_copies):
        dst = raw / f"copy{k:05d}"
        if dataset == "argoverse2":
            for scen in sorted(p for p in src.iterdir() if any(p.glob("scenario_*.parquet"))):
                (dst / scen.name).mkdir(parents=True, exist_ok=True)
                for f in scen.iterdir():
                    (dst / scen.name / f.name).symlink_to(f)
        else:
            dst.mkdir(parents=True, exist_ok=True)
            pattern = "*.csv" if dataset == "argoverse" else "*scenario*.tfrecord*"
            for f in sorted(src.glob(pattern)):
                (dst / f.name).symlink_to(f)
            if dataset == "argoverse":
                # Argoverse 1 scene ids are file stems and must be unique within a raw dir.
                for link in sorted(dst.glob("*.csv")):
                    link.rename(dst / f"{k:05d}{link.stem}.csv")
    out = work / f"{dataset}-store"
    shutil.rmtree(out, ignore_errors=True)
    cpu = time.process_time()
    summary = run_preprocess(PreprocessRequest(config=_config(dataset), raw_dir=raw, out=out, num_workers=1))
    cpu = time.process_time() - cpu
    return summary.scenes_per_s, summary.processed, summary.bytes_per_sample, summary.processed / cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", choices=sorted(RAW), action="append", help="default: all three")
    parser.add_argument("--repeat", type=int, default=20, help="warm passes over the real scenes (default 20)")
    parser.add_argument("--copies", type=int, default=100, help="symlinked copies for the pipeline run (default 100)")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="cgtp-real-bench-"))
    print(f"{'dataset':>11} {'scenes':>6} {'warm ms/scene':>13} {'warm scenes/s':>13} "
          f"{'pipeline scenes':>15} {'pipeline scenes/s':>17} {'scenes/CPU-s':>12} {'bytes/sample':>12}")
    try:
        for dataset in args.dataset or sorted(RAW):
            per_scene, n = warm(dataset, args.repeat)
            rate, processed, _, cpu_rate = copies(dataset, args.copies, work)
            # Identical copies compress into each other: bytes/sample comes from one copy only.
            _, _, bps, _ = copies(dataset, 1, work / "one")
            print(f"{dataset:>11} {n:6d} {per_scene * 1e3:13.2f} {1 / per_scene:13.0f} "
                  f"{processed:15d} {rate:17.0f} {cpu_rate:12.0f} {bps:12.0f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

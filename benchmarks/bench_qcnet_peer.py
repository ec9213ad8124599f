"""Peer row: QCNet's Argoverse 2 preprocessing against ours, on the same scenarios, one core each.

The four real Argoverse 2 scenarios (``CGTP_SHARED_DATA/argoverse2``) are copied (symlinked) to ``--copies``
times each into one raw folder that both read: ``<raw>/<id>-c<k>/scenario_<id>-c<k>.parquet`` (QCNet takes the
scenario file name from the folder name) and the map archive. Then, alternately, ``--rounds`` times:

* **ours**: ``run_preprocess`` (the code of ``cgtp-preprocess --dataset argoverse2 -j 1``,
  ``pipelines/argoverse2.toml``,
  every pair type) into a fresh store, in a subprocess of this interpreter;
* **QCNet**: ``ArgoverseV2Dataset.process()`` of QCNet (``datasets/argoverse_v2_dataset.py``: pandas, the av2 map API,
  torch tensors, one pickle per scenario) into a fresh folder, in a subprocess of ``--qcnet-python``.

Both subprocesses get ``OMP_NUM_THREADS=MKL_NUM_THREADS=1`` (and torch one thread): one core each. Each prints its
wall time and CPU time (``time.process_time``) over the processing itself (imports and the listing excluded for
both), and the output bytes per scenario.

QCNet is not part of this repository and is never installed into its environment: point ``--qcnet-src`` at a
checkout of https://github.com/ZikangZhou/QCNet and ``--qcnet-python`` at an interpreter that has its
dependencies (``av2``, ``torch_geometric``, ``torch``, ``pandas``), e.g. a throwaway ``python3.11 -m venv``.
QCNet's dataset constructor would try to download the whole split, so the driver builds the object without it
and calls ``process()`` only (the attributes ``process()`` reads are set as the constructor sets them).

Usage::

    python benchmarks/bench_qcnet_peer.py --qcnet-src /tmp/qcnet-src --qcnet-python /tmp/qcnet-venv/bin/python \\
        --copies 250 --rounds 2
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHARED = Path(os.environ.get("CGTP_SHARED_DATA", ROOT.parent / "shared" / "data"))

OURS = textwrap.dedent(
    """
    import dataclasses, json, sys, time
    from pathlib import Path
    from cgtp_data.config import default_config_path, load_preprocess_config
    from cgtp_data.pipeline import PreprocessRequest, run_preprocess
    raw, out = Path(sys.argv[1]), Path(sys.argv[2])
    cfg = load_preprocess_config(default_config_path("argoverse2"))
    cfg = dataclasses.replace(cfg, split="val", pairs=dataclasses.replace(cfg.pairs, types=()))
    wall, cpu = time.perf_counter(), time.process_time()
    summary = run_preprocess(PreprocessRequest(config=cfg, raw_dir=raw, out=out, num_workers=1))
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    print(json.dumps({"scenes": summary.processed, "outputs": summary.samples, "errors": summary.errors,
                      "wall_s": wall, "cpu_s": cpu, "bytes": summary.store_bytes}))
    """
)

QCNET = textwrap.dedent(
    """
    import json, os, sys, time
    sys.path.insert(0, sys.argv[3])
    import torch
    torch.set_num_threads(1)
    from datasets.argoverse_v2_dataset import ArgoverseV2Dataset
    raw, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    # What ArgoverseV2Dataset.__init__ sets for process(), without its download of the whole split.
    ds = ArgoverseV2Dataset.__new__(ArgoverseV2Dataset)
    ds.split = "val"
    ds._raw_dir, ds._processed_dir = raw, out
    ds._raw_file_names = sorted(n for n in os.listdir(raw) if os.path.isdir(os.path.join(raw, n)))
    ds.dim, ds.num_historical_steps, ds.num_future_steps = 3, 50, 60
    ds.num_steps = 110
    ds.predict_unseen_agents, ds.vector_repr = False, True
    ds._agent_types = ["vehicle", "pedestrian", "motorcyclist", "cyclist", "bus", "static", "background",
                       "construction", "riderless_bicycle", "unknown"]
    ds._agent_categories = ["TRACK_FRAGMENT", "UNSCORED_TRACK", "SCORED_TRACK", "FOCAL_TRACK"]
    ds._polygon_types = ["VEHICLE", "BIKE", "BUS", "PEDESTRIAN"]
    ds._polygon_is_intersections = [True, False, None]
    ds._point_types = ["DASH_SOLID_YELLOW", "DASH_SOLID_WHITE", "DASHED_WHITE", "DASHED_YELLOW",
                       "DOUBLE_SOLID_YELLOW", "DOUBLE_SOLID_WHITE", "DOUBLE_DASH_YELLOW", "DOUBLE_DASH_WHITE",
                       "SOLID_YELLOW", "SOLID_WHITE", "SOLID_DASH_WHITE", "SOLID_DASH_YELLOW", "SOLID_BLUE",
                       "NONE", "UNKNOWN", "CROSSWALK", "CENTERLINE"]
    ds._point_sides = ["LEFT", "RIGHT", "CENTER"]
    ds._polygon_to_polygon_types = ["NONE", "PRED", "SUCC", "LEFT", "RIGHT"]
    import tqdm, functools
    tqdm.tqdm = functools.partial(tqdm.tqdm, disable=True)
    import datasets.argoverse_v2_dataset as module
    module.tqdm = tqdm.tqdm
    wall, cpu = time.perf_counter(), time.process_time()
    ds.process()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    files = [os.path.join(out, f) for f in os.listdir(out)]
    print(json.dumps({"scenes": len(ds._raw_file_names), "outputs": len(files), "errors": 0, "wall_s": wall,
                      "cpu_s": cpu, "bytes": sum(os.path.getsize(f) for f in files)}))
    """
)


def make_raw(raw: Path, copies: int) -> int:
    """Symlinked copies of the real scenarios with a scenario parquet (the test-split one included)."""
    count = 0
    for scenario in sorted((SHARED / "argoverse2").iterdir()):
        parquets = sorted(scenario.glob("scenario_*.parquet"))
        maps = sorted(scenario.glob("log_map_archive_*.json"))
        if len(parquets) != 1 or len(maps) != 1:
            continue
        for k in range(copies):
            name = f"{scenario.name}-c{k:04d}"
            folder = raw / name
            folder.mkdir(parents=True)
            (folder / f"scenario_{name}.parquet").symlink_to(parquets[0])
            (folder / maps[0].name).symlink_to(maps[0])
            count += 1
    return count


def run(cmd: list[str], env: dict[str, str]) -> dict[str, float]:
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--qcnet-src", type=Path, required=True, help="a checkout of ZikangZhou/QCNet")
    parser.add_argument("--qcnet-python", type=Path, required=True, help="an interpreter with QCNet's dependencies")
    parser.add_argument("--copies", type=int, default=250, help="copies of each real scenario (default 250)")
    parser.add_argument("--rounds", type=int, default=2, help="alternating runs of each (default 2)")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="cgtp-qcnet-peer-"))
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(ROOT))
    try:
        raw = work / "raw"
        n = make_raw(raw, args.copies)
        print(f"{n} scenarios ({args.copies} copies of each real one) in {raw}", file=sys.stderr)
        rows = []
        for round_ in range(args.rounds):
            for who, cmd in (
                ("ours", [sys.executable, "-c", OURS, str(raw), str(work / f"ours{round_}")]),
                ("QCNet", [str(args.qcnet_python), "-c", QCNET, str(raw), str(work / f"qcnet{round_}"),
                           str(args.qcnet_src)]),
            ):
                res = run(cmd, env)
                rows.append((round_ + 1, who, res))
                shutil.rmtree(work / f"ours{round_}", ignore_errors=True)
                shutil.rmtree(work / f"qcnet{round_}", ignore_errors=True)
        # Our store compresses identical copies into each other: its bytes per sample come from one copy.
        one = work / "raw-one"
        make_raw(one, 1)
        ours_one = run([sys.executable, "-c", OURS, str(one), str(work / "ours-one")], env)
        print(f"{'round':>5} {'who':>6} {'scenes':>6} {'outputs':>7} {'scenes/s':>9} {'scenes/CPU-s':>12} "
              f"{'bytes/scene':>11}")
        for round_, who, res in rows:
            size = ours_one if who == "ours" else res
            print(f"{round_:5d} {who:>6} {int(res['scenes']):6d} {int(res['outputs']):7d} "
                  f"{res['scenes'] / res['wall_s']:9.1f} {res['scenes'] / res['cpu_s']:12.1f} "
                  f"{size['bytes'] / max(size['outputs'], 1):11.0f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Preprocessing throughput, speedup, peak RSS per worker and bytes per sample (SPEC section 8).

Generates a city-scale synthetic map (``MapSize.CITY``: 7,546 lane segments) and mixed interactive
scenes with the real generator (``cgtp-synth``), in the Argoverse 1 layout. Then it runs the real
pipeline (Argoverse 1 adapter, ``build_sample``, shard writer) at -j 1 and -j 2, each run in a fresh
process, for two scene counts
(RSS must stay flat in the number of scenes), and prints one table.

Usage::

    python benchmarks/bench_preprocess.py                      # 1000 and 3000 scenes, -j 1 and -j 2
    python benchmarks/bench_preprocess.py --sizes 500 --jobs 1 --profile   # + pyinstrument of -j 1

Targets: >= 300 scenes/s per core, >= 1.8x from -j 1 to -j 2, < 1 GiB RSS per worker, <= 40 KB/sample.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cgtp_data.datasets.synthetic.sidecar import DATA_DIR, MAP_DIR


def generate(out: Path, num_scenes: int, seed: int = 0) -> tuple[Path, Path, int]:
    """``cgtp-synth`` on the city map (> 5,000 lane segments): mixed interactive scenes in the Argoverse 1
    layout under ``out``; returns (data dir, map dir, lane count)."""
    from cgtp_data.synth import generate as synth_generate
    from cgtp_data.synth.config import KindChoice, SynthConfig
    from cgtp_data.synth.road_network import MapSize, cached_map

    synth_generate(
        SynthConfig(out_dir=out, num_scenes=num_scenes, seed=seed, kind=KindChoice.MIXED, jobs=2, map_size=MapSize.CITY)
    )
    return out / DATA_DIR, out / MAP_DIR, len(cached_map(MapSize.CITY).graph)


def run_one(data: Path, maps: Path, out: Path, jobs: int) -> dict[str, float]:
    """One preprocessing run in this process; returns the figures."""
    from cgtp_data.config import default_config_path, load_preprocess_config
    from cgtp_data.pipeline import PreprocessRequest, run_preprocess

    cfg = load_preprocess_config(default_config_path("argoverse"))
    summary = run_preprocess(PreprocessRequest(config=cfg, raw_dir=data, map_dir=maps, out=out, num_workers=jobs))
    return {
        "scenes": summary.processed,
        "samples": summary.samples,
        "errors": summary.errors,
        "elapsed_s": summary.elapsed_s,
        "scenes_per_s": summary.scenes_per_s,
        "peak_rss_mib": summary.peak_rss_bytes / (1 << 20),
        "bytes_per_sample": summary.bytes_per_sample,
        "failures": summary.failures,  # type: ignore[dict-item]
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 3000], help="scene counts; default 1000 3000")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2], help="worker counts; default 1 2")
    parser.add_argument("--workdir", type=Path, default=None, help="keep generated data here (default: a temp dir)")
    parser.add_argument("--profile", action="store_true", help="also profile a -j 1 run with pyinstrument")
    parser.add_argument("--_one", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._one:
        data, maps, out, jobs = args._one
        print(json.dumps(run_one(Path(data), Path(maps), Path(out), int(jobs))))
        return 0
    work = args.workdir or Path(tempfile.mkdtemp(prefix="cgtp-bench-"))
    rows = []
    for size in args.sizes:
        t = time.perf_counter()
        data, maps, lanes = generate(work / f"raw{size}", size)
        print(f"generated {size} scenes on a {lanes}-lane-segment map in {time.perf_counter() - t:.1f} s",
              file=sys.stderr)
        for jobs in args.jobs:
            out = work / f"store{size}-j{jobs}"
            shutil.rmtree(out, ignore_errors=True)
            cmd = [sys.executable, __file__, "--_one", str(data), str(maps), str(out), str(jobs)]
            res = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
            rows.append((size, jobs, res))
        if args.profile:
            from pyinstrument import Profiler

            out = work / f"store{size}-profile"
            shutil.rmtree(out, ignore_errors=True)
            profiler = Profiler()
            profiler.start()
            run_one(data, maps, out, 1)
            profiler.stop()
            print(profiler.output_text(unicode=False, color=False, show_all=False), file=sys.stderr)
    base = {size: res["scenes_per_s"] for size, jobs, res in rows if jobs == 1}
    print(f"{'scenes':>7} {'-j':>3} {'scenes/s':>9} {'per core':>9} {'speedup':>8} {'peak RSS/worker':>16} "
          f"{'bytes/sample':>13} {'errors':>7}")
    for size, jobs, res in rows:
        speedup = res["scenes_per_s"] / base[size] if size in base else float("nan")
        print(f"{size:7d} {jobs:3d} {res['scenes_per_s']:9.1f} {res['scenes_per_s'] / jobs:9.1f} {speedup:7.2f}x "
              f"{res['peak_rss_mib']:12.0f} MiB {res['bytes_per_sample']:13.0f} {int(res['errors']):7d}")
    if args.workdir is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

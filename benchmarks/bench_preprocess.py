"""Preprocessing throughput, speedup, peak RSS per worker and bytes per sample (SPEC section 8).

Generates a city-scale synthetic map (``MapSize.CITY``: 7,546 lane segments) and mixed interactive
scenes with the real generator (``cgtp-synth``), in the Argoverse 1 layout. Then it runs the real
pipeline (Argoverse 1 adapter, ``build_sample``, shard writer) at -j 1 and -j 2, each run in a fresh
process, for two scene counts
(RSS must stay flat in the number of scenes), and prints one table.

Usage::

    python benchmarks/bench_preprocess.py                      # 1000 and 3000 scenes, -j 1 and -j 2
    python benchmarks/bench_preprocess.py --sizes 500 --jobs 1 --profile   # + pyinstrument of -j 1
    python benchmarks/bench_preprocess.py --sizes 3000 --rounds 3 --map-cache both --workdir W
        # -j 1 then -j 2, three times, with the parsed-map cache warm and then off (W keeps the scenes)

The parsed-map cache (``cgtp_data.maps.cache``) lives in ``<workdir>/map-cache`` here: ``warm`` parses
the map into it once before the timed runs (every worker then loads it), ``off`` sets
``CGTP_MAP_CACHE=0`` (every worker parses the XML, as before the cache).

Targets: >= 300 scenes/s per core, >= 1.8x from -j 1 to -j 2, < 1 GiB RSS per worker, <= 40 KB/sample.
"""

from __future__ import annotations

import argparse
import json
import os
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


def map_costs(maps: Path, cache_dir: Path) -> tuple[float, float]:
    """(seconds to parse the city map, seconds to load it from a warm cache), CPU time, best of 3."""
    from cgtp_data.datasets.argoverse.map_xml import load_vector_map, read_vector_map

    (path,) = sorted(maps.glob("*.xml"))
    load_vector_map(path, cache_dir)
    parse = load = float("inf")
    for _ in range(3):
        t = time.process_time()
        read_vector_map(path)
        parse = min(parse, time.process_time() - t)
        t = time.process_time()
        load_vector_map(path, cache_dir)
        load = min(load, time.process_time() - t)
    return parse, load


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
    parser.add_argument("--rounds", type=int, default=1, help="repeat the --jobs list this many times (paired)")
    parser.add_argument("--map-cache", choices=["warm", "off", "both"], default="warm",
                        help="parsed-map cache: warm (default), off, or both in turn")
    parser.add_argument("--_one", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._one:
        data, maps, out, jobs = args._one
        print(json.dumps(run_one(Path(data), Path(maps), Path(out), int(jobs))))
        return 0
    work = args.workdir or Path(tempfile.mkdtemp(prefix="cgtp-bench-"))
    cache_dir = work / "map-cache"
    modes = ["warm", "off"] if args.map_cache == "both" else [args.map_cache]
    rows = []
    for size in args.sizes:
        t = time.perf_counter()
        raw = work / f"raw{size}"
        if (raw / DATA_DIR).is_dir() and len(list((raw / DATA_DIR).glob("*.csv"))) == size:
            data, maps = raw / DATA_DIR, raw / MAP_DIR
            print(f"reusing {size} generated scenes in {raw}", file=sys.stderr)
        else:
            data, maps, lanes = generate(raw, size)
            print(f"generated {size} scenes on a {lanes}-lane-segment map in {time.perf_counter() - t:.1f} s",
                  file=sys.stderr)
        parse_s, load_s = map_costs(maps, cache_dir)
        print(f"city map: parse {parse_s:.3f} s, load from the cache {load_s:.3f} s (CPU, best of 3)", file=sys.stderr)
        for mode in modes:
            env = dict(os.environ, CGTP_MAP_CACHE=str(cache_dir) if mode == "warm" else "0")
            for round_ in range(args.rounds):
                for jobs in args.jobs:
                    out = work / f"store{size}-j{jobs}"
                    shutil.rmtree(out, ignore_errors=True)
                    cmd = [sys.executable, __file__, "--_one", str(data), str(maps), str(out), str(jobs)]
                    done = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
                    res = json.loads(done.stdout.splitlines()[-1])
                    rows.append((size, mode, round_ + 1, jobs, res))
        if args.profile:
            from pyinstrument import Profiler

            out = work / f"store{size}-profile"
            shutil.rmtree(out, ignore_errors=True)
            profiler = Profiler()
            profiler.start()
            run_one(data, maps, out, 1)
            profiler.stop()
            print(profiler.output_text(unicode=False, color=False, show_all=False), file=sys.stderr)
    base = {(size, mode, r): res["scenes_per_s"] for size, mode, r, jobs, res in rows if jobs == 1}
    print(f"{'scenes':>7} {'cache':>5} {'round':>5} {'-j':>3} {'scenes/s':>9} {'per core':>9} {'speedup':>8} "
          f"{'peak RSS/worker':>16} {'bytes/sample':>13} {'errors':>7}")
    for size, mode, r, jobs, res in rows:
        speedup = res["scenes_per_s"] / base[(size, mode, r)] if (size, mode, r) in base else float("nan")
        rate = res["scenes_per_s"]
        print(f"{size:7d} {mode:>5} {r:5d} {jobs:3d} {rate:9.1f} {rate / jobs:9.1f} {speedup:7.2f}x "
              f"{res['peak_rss_mib']:12.0f} MiB {res['bytes_per_sample']:13.0f} {int(res['errors']):7d}")
    if args.workdir is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Preprocessing throughput, speedup, peak RSS per worker and bytes per sample (SPEC section 8).

Generates a city-scale synthetic map (``cgtp_data.synth.road_network``, ``MapSize.CITY``: more than
5,000 lane segments), written as an Argoverse 1 vector map, and Argoverse 1 sequence CSVs of
vehicles driving along its lanes (AGENT, AV on a neighbouring lane or behind, 20-35 other tracks
with dropped detections and late starts). Then it runs the real pipeline (Argoverse 1 adapter,
``build_sample``, shard writer) at -j 1 and -j 2, each run in a fresh process, for two scene counts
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

import numpy as np

CITY = "PIT"
MAP_NAME = "pruned_argoverse_PIT_10314_vector_map.xml"
T_STEPS = 50
DT_S = 0.1


def _route(graph, lane_id: int, rng: np.random.Generator, min_len_m: float) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Centerline points of a successor walk from ``lane_id`` at least ``min_len_m`` long."""
    pts = [graph.lane(lane_id).centerline]
    length = graph.lane(lane_id).length_m
    current = lane_id
    for _ in range(50):
        if length >= min_len_m:
            break
        succ = graph.successors(current)
        if not succ:
            break
        current = int(rng.choice(succ))
        pts.append(graph.lane(current).centerline[1:])
        length += graph.lane(current).length_m
    return np.concatenate(pts)


def _along(route: np.ndarray, s: np.ndarray) -> np.ndarray:
    d = np.sqrt((np.diff(route, axis=0) ** 2).sum(axis=1))
    arc = np.concatenate([[0.0], np.cumsum(d)])
    s = np.clip(s, 0.0, arc[-1])
    return np.stack([np.interp(s, arc, route[:, 0]), np.interp(s, arc, route[:, 1])], axis=1)


def generate(out: Path, num_scenes: int, seed: int = 0) -> tuple[Path, Path, int]:
    """Write the city map and ``num_scenes`` CSVs under ``out``; returns (data dir, map dir, lane count)."""
    from cgtp_data.synth.map_writer import write_map_xml
    from cgtp_data.synth.road_network import MapSize, cached_map

    smap = cached_map(MapSize.CITY)
    graph = smap.graph
    data, maps = out / "data", out / "map"
    data.mkdir(parents=True, exist_ok=True)
    maps.mkdir(parents=True, exist_ok=True)
    write_map_xml(graph, maps / MAP_NAME)
    rng = np.random.default_rng(seed)
    lane_ids = np.asarray(graph.lane_ids)
    t = np.arange(T_STEPS) * DT_S
    t0 = 315969629.0
    for k in range(num_scenes):
        start = int(rng.choice(lane_ids))
        centre = graph.lane(start).centerline[0]
        tracks = []
        speed = rng.uniform(4.0, 15.0)
        route = _route(graph, start, rng, 40.0 + speed * 5.0)
        tracks.append(("AGENT", _along(route, speed * t), np.ones(T_STEPS, bool)))
        neighbour = graph.lane(start).right_neighbor or graph.lane(start).left_neighbor
        if neighbour is not None and neighbour in graph:
            av_route, av_s0 = _route(graph, neighbour, rng, 120.0), 0.0
        else:
            av_route, av_s0 = route, -8.0
        av_speed = speed * rng.uniform(0.8, 1.2)
        tracks.append(("AV", _along(av_route, av_s0 + 10.0 + av_speed * t), np.ones(T_STEPS, bool)))
        near = [c.lane_id for c in graph.lanes_near(centre, 60.0)] or [start]
        for _ in range(int(rng.integers(20, 36))):
            lane = int(rng.choice(near))
            v = rng.uniform(0.0, 15.0)
            xy = _along(_route(graph, lane, rng, 120.0), rng.uniform(0, 20) + v * t)
            valid = rng.random(T_STEPS) > 0.1
            first = int(rng.integers(0, 30)) if rng.random() < 0.3 else 0
            valid[:first] = False
            tracks.append(("OTHERS", xy, valid))
        lines = ["TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"]
        for step in range(T_STEPS):
            for j, (kind, xy, valid) in enumerate(tracks):
                if valid[step]:
                    x, y = xy[step] + rng.normal(0.0, 0.03, 2)
                    track_id = f"00000000-0000-0000-0000-{j:012d}"
                    lines.append(f"{t0 + step * DT_S:.6f},{track_id},{kind},{x:.4f},{y:.4f},{CITY}")
        (data / f"{k:07d}.csv").write_text("\n".join(lines) + "\n")
    return data, maps, len(graph)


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

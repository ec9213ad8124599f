"""The lane graph's two spatial indexes on real maps: the grid of 25 m cells and the scan of segment boxes.

For every map (the 4 real Argoverse 2 scenario maps, the 2 real Waymo records' maps, the built-in synthetic
sample's map) it times, in CPU microseconds (best of 5 means):

- **build**: ``LaneGraph._build_index`` (segments, arc lengths and the index), as a graph build pays it;
- **query r**: ``lanes_near_arrays`` at the current positions of up to 6 tracks of the scene, radius r.

Both indexes return the same lanes (``tests/cgtp_data/maps/test_lane_index.py``); the shipped choice is the
scan up to ``SCAN_MAX_SEGMENTS`` segments. Usage::

    python benchmarks/bench_lane_index.py
    cgtp-synth --out CITY --scenes 5 --map-size city && python benchmarks/bench_lane_index.py --synthetic CITY

``--synthetic DIR`` also measures the map of a ``cgtp-synth`` folder (e.g. the 7,546-lane city map).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_real_preprocess as real  # noqa: E402

import cgtp_data.maps.lane_graph as lane_graph  # noqa: E402
from cgtp_data.config import default_config_path, load_preprocess_config  # noqa: E402
from cgtp_data.datasets.base import AdapterOptions, adapter_class  # noqa: E402
from cgtp_data.errors import CgtpError  # noqa: E402
from cgtp_data.sample_data import builtin_sample_dir  # noqa: E402


def _maps(extra: list[Path]) -> dict[str, tuple[lane_graph.LaneGraph, list[np.ndarray]]]:
    """name -> (graph, query points): one scene per real map, one of the built-in sample and of each ``extra``."""
    jobs = [(d, real.RAW[d], None, real._config(d)) for d in ("argoverse2", "waymo")]
    av1 = load_preprocess_config(default_config_path("argoverse"))
    for folder in [builtin_sample_dir(), *extra]:
        jobs.append(("synthetic", folder / "data", folder / "map", av1))
    out = {}
    for name, raw, map_dir, cfg in jobs:
        f = cfg.features
        dataset = "argoverse" if name == "synthetic" else name
        adapter = adapter_class(dataset)(AdapterOptions(raw, map_dir, True, cfg.split, f.t_obs, f.t_fut,
                                                        f.min_history_points))
        for source in adapter.list_sources()[: 1 if name == "synthetic" else 4]:
            try:
                scene = adapter.load_scene(source)
            except CgtpError:
                continue
            if scene.lane_graph is None:
                continue
            points = [t.xy[f.t_obs - 1] for t in scene.tracks if t.valid[f.t_obs - 1]][:6]
            out[f"{name}:{raw.parent.name[:12] if name == 'synthetic' else source.relative[:12]}"] = (
                scene.lane_graph, points)
    return out


def _us(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(5):
        start = time.process_time()
        for _ in range(repeat):
            fn()
        best = min(best, (time.process_time() - start) / repeat)
    return best * 1e6


def _row(name: str, graph: lane_graph.LaneGraph, points: list[np.ndarray], index: str, shipped: int) -> str:
    pts, counts = graph._points, np.asarray(graph._point_count_arr)
    segments = int(counts.sum() - len(counts))
    build = _us(lambda: graph._build_index(pts, counts), 20 if segments > 50_000 else 100)
    q10 = _us(lambda: [graph.lanes_near_arrays(p, 10.0) for p in points], 100) / len(points)
    q30 = _us(lambda: [graph.lanes_near_arrays(p, 30.0) for p in points], 100) / len(points)
    chosen = " (shipped)" if (segments <= shipped) == (index == "scan") else ""
    return f"| {name} | {len(graph)} | {segments:,} | {index}{chosen} | {build:,.0f} | {q10:.0f} | {q30:.0f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic", type=Path, action="append", default=[], help="a cgtp-synth output folder")
    args = parser.parse_args()
    shipped = lane_graph.SCAN_MAX_SEGMENTS
    print("| map | lanes | segments | index | build µs | query 10 m µs | query 30 m µs |")
    print("|---|---:|---:|---|---:|---:|---:|")
    try:
        for name, (graph, points) in _maps(args.synthetic).items():
            for index, limit in (("grid", 0), ("scan", 10**9)):
                lane_graph.SCAN_MAX_SEGMENTS = limit
                print(_row(name, graph, points, index, shipped))
    finally:
        lane_graph.SCAN_MAX_SEGMENTS = shipped


if __name__ == "__main__":
    main()

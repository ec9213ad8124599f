"""Time the Argoverse 2 adapter on the real scenarios: in-process, warm, repeated.

Reports, per scenario, the median and best time of ``load_scene`` (parquet + tracks + map), of
``load_scene`` without the map, of the map archive alone with each JSON backend installed
(msgspec, orjson, json), and of ``LaneGraph`` construction alone. One process, one thread: the
figures are per core.

    python benchmarks/bench_av2_reader.py [--raw-dir ../shared/data/argoverse2] [--repeats 200]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from pathlib import Path

from cgtp_data.datasets.argoverse2.adapter import Argoverse2Adapter
from cgtp_data.datasets.argoverse2.map_json import available_backends, read_map_json
from cgtp_data.datasets.base import AdapterOptions
from cgtp_data.maps.lane_graph import LaneGraph

REPO_ROOT = Path(__file__).resolve().parent.parent


def _default_raw_dir() -> Path:
    shared = Path(os.environ.get("CGTP_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
    return shared / "argoverse2"


def _time_ms(fn: Callable[[], object], repeats: int, warmup: int = 5) -> tuple[float, float]:
    """(median, best) wall time of one call, milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), min(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--raw-dir", type=Path, default=_default_raw_dir(), help="Argoverse 2 scenario folders")
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per measurement (default 200)")
    args = parser.parse_args(argv)

    options = AdapterOptions(raw_dir=args.raw_dir, map_dir=None, use_map=True, split="val", t_obs=50, t_fut=60)
    adapter = Argoverse2Adapter(options)
    no_map = Argoverse2Adapter(replace(options, use_map=False))
    sources = adapter.list_sources()
    if not sources:
        parser.error(f"no scenario_*.parquet under {args.raw_dir}")
    backends = available_backends()
    print(f"{len(sources)} scenarios under {args.raw_dir}; JSON backends here: {', '.join(backends)}")
    print(f"{args.repeats} timed calls each, after 5 warm-up calls; median / best in ms")
    header = ["scenario", "tracks", "lanes", "load_scene", "no map"]
    header += [f"map {b}" for b in backends] + ["LaneGraph"]
    print(" | ".join(header))
    totals: dict[str, list[float]] = {h: [] for h in header[3:]}
    for source in sources:
        scene = adapter.load_scene(source)
        graph = scene.lane_graph
        if graph is None:
            raise RuntimeError(f"{source.relative}: loaded without a map")
        map_file = next(source.path.parent.glob("log_map_archive_*.json"))
        lanes = graph.lanes()
        cells = {
            "load_scene": _time_ms(partial(adapter.load_scene, source), args.repeats),
            "no map": _time_ms(partial(no_map.load_scene, source), args.repeats),
        }
        for b in backends:
            cells[f"map {b}"] = _time_ms(partial(read_map_json, map_file, backend=b), args.repeats)
        cells["LaneGraph"] = _time_ms(partial(LaneGraph, lanes), args.repeats)
        row = [scene.scene_id[:8], str(len(scene.tracks)), str(len(graph))]
        row += [f"{med:.3f} / {best:.3f}" for med, best in cells.values()]
        print(" | ".join(row))
        for key, (med, _) in cells.items():
            totals[key].append(med)
    means = {k: statistics.fmean(v) for k, v in totals.items()}
    print("mean of medians: " + ", ".join(f"{k} {v:.3f} ms" for k, v in means.items()))
    print(f"load_scene: {1e3 / means['load_scene']:.0f} scenes/s on one core (reader only, no features/writing)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

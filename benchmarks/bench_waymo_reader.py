"""Time the Waymo reader on the real sample TFRecords: indexing, CRC'd reads, parsing, ``load_scene``.

Single process, warm (each stage run once before timing), repeated in-process::

    python benchmarks/bench_waymo_reader.py [--raw-dir ../shared/data/waymo] [--repeat 50]

Prints one line per stage and file: median and best milliseconds per call, and scenes/s/core
for ``load_scene``. Results are recorded in ``docs/waymo.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from cgtp_data.datasets.base import AdapterOptions
from cgtp_data.datasets.waymo import proto
from cgtp_data.datasets.waymo.adapter import WaymoAdapter, build_lane_graph
from cgtp_data.datasets.waymo.states import state_array_lite
from cgtp_data.datasets.waymo.tfrecord import CRC32C_BACKEND, index_records, read_record
from cgtp_data.errors import CgtpError

DEFAULT_RAW_DIR = Path(os.environ.get("CGTP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def _time(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(median, best) seconds per call after one warm-up call."""
    fn()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--raw-dir", type=Path, default=DEFAULT_RAW_DIR / "waymo", help="folder of TFRecords")
    parser.add_argument("--repeat", type=int, default=50, help="timed calls per stage (default 50)")
    args = parser.parse_args()

    options = AdapterOptions(raw_dir=args.raw_dir, map_dir=None, use_map=True, split="val", t_obs=11, t_fut=80)
    adapter = WaymoAdapter(options)
    print(f"python {platform.python_version()}, crc32c backend: {CRC32C_BACKEND}, repeat {args.repeat}")
    print(f"{'stage':<22}{'file':<36}{'median ms':>10}{'best ms':>10}{'per s':>9}")

    def row(stage: str, name: str, median_s: float, best_s: float) -> None:
        print(f"{stage:<22}{name:<36}{median_s * 1e3:>10.2f}{best_s * 1e3:>10.2f}{1.0 / median_s:>9.1f}")

    sources = adapter.list_sources()
    median_s, best_s = _time(adapter.list_sources, args.repeat)
    row("list_sources", f"({len(sources)} sources)", median_s, best_s)
    load_totals = []
    for source in sources:
        path = source.path
        row("index_records", source.relative, *_time(lambda p=path: index_records(p), args.repeat))
        row("read_record (CRCs)", source.relative, *_time(lambda s=source: read_record(s.path, s.offset), args.repeat))
        data = read_record(source.path, source.offset)
        try:
            adapter.load_scene(source)
        except CgtpError as exc:
            print(f"{'load_scene':<22}{source.relative:<36}  fails as expected: {type(exc).__name__}")
            continue
        scenario = proto.ScenarioLite.FromString(data)
        row("parse ScenarioLite", source.relative, *_time(lambda d=data: proto.ScenarioLite.FromString(d), args.repeat))
        row("parse Scenario (full)", source.relative, *_time(lambda d=data: proto.Scenario.FromString(d), args.repeat))
        row("states (byte scan)", source.relative,
            *_time(lambda d=data, s=scenario: state_array_lite(d, s.tracks, len(s.timestamps_seconds)), args.repeat))
        current = int(scenario.current_time_index)
        row(
            "build_lane_graph",
            source.relative,
            *_time(lambda s=scenario, c=current, d=data: build_lane_graph(s, c, "", d), args.repeat),
        )
        median_s, best_s = _time(lambda s=source: adapter.load_scene(s), args.repeat)
        row("load_scene (total)", source.relative, median_s, best_s)
        load_totals.append(median_s)
    if load_totals:
        mean_s = sum(load_totals) / len(load_totals)
        print(
            f"load_scene mean over {len(load_totals)} scenario files: {mean_s * 1e3:.1f} ms"
            f" = {1 / mean_s:.1f} scenes/s/core"
        )


if __name__ == "__main__":
    main()

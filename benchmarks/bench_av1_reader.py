"""Micro-benchmark of the Argoverse 1 readers: sequence CSV parsing and vector-map XML parsing.

Usage::

    python benchmarks/bench_av1_reader.py [--csv-dir DIR] [--lanes 5000] [--repeats 5]

* CSV: every ``*.csv`` of ``--csv-dir`` (default: the 69 real sequences in
  ``$CGTP_SHARED_DATA/argoverse1/forecasting_sample``), read ``--repeats`` times; prints the mean
  and best per-file cost of :func:`read_sequence_csv` (CPU time of this process, which a busy
  shared machine disturbs less than wall time), and of the bare ``pyarrow.csv.read_csv`` call inside it.
* Map: writes a city-scale synthetic vector map of ``--lanes`` lane segments (a grid of
  two-way roads, 10 nodes per lane, every tag present) into a temporary folder and times
  :func:`parse_vector_map` on it.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv

from cgtp_data.datasets.argoverse import csv_reader
from cgtp_data.datasets.argoverse.map_xml import parse_vector_map

REPO_ROOT = Path(__file__).resolve().parent.parent


def write_big_map(path: Path, num_lanes: int, nodes_per_lane: int = 10) -> int:
    """Write a synthetic Argoverse 1 vector map of ``num_lanes`` lanes; returns the file size in bytes."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<ArgoverseVectorMap>"]
    ways = []
    node_id = 0
    per_row = 100
    for lane in range(num_lanes):
        row, col = divmod(lane, per_row)
        x0, y0 = col * 30.0, row * 7.0
        refs = []
        for k in range(nodes_per_lane):
            lines.append(f'<node id="{node_id}" x="{x0 + k * 3.0:.6f}" y="{y0 + 0.01 * k:.6f}" height="0.0"/>')
            refs.append(node_id)
            node_id += 1
        lane_id = 1_000_000 + lane
        way = [f'<way lane_id="{lane_id}">']
        way.append('<tag k="has_traffic_control" v="False"/>')
        way.append(f'<tag k="turn_direction" v="{("NONE", "LEFT", "RIGHT")[lane % 3]}"/>')
        way.append(f'<tag k="is_intersection" v="{lane % 7 == 0}"/>')
        way.append(f'<tag k="l_neighbor_id" v="{lane_id - per_row if row else "None"}"/>')
        way.append('<tag k="r_neighbor_id" v="None"/>')
        way.extend(f'<nd ref="{r}"/>' for r in refs)
        if col:
            way.append(f'<tag k="predecessor" v="{lane_id - 1}"/>')
        if col < per_row - 1:
            way.append(f'<tag k="successor" v="{lane_id + 1}"/>')
        way.append("</way>")
        ways.append("\n".join(way))
    text = "\n".join(lines + ways + ["</ArgoverseVectorMap>", ""])
    path.write_text(text)
    return len(text)


def bench_csv(csv_dir: Path, repeats: int) -> None:
    files = sorted(csv_dir.rglob("*.csv"))
    if not files:
        print(f"no CSV files under {csv_dir}; skipping the CSV benchmark")
        return
    blobs = [(f, f.read_bytes()) for f in files]
    rows = sum(b.count(b"\n") - 1 for _, b in blobs)

    def run(fn: object) -> list[float]:
        per_file = []
        for _ in range(repeats):
            t0 = time.process_time()
            for path, data in blobs:
                fn(data, path)  # type: ignore[operator]
            per_file.append((time.process_time() - t0) / len(blobs))
        return per_file

    def bare(data: bytes, path: Path) -> None:
        pacsv.read_csv(
            pa.py_buffer(data),
            read_options=csv_reader._READ_OPTIONS,
            parse_options=csv_reader._PARSE_OPTIONS,
            convert_options=csv_reader._CONVERT_OPTIONS,
        )

    def full_read(data: bytes, path: Path) -> None:
        csv_reader.read_sequence_csv(path)

    run(csv_reader.parse_sequence_csv)  # warm-up (imports, allocator)
    print(f"CSV: {len(files)} files, {rows / len(files):.0f} rows/file on average, {repeats} repeats (CPU time)")
    for name, fn in [
        ("read_sequence_csv (file read + parse)", full_read),
        ("parse_sequence_csv (bytes in memory)", csv_reader.parse_sequence_csv),
        ("bare pyarrow.csv.read_csv", bare),
    ]:
        t = run(fn)
        print(f"  {name:40s} mean {1e6 * sum(t) / len(t):7.0f} us/file   best {1e6 * min(t):7.0f} us/file")


def bench_map(num_lanes: int, repeats: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pruned_argoverse_SYN_10001_vector_map.xml"
        size = write_big_map(path, num_lanes)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            graph = parse_vector_map(path)
            times.append(time.perf_counter() - t0)
        print(
            f"map: {len(graph)} lanes, {size / 1e6:.1f} MB: parse_vector_map mean {sum(times) / len(times):.3f} s,"
            f" best {min(times):.3f} s (wall)"
        )


def main() -> None:
    shared = Path(os.environ.get("CGTP_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--csv-dir",
        type=Path,
        default=shared / "argoverse1" / "forecasting_sample",
        help="folder of sequence CSVs (default: %(default)s)",
    )
    parser.add_argument("--lanes", type=int, default=5000, help="lane segments in the map (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions (default: %(default)s)")
    args = parser.parse_args()
    bench_csv(args.csv_dir, args.repeats)
    bench_map(args.lanes, args.repeats)


if __name__ == "__main__":
    main()

"""Throughput of ``cgtp-synth``: scenes per second per core, writing included, and peak memory.

Usage: python benchmarks/bench_synth.py [--scenes N] [-j N] [--map-size small|city] [--kind mixed]

Runs ``cgtp_data.synth.generate`` into a temporary folder (map, CSVs and sidecar all written) and
reports wall-clock throughput divided by the number of workers, plus the peak resident set size
of this process and of its worker processes.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

from cgtp_data.synth.config import KindChoice, SynthConfig
from cgtp_data.synth.generator import generate
from cgtp_data.synth.road_network import MapSize


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=2000)
    p.add_argument("-j", "--jobs", type=int, default=1)
    p.add_argument("--map-size", choices=[m.value for m in MapSize], default="small")
    p.add_argument("--kind", choices=[k.value for k in KindChoice], default="mixed")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SynthConfig(out_dir=Path(tmp) / "out", num_scenes=args.scenes, seed=args.seed,
                          kind=KindChoice(args.kind), jobs=args.jobs, map_size=MapSize(args.map_size))
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        summary = generate(cfg)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        size = sum(f.stat().st_size for f in (Path(tmp) / "out").rglob("*") if f.is_file())
    self_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    child_rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    rate = summary.num_scenes / wall
    print(f"cgtp-synth benchmark: {summary.num_scenes} scenes, map {args.map_size} ({summary.map_segments} segments),"
          f" kind {args.kind}, -j {args.jobs}")
    print(f"  wall {wall:.2f} s, {rate:.1f} scenes/s, {rate / args.jobs:.1f} scenes/s/core (writing included)")
    if args.jobs == 1:
        print(f"  cpu {cpu:.2f} s, {summary.num_scenes / cpu:.1f} scenes per cpu-second")
    print(f"  attempts per scene {summary.attempts / max(summary.num_scenes, 1):.2f}, failed {len(summary.failed)},"
          f" near-miss {summary.near_miss}, junction {summary.junction}")
    print(f"  output {size / 1e6:.1f} MB ({size / max(summary.num_scenes, 1) / 1e3:.1f} KB per scene)")
    workers = f"{child_rss:.0f} MiB" if child_rss > 0 else "n/a (workers still alive in joblib's pool)"
    print(f"  peak RSS: main {self_rss:.0f} MiB; largest finished child: {workers}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

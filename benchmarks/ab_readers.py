"""Paired A/B of the pipeline's reader throughput: an older commit against the working tree, alternating.

On a machine whose speed moves by a third from one minute to the next, only runs taken side by side say
whether a change helped. For each round and each dataset this runs, in a fresh process each, the
pipeline column of ``bench_real_preprocess.py`` (``run_preprocess -j 1`` on ``--copies`` symlinked copies
of the real scenes, every pair type) first with the code of ``--base`` (a ``git worktree`` made in a
temporary folder outside the repository), then with the working tree, and prints scenes per CPU-second
(``time.process_time`` of the run) of both::

    python benchmarks/ab_readers.py --base 57d2e1f --dataset argoverse2 --dataset waymo --rounds 3

Both sides run the same benchmark code: the working tree's ``bench_real_preprocess.py`` imported with the
package of the side being measured (the script asserts which package it got). Each round also times a fixed
pure-Python loop (``machine``, CPU seconds; lower is faster) so that a reader can see how fast the machine
itself ran at that minute.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CHILD = r"""
import sys, shutil, pathlib
tree, bench, dataset, copies, work = sys.argv[1:6]
sys.path.insert(0, tree)
sys.path.insert(1, bench)
import cgtp_data
assert cgtp_data.__file__.startswith(tree + "/"), (cgtp_data.__file__, tree)
import bench_real_preprocess as b
work = pathlib.Path(work)
shutil.rmtree(work, ignore_errors=True)
work.mkdir(parents=True)
rate = b.copies(dataset, int(copies), work)
print(f"{rate[3]:.1f}")
"""


def _measure(tree: Path, dataset: str, copies: int, work: Path) -> float:
    """Scenes per CPU-second of one fresh-process pipeline run with the package of ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(tree), str(ROOT / "benchmarks"), dataset, str(copies), str(work)],
        cwd=tree, env=env, capture_output=True, text=True, check=True,
    )
    return float(out.stdout.strip().splitlines()[-1])


def _machine_s() -> float:
    """CPU seconds of a fixed pure-Python loop: the machine's own speed at this minute (lower is faster)."""
    start = time.process_time()
    total = 0
    for i in range(3_000_000):
        total += i * i
    return time.process_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="the commit to compare with (any git revision)")
    parser.add_argument("--dataset", action="append", choices=["argoverse", "argoverse2", "waymo"])
    parser.add_argument("--copies", type=int, default=250)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    datasets = args.dataset or ["argoverse2", "waymo"]
    with tempfile.TemporaryDirectory(prefix="cgtp-ab-") as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), args.base], check=True)
        try:
            print(f"base {args.base} against the working tree ({ROOT}); scenes per CPU-second")
            print("| round | dataset | base | working tree | change | machine |")
            print("|---:|---|---:|---:|---:|---:|")
            for r in range(1, args.rounds + 1):
                for dataset in datasets:
                    old = _measure(base, dataset, args.copies, Path(tmp) / "run")
                    new = _measure(ROOT, dataset, args.copies, Path(tmp) / "run")
                    print(f"| {r} | {dataset} | {old:.1f} | {new:.1f} | {100 * (new / old - 1):+.0f} % |"
                          f" {_machine_s():.2f} s |", flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)


if __name__ == "__main__":
    main()

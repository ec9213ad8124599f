# ruff: noqa: E501  (the mutations are exact source lines)
"""Mutation check of the feature tests (issue 9): apply each realistic one-line bug, run the tests, restore.

    python tests/mutation_check.py

Prints, per mutation, the tests that failed. Every mutation must be caught by at least one test; the
source files are restored after each run (also on Ctrl-C). Not collected by pytest (no ``test_`` prefix).
"""

import subprocess
import sys

T = "tests/cgtp_data/features/test_features_asymmetric.py"
missed = []
muts = [
 ("frames sign", "cgtp_data/features/frames.py", "math.pi / 2.0 - heading_rad", "heading_rad - math.pi / 2.0"),
 ("heading whole history", "cgtp_data/features/heading.py", "recent = valid_steps[valid_steps >= t_cur - cfg.heading_window_steps]", "recent = valid_steps"),
 ("heading linear", "cgtp_data/features/heading.py", "if recent.size >= _MIN_QUADRATIC_POINTS:", "if False:"),
 ("heading single displacement", "cgtp_data/features/heading.py", "recent = valid_steps[valid_steps >= t_cur - cfg.heading_window_steps]", "recent = valid_steps[-2:]"),
 ("lane fallback nearest", "cgtp_data/features/heading.py", "if motion is None and near:", "if near:"),
 ("start tolerance pi", "cgtp_data/features/future_lanes.py", "ok = dheading <= cfg.max_heading_diff_rad", "ok = dheading <= math.pi"),
 ("successors descending", "cgtp_data/features/future_lanes.py", "sorted(nexts, reverse=True)", "sorted(nexts)"),
 ("joint takes lane it leaves", "cgtp_data/features/future_lanes.py", "if c.lane_id not in end_clamped\n", "if True\n"),
 ("shared budget", "cgtp_data/features/future_lanes.py", "per_start = [_dfs_paths(graph, s, cfg.lane_reach_m, cfg.max_dfs_expansions) for s in starts]", "per_start = [_dfs_paths(graph, s, cfg.lane_reach_m, cfg.max_dfs_expansions if i == 0 else 0) for i, s in enumerate(starts)]"),
 ("dedup earlier wins", "cgtp_data/features/sample.py", "elif n_valid > kept_valid[dup]:", "elif False:"),
 ("limit 3P", "cgtp_data/features/sample.py", "while start < len(paths) and len(kept) < p:", "paths = paths[: 3 * p]\n    while start < len(paths) and len(kept) < p:"),
 ("neighbours farthest first", "cgtp_data/features/neighbors.py", "keys = (ids, dist, arrays.non_vehicle[cand]) if vehicles_first else (ids, dist)", "keys = (ids, -dist, arrays.non_vehicle[cand]) if vehicles_first else (ids, -dist)"),
 ("neighbours last sighting", "cgtp_data/features/neighbors.py", "d = arrays.current_xy[cand] - ego_xy", "d = arrays.xy[cand, arrays.last_step[cand]] - ego_xy"),
 ("neighbours no window", "cgtp_data/features/neighbors.py", "& (arrays.last_step >= t_cur - window_steps)", ""),
 ("neighbours no vector rule", "cgtp_data/features/neighbors.py", "& (arrays.num_vectors >= 1)", ""),
 ("vehicles first ignored", "cgtp_data/features/neighbors.py", "if vehicles_first else (ids, dist)", "if True else (ids, dist)"),
]
for name, path, a, b in muts:
    src = open(path).read()
    assert a in src, (name, a)
    open(path, "w").write(src.replace(a, b, 1))
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", T, "tests/cgtp_data/features/test_features_known_answers.py"], capture_output=True, text=True)
        failed = [ln.split("::")[-1].split(" ")[0] for ln in r.stdout.splitlines() if ln.startswith("FAILED")]
        print(f"{name:30s} -> {len(failed)} failed: {failed}")
        if not failed:
            missed.append(name)
    finally:
        open(path, "w").write(src)

if missed:
    sys.exit(f"not caught: {missed}")

"""Heading accuracy of ``estimate_heading`` on the real Argoverse 1 sample (issue 9).

For both agents of every pair (AGENT and AV) of the 69 sequences in ``$CGTP_SHARED_DATA/argoverse1``, the
heading the features use at the current step (index 19) is compared with two references:

- the 1 s chord: the direction from the position 1 s before the current step to the current position;
- the centred chord: from 0.5 s before to 0.5 s after the current step (it reads the future, which
  the labelled sample has, and is the best plain estimate of the tangent at the current step).

Agents that move less than 1 m over the reference's span are left out of that reference's figures
(their direction is noise either way). Prints median, p90 and worst absolute error, in degrees.

    python benchmarks/heading_accuracy.py
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from cgtp_data.config import FeatureConfig
from cgtp_data.datasets.argoverse.adapter import ArgoverseAdapter
from cgtp_data.datasets.base import AdapterOptions
from cgtp_data.features.heading import estimate_heading

MIN_SPAN_M = 1.0


def _angle_error_deg(a: float, b: float) -> float:
    return math.degrees(abs((a - b + math.pi) % (2 * math.pi) - math.pi))


def _chord(xy: np.ndarray, valid: np.ndarray, t0: int, t1: int) -> float | None:
    if not (valid[t0] and valid[t1]):
        return None
    d = xy[t1] - xy[t0]
    if float(np.hypot(*d)) < MIN_SPAN_M:
        return None
    return math.atan2(d[1], d[0])


def main() -> None:
    shared = Path(os.environ.get("CGTP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    raw = shared / "argoverse1" / "forecasting_sample"
    cfg = FeatureConfig(use_map=False)
    adapter = ArgoverseAdapter(AdapterOptions(raw_dir=raw, map_dir=None, use_map=False, split="train",
                                              t_obs=cfg.t_obs, t_fut=cfg.t_fut,
                                              min_history_points=cfg.min_history_points))
    t_cur = cfg.t_obs - 1
    errors: dict[str, list[float]] = {"1 s chord": [], "centred chord": []}
    agents = 0
    for source in sorted(adapter.list_sources(), key=lambda s: s.key):
        scene = adapter.load_scene(source)
        for idx in (scene.agent_a, scene.agent_b):
            track = scene.tracks[idx]
            if not track.valid[t_cur]:
                continue
            agents += 1
            heading, _ = estimate_heading(track, t_cur, cfg, None)
            refs = {"1 s chord": _chord(track.xy, track.valid, t_cur - 10, t_cur),
                    "centred chord": _chord(track.xy, track.valid, t_cur - 5, t_cur + 5)}
            for name, ref in refs.items():
                if ref is not None:
                    errors[name].append(_angle_error_deg(heading, ref))
    print(f"{agents} agents (AGENT and AV of each sequence)")
    for name, errs in errors.items():
        e = np.asarray(errs)
        print(f"  vs {name:14s} n={e.size:3d}  median {np.median(e):5.2f} deg  p90 {np.percentile(e, 90):5.2f} deg"
              f"  worst {e.max():5.2f} deg")


if __name__ == "__main__":
    main()

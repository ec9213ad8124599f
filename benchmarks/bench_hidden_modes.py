"""The joint modes of the hidden-intention scenes, per kind: separation, and how bad "both go" would be.

Usage: python benchmarks/bench_hidden_modes.py [--scenes N] [--seed S]

For every (kind, junction) case it generates N scenes in memory (both branches kept) and prints the
attempts per scene, the median distance between the two modes' endpoints of A and of B, the mean stated
probability, and for the incoherent combination (A's future when B does not go with B's future when it
goes): the fraction whose boxes overlap within the future, the fraction sharing the conflict zone at one
step (junction kinds), and the 10/50/90 % quantiles of A's smallest time gap behind B once B is in A's lane
(lane-change kinds).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from cgtp_data.synth.generator import SceneOutput, generate_scenes, scene_seed
from cgtp_data.synth.hidden import incoherent_conflict
from cgtp_data.synth.observe import boxes_overlap
from cgtp_data.synth.road_network import MapSize, cached_map
from cgtp_data.synth.scenarios import InteractionKind
from cgtp_data.synth.simulator import SimResult


def _time_gap_s(nogo: SimResult, go: SimResult, k: int, lengths: np.ndarray) -> float:
    """A's (no-go) smallest bumper time gap behind B (go) over the steps B overlaps A's lane, ahead of A."""
    best = math.inf
    for t in range(k, nogo.xy.shape[1]):
        h = nogo.heading[0, t]
        u = np.array([math.cos(h), math.sin(h)])
        rel = go.xy[1, t] - nogo.xy[0, t]
        lon, lat = float(rel @ u), float(-rel[0] * u[1] + rel[1] * u[0])
        if abs(lat) < 1.8 and lon > 0:
            best = min(best, (lon - 0.5 * float(lengths.sum())) / max(float(nogo.speed[0, t]), 0.1))
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--seed", type=int, default=21)
    args = p.parse_args()
    smap = cached_map(MapSize.SMALL)
    for kind in InteractionKind:
        for junction in (False, True):
            if kind is InteractionKind.LEFT_TURN and not junction:
                continue
            items = [(str(i + 1), scene_seed(args.seed, i)) for i in range(args.scenes)]
            got = [g for g in generate_scenes(smap, items, (kind,), 1.0 if junction else 0.0, hidden=True)
                   if isinstance(g, SceneOutput)]
            overlap, zone, gaps, sep, prob = [], [], [], [], []
            for g in got:
                d, hidden = g.design, g.design.hidden
                assert hidden is not None and g.counterfactual is not None
                nogo, go = (g.counterfactual, g.result) if g.row["latent_decision"] else (g.result, g.counterfactual)
                k = hidden.decision_step
                lengths = np.array([d.specs[0].length, d.specs[1].length])
                widths = np.array([d.specs[0].width, d.specs[1].width])
                xy = np.stack([nogo.xy[0, k:], go.xy[1, k:]])
                heading = np.stack([nogo.heading[0, k:], go.heading[1, k:]])
                overlap.append(bool(boxes_overlap(xy, heading, lengths, widths)[0, 1]))
                if junction and kind is not InteractionKind.CUT_IN:
                    zone.append(incoherent_conflict(d, nogo, go))
                else:
                    gaps.append(_time_gap_s(nogo, go, k, lengths))
                ends = np.asarray(g.row["mode_endpoints_xy"])
                sep.append(np.linalg.norm(ends[1] - ends[0], axis=-1))
                prob.append(hidden.probability)
            attempts = sum(g.attempts for g in got) / max(len(got), 1)
            s = np.asarray(sep)
            line = (f"{kind.value:10s} {'junction' if junction else 'road':8s} {len(got):3d} scenes, "
                    f"{attempts:.2f} attempts, separation A {np.median(s[:, 0]):.1f} m B {np.median(s[:, 1]):.1f} m, "
                    f"mean p {np.mean(prob):.2f}; both go: overlap {np.mean(overlap):.2f}")
            if zone:
                line += f", share the zone {np.mean(zone):.2f}"
            if gaps:
                q = np.percentile(np.asarray(gaps), [10, 50, 90])
                line += f", A's time gap behind B {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} s"
            print(line)


if __name__ == "__main__":
    main()

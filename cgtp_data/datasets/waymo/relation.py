"""Influencer / reactor rule for a pair of interacting agents (SPEC section 2, M2I-style labels).

The rule, on two agents' paths (world frame, metres):

1. **Conflict.** Take every pair of valid path points (step ``i`` of agent 1, step ``j`` of agent 2).
   Place each agent's box (length x width, oriented by its heading at that step) at that point.
   The pairs whose boxes overlap (separating-axis test on the two rectangles) form the shared
   conflict area. If there is none, there is no conflict.
2. **Closest approach.** Among the overlapping pairs, the conflict point is the pair with the
   smallest centre distance (ties: earliest ``i``, then earliest ``j``).
3. **Who passes first.** The agent that reaches its conflict point at the earlier step is the
   influencer; the other is the reactor. Equal steps (both there at once) fall to rule 4 for the
   order but still count as a conflict.
4. **No conflict: who is ahead.** ``ahead_2 = (p2 - p1) . dir(h1)`` is how far agent 2 is ahead of
   agent 1 along agent 1's heading, ``ahead_1 = (p1 - p2) . dir(h2)`` the converse, with the
   positions and headings at the reference step. The one further ahead is the influencer; a tie
   keeps agent 1.

The relation label is stated for the *first* agent given (Waymo's first object of interest):
``pass`` when it is the influencer of a conflict, ``yield`` when the other one is, ``none`` when
there is no conflict (the order then comes from rule 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from cgtp_data.types import NDArrayBool, NDArrayF64

RELATION_PASS: Final = "pass"
RELATION_YIELD: Final = "yield"
RELATION_NONE: Final = "none"


@dataclass(frozen=True)
class AgentPath:
    """One agent's path for the rule.

    Attributes:
        xy: (S, 2) float64, metres, world frame; one row per time step.
        valid: (S,) bool, the step is observed.
        heading_rad: (S,) float64, radians, world frame (counter-clockwise from +x).
        box_length_width_m: the agent's box, metres.
    """

    xy: NDArrayF64
    valid: NDArrayBool
    heading_rad: NDArrayF64
    box_length_width_m: tuple[float, float]


@dataclass(frozen=True)
class PairRelation:
    """Outcome of the rule for agents (1, 2), in the order given.

    Attributes:
        influencer: 0 if agent 1 is the influencer, 1 if agent 2 is.
        relation: ``pass`` / ``yield`` / ``none``, stated for agent 1.
        conflict: the paths' boxes overlap somewhere.
        step_1, step_2: path steps of the conflict point (None without a conflict).
        distance_m: centre distance at the conflict point, or the paths' closest approach without one
            (inf when either path has no valid step).
    """

    influencer: int
    relation: str
    conflict: bool
    step_1: int | None
    step_2: int | None
    distance_m: float


def boxes_overlap(
    center_1: NDArrayF64,
    heading_1: NDArrayF64,
    half_1: tuple[float, float],
    center_2: NDArrayF64,
    heading_2: NDArrayF64,
    half_2: tuple[float, float],
) -> NDArrayBool:
    """Separating-axis test of oriented rectangles, vectorised over pairs.

    Args:
        center_1, center_2: (K, 2) float64 box centres, metres.
        heading_1, heading_2: (K,) float64 headings, radians.
        half_1, half_2: (half length, half width) of each box, metres.

    Returns:
        (K,) bool: the boxes overlap (touching counts).
    """
    # Component arrays rather than stacked (K, 2) vectors: the same products and sums (a 2-term dot
    # product is exact whatever the order), without a reduction over a length-2 axis per term.
    u1x, u1y = np.cos(heading_1), np.sin(heading_1)
    u2x, u2y = np.cos(heading_2), np.sin(heading_2)
    v1x, v1y = -u1y, u1x
    v2x, v2y = -u2y, u2x
    dx, dy = center_2[:, 0] - center_1[:, 0], center_2[:, 1] - center_1[:, 1]
    overlap = np.ones(len(dx), dtype=bool)
    for ax, ay in ((u1x, u1y), (v1x, v1y), (u2x, u2y), (v2x, v2y)):
        r1 = half_1[0] * np.abs(u1x * ax + u1y * ay) + half_1[1] * np.abs(v1x * ax + v1y * ay)
        r2 = half_2[0] * np.abs(u2x * ax + u2y * ay) + half_2[1] * np.abs(v2x * ax + v2y * ay)
        overlap &= np.abs(dx * ax + dy * ay) <= r1 + r2
    return overlap


def _ahead_influencer(agent_1: AgentPath, agent_2: AgentPath, ref_step: int) -> int:
    """Rule 4: 0 if agent 1 is further ahead along agent 2's heading than the converse, else 1."""
    ref_1 = _reference_step(agent_1.valid, ref_step)
    ref_2 = _reference_step(agent_2.valid, ref_step)
    if ref_1 is None or ref_2 is None:
        return 0
    p1, p2 = agent_1.xy[ref_1], agent_2.xy[ref_2]
    h1, h2 = float(agent_1.heading_rad[ref_1]), float(agent_2.heading_rad[ref_2])
    ahead_2 = float((p2 - p1) @ np.array([math.cos(h1), math.sin(h1)]))
    ahead_1 = float((p1 - p2) @ np.array([math.cos(h2), math.sin(h2)]))
    return 1 if ahead_2 > ahead_1 else 0


def _reference_step(valid: NDArrayBool, ref_step: int) -> int | None:
    """``ref_step`` if valid, else the nearest valid step before it, else the first valid step after."""
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return None
    before = idx[idx <= ref_step]
    return int(before[-1]) if before.size else int(idx[0])


def classify_pair(agent_1: AgentPath, agent_2: AgentPath, ref_step: int = 0) -> PairRelation:
    """Apply the influencer / reactor rule of this module's docstring.

    Args:
        agent_1, agent_2: the two paths over the same steps (``S`` rows each).
        ref_step: the step whose positions and headings rule 4 uses (the current step: 0 when
            the paths are the futures starting at the current step, ``S - 1`` for histories).

    Returns:
        The influencer (0 or 1), the relation label for agent 1, and the conflict point.
    """
    idx_1 = np.flatnonzero(agent_1.valid)
    idx_2 = np.flatnonzero(agent_2.valid)
    if idx_1.size == 0 or idx_2.size == 0:
        return PairRelation(_ahead_influencer(agent_1, agent_2, ref_step), RELATION_NONE, False, None, None, math.inf)
    p1 = agent_1.xy[idx_1]
    p2 = agent_2.xy[idx_2]
    dx = p1[:, None, 0] - p2[None, :, 0]
    dy = p1[:, None, 1] - p2[None, :, 1]
    dist = np.sqrt(dx * dx + dy * dy)  # (n1, n2)
    half_1 = (agent_1.box_length_width_m[0] / 2.0, agent_1.box_length_width_m[1] / 2.0)
    half_2 = (agent_2.box_length_width_m[0] / 2.0, agent_2.box_length_width_m[1] / 2.0)
    # Boxes can only overlap when the circumscribed circles do: test those pairs only.
    reach = math.hypot(*half_1) + math.hypot(*half_2)
    cand_i, cand_j = np.nonzero(dist <= reach)
    if cand_i.size:
        overlap = boxes_overlap(
            p1[cand_i],
            agent_1.heading_rad[idx_1[cand_i]],
            half_1,
            p2[cand_j],
            agent_2.heading_rad[idx_2[cand_j]],
            half_2,
        )
        cand_i, cand_j = cand_i[overlap], cand_j[overlap]
    if cand_i.size == 0:
        influencer = _ahead_influencer(agent_1, agent_2, ref_step)
        return PairRelation(influencer, RELATION_NONE, False, None, None, float(dist.min()))
    cand_d = dist[cand_i, cand_j]
    best = int(np.lexsort((cand_j, cand_i, cand_d))[0])
    step_1, step_2 = int(idx_1[cand_i[best]]), int(idx_2[cand_j[best]])
    if step_1 < step_2:
        influencer = 0
    elif step_2 < step_1:
        influencer = 1
    else:
        influencer = _ahead_influencer(agent_1, agent_2, ref_step)
    relation = RELATION_PASS if influencer == 0 else RELATION_YIELD
    return PairRelation(influencer, relation, True, step_1, step_2, float(cand_d[best]))

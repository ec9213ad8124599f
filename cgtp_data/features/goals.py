"""Goal candidates along a future-lane path, every ``goal_spacing_m`` (SPEC section 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgtp_data.maps.lane_graph import LaneGraph, TurnDirection
from cgtp_data.store.schema import FLAG_INTERSECTION, FLAG_TRAFFIC_CONTROL, FLAG_TURN_LEFT, FLAG_TURN_RIGHT
from cgtp_data.types import NDArrayBool, NDArrayF64, NDArrayI64, NDArrayU8


@dataclass(frozen=True, eq=False)
class LaneGoals:
    """Key points of one path.

    Attributes:
        xy: (G, 2) float64, world frame, metres; zeros where invalid.
        valid: (G,) bool; False past the end of a short path.
        lane_segment_id: (G,) int64 world lane id under each point, -1 where invalid.
        flags: (G,) uint8, ``FLAG_*`` bits of the lane under each point.
    """

    xy: NDArrayF64
    valid: NDArrayBool
    lane_segment_id: NDArrayI64
    flags: NDArrayU8


def lane_flag_bits(graph: LaneGraph, lane_id: int) -> int:
    lane = graph.lane(lane_id)
    bits = 0
    if lane.is_intersection:
        bits |= FLAG_INTERSECTION
    if lane.has_traffic_control:
        bits |= FLAG_TRAFFIC_CONTROL
    if lane.turn_direction is TurnDirection.LEFT:
        bits |= FLAG_TURN_LEFT
    elif lane.turn_direction is TurnDirection.RIGHT:
        bits |= FLAG_TURN_RIGHT
    return bits


def sample_path_goals(
    graph: LaneGraph, lane_ids: tuple[int, ...], start_arc_m: float, num_goals: int, spacing_m: float
) -> LaneGoals:
    """``num_goals`` points every ``spacing_m`` along the concatenated centerlines of ``lane_ids``,
    starting at arc length ``start_arc_m`` of the first lane (the agent's projection)."""
    pieces = []
    lane_of_point = []
    for k, lid in enumerate(lane_ids):
        cl = graph.lane(lid).centerline
        if pieces:
            last = pieces[-1][-1]
            if abs(last[0] - cl[0, 0]) <= 1e-6 and abs(last[1] - cl[0, 1]) <= 1e-6:
                cl = cl[1:]  # shared joint point
        pieces.append(cl)
        lane_of_point.append(np.full(len(cl), k, dtype=np.int64))
    pts = np.concatenate(pieces)
    owner = np.concatenate(lane_of_point)
    seg = np.diff(pts, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.sqrt((seg * seg).sum(axis=1)))])
    s = start_arc_m + spacing_m * np.arange(num_goals, dtype=np.float64)
    valid = s <= cum[-1] + 1e-9
    s_clip = np.minimum(s, cum[-1])
    # Segment index of each sample; exact on straight pieces, so spacing is exactly spacing_m.
    seg_idx = np.clip(np.searchsorted(cum, s_clip, side="right") - 1, 0, len(seg) - 1)
    seg_len = cum[seg_idx + 1] - cum[seg_idx]
    frac = np.where(seg_len > 0, (s_clip - cum[seg_idx]) / np.where(seg_len > 0, seg_len, 1.0), 0.0)
    xy = pts[seg_idx] + frac[:, None] * seg[seg_idx]
    # The lane under a point: the owner of the segment's end point (a segment crossing a joint
    # belongs to the lane it enters).
    lane_k = owner[seg_idx + 1]
    ids = np.asarray(lane_ids, dtype=np.int64)[lane_k]
    bits = np.array([lane_flag_bits(graph, lid) for lid in lane_ids], dtype=np.uint8)[lane_k]
    xy[~valid] = 0.0
    ids = np.where(valid, ids, -1)
    bits = np.where(valid, bits, 0).astype(np.uint8)
    return LaneGoals(xy=xy, valid=valid, lane_segment_id=ids, flags=bits)

"""Goal candidates along a future-lane path, every ``goal_spacing_m`` (SPEC section 2)."""

from __future__ import annotations

import weakref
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


_LaneArrays = tuple[NDArrayF64, NDArrayF64, NDArrayF64, float, int]
_lane_cache: weakref.WeakKeyDictionary[LaneGraph, dict[int, _LaneArrays]] = weakref.WeakKeyDictionary()


def _lane_arrays(graph: LaneGraph, lane_id: int) -> _LaneArrays:
    """(x, y, cumulative arc length, length, flag bits) of a lane, cached per graph."""
    cache = _lane_cache.get(graph)
    if cache is None:
        cache = _lane_cache[graph] = {}
    entry = cache.get(lane_id)
    if entry is None:
        cl = graph.lane(lane_id).centerline
        d = np.diff(cl, axis=0)
        cum = np.concatenate([[0.0], np.cumsum(np.sqrt((d * d).sum(axis=1)))])
        entry = cache[lane_id] = (cl[:, 0].copy(), cl[:, 1].copy(), cum, float(cum[-1]), lane_flag_bits(graph, lane_id))
    return entry


def sample_path_goals(
    graph: LaneGraph, lane_ids: tuple[int, ...], start_arc_m: float, num_goals: int, spacing_m: float
) -> LaneGoals:
    """``num_goals`` points every ``spacing_m`` along the concatenated centerlines of ``lane_ids``,
    starting at arc length ``start_arc_m`` of the first lane (the agent's projection).

    Linear interpolation along the polyline: on a straight piece consecutive points are exactly
    ``spacing_m`` apart. A point on a lane joint belongs to the lane it enters.
    """
    s = start_arc_m + spacing_m * np.arange(num_goals, dtype=np.float64)
    s_end = float(s[-1])
    xs, ys, cums, lane_start = [], [], [], []
    offset = 0.0
    bits_per_lane = []
    for lid in lane_ids:
        x, y, cum, length, bits = _lane_arrays(graph, lid)
        xs.append(x)
        ys.append(y)
        cums.append(cum + offset)
        lane_start.append(offset)
        bits_per_lane.append(bits)
        offset += length
        if offset >= s_end:
            break
    total = offset
    px, py, pc = np.concatenate(xs), np.concatenate(ys), np.concatenate(cums)
    valid = s <= total + 1e-9
    xy = np.stack([np.interp(s, pc, px), np.interp(s, pc, py)], axis=1)
    lane_k = np.searchsorted(np.asarray(lane_start), s, side="right") - 1
    ids = np.asarray(lane_ids[: len(lane_start)], dtype=np.int64)[lane_k]
    flags = np.asarray(bits_per_lane, dtype=np.uint8)[lane_k]
    xy[~valid] = 0.0
    ids[~valid] = -1
    flags[~valid] = 0
    return LaneGoals(xy=xy, valid=valid, lane_segment_id=ids, flags=flags)

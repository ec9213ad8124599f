"""Cut-in rate (CR), the paper's metric for the in-house cut-in set, here for the synthetic scenes.

CR = among samples whose top-scored pair does not overlap (see
:func:`~cgtp_model.metrics.overlap.pair_overlap_rate`), the fraction where the predicted final
positions of A and B lie on the same lane segment and B is ahead of A along that lane.

The core, :func:`cut_in_rate`, takes per-sample lane-segment ids and along-lane positions of the two
predicted endpoints, so any lane lookup can feed it. Along-lane positions of A and B must be measured
from the same origin on that lane (for example from the segment's start, or along one lane path).

:func:`endpoint_lane_positions` derives them from the store alone: it snaps each endpoint to the
nearest valid goal candidate of **A's** candidate set (``goal_xy``, ``goal_valid``,
``goal_lane_segment_id`` of agent A, in A's frame; candidates are in lane order, ``goals_per_lane``
per lane path, ``goal_spacing_m`` apart from A's projection onto the path). The along-lane position is
``index * spacing`` plus the endpoint's offset from the candidate projected on the local lane tangent,
so both endpoints share A's origin. B's endpoint must first be moved into A's frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from cgtp_model.metrics._arrays import (
    MetricInputError,
    NDArrayBool,
    NDArrayF64,
    NDArrayI64,
    as_bool,
    as_float,
    as_int,
    require_shape,
)

GOALS_PER_LANE: Final = 200
GOAL_SPACING_M: Final = 0.5
MAX_SNAP_DISTANCE_M: Final = 2.0
"""An endpoint farther than this from every candidate (about half a lane width plus half the spacing)
is on no known lane."""


@dataclass(frozen=True)
class EndpointLanePosition:
    """Where a predicted endpoint lies on the candidate lanes.

    Attributes (all (N,)):
        lane_segment_id: int64 world lane-segment id under the matched candidate, -1 if none matched.
        lane_path_index: int64, which of the P lane paths (0..P-1), -1 if none.
        along_index: int64 index of the candidate along its path (0..G-1), -1 if none.
        along_lane_m: float64 metres from the path's origin (A's projection), NaN if none.
        distance_m: float64 metres from the endpoint to the matched candidate, NaN if none.
    """

    lane_segment_id: NDArrayI64
    lane_path_index: NDArrayI64
    along_index: NDArrayI64
    along_lane_m: NDArrayF64
    distance_m: NDArrayF64


def _snap(
    end: NDArrayF64,
    goals: NDArrayF64,
    allowed: NDArrayBool,
    seg: NDArrayI64,
    goals_per_lane: int,
    spacing_m: float,
    max_distance_m: float,
) -> EndpointLanePosition:
    n, kc, _ = goals.shape
    rows = np.arange(n)
    dist = np.linalg.norm(goals - end[:, None, :], axis=-1)
    dist = np.where(allowed, dist, np.inf)
    best = np.argmin(dist, axis=1)
    best_d = dist[rows, best]
    ok = best_d <= max_distance_m
    path = best // goals_per_lane
    j = best % goals_per_lane

    # Local tangent along the path at the matched candidate (next valid candidate, else previous one).
    nxt_ok = (j + 1 < goals_per_lane) & allowed[rows, np.minimum(best + 1, kc - 1)] & (best + 1 < kc)
    prv_ok = (j > 0) & allowed[rows, np.maximum(best - 1, 0)]
    g0 = goals[rows, best]
    tangent = np.where(
        nxt_ok[:, None],
        goals[rows, np.minimum(best + 1, kc - 1)] - g0,
        np.where(prv_ok[:, None], g0 - goals[rows, np.maximum(best - 1, 0)], 0.0),
    )
    norm = np.linalg.norm(tangent, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(norm[:, None] > 0, tangent / norm[:, None], 0.0)
    along = j * spacing_m + np.sum((end - g0) * unit, axis=-1)
    return EndpointLanePosition(
        lane_segment_id=np.where(ok, seg[rows, best], -1).astype(np.int64),
        lane_path_index=np.where(ok, path, -1).astype(np.int64),
        along_index=np.where(ok, j, -1).astype(np.int64),
        along_lane_m=np.where(ok, along, np.nan),
        distance_m=np.where(ok, best_d, np.nan),
    )


def _move_onto_path(
    end: NDArrayF64,
    pos: EndpointLanePosition,
    other: EndpointLanePosition,
    goals: NDArrayF64,
    allowed: NDArrayBool,
    seg: NDArrayI64,
    path_of: NDArrayI64,
    goals_per_lane: int,
    spacing_m: float,
    max_distance_m: float,
) -> EndpointLanePosition:
    """``pos`` re-snapped among the candidates of ``other``'s path on ``pos``'s own segment, where that
    path holds the segment (both endpoints then lie on one path); unchanged elsewhere."""
    differ = (pos.lane_segment_id >= 0) & (other.lane_segment_id >= 0) & (pos.lane_path_index != other.lane_path_index)
    if not np.any(differ):
        return pos
    target = (path_of[None, :] == other.lane_path_index[:, None]) & (seg == pos.lane_segment_id[:, None])
    again = _snap(end, goals, allowed & target, seg, goals_per_lane, spacing_m, max_distance_m)
    use = differ & (again.lane_segment_id >= 0)
    return EndpointLanePosition(
        lane_segment_id=np.where(use, again.lane_segment_id, pos.lane_segment_id),
        lane_path_index=np.where(use, again.lane_path_index, pos.lane_path_index),
        along_index=np.where(use, again.along_index, pos.along_index),
        along_lane_m=np.where(use, again.along_lane_m, pos.along_lane_m),
        distance_m=np.where(use, again.distance_m, pos.distance_m),
    )


def endpoint_lane_positions(
    endpoint_a_xy: Any,
    endpoint_b_xy: Any,
    goal_xy: Any,
    goal_valid: Any,
    goal_lane_segment_id: Any,
    goals_per_lane: int = GOALS_PER_LANE,
    goal_spacing_m: float = GOAL_SPACING_M,
    max_distance_m: float = MAX_SNAP_DISTANCE_M,
) -> tuple[EndpointLanePosition, EndpointLanePosition]:
    """Lane segment and along-lane position of A's and B's predicted endpoints, on A's goal candidates.

    Both endpoints are snapped to the nearest valid candidate within ``max_distance_m``. Lane paths
    can share segments (the trunk before a fork, a merge), and a tie between copies of one candidate
    goes to the lowest path index. So when the two land on different paths, B is snapped again among
    the candidates of A's path on B's segment where A's path holds it; otherwise A is snapped again
    among the candidates of B's path on A's segment where B's path holds it (A on the trunk of a
    fork whose branch B took). Both positions are then measured along one path.
    Candidates whose lane-segment id is negative are never used.

    Args:
        endpoint_a_xy, endpoint_b_xy: (N, 2) float, metres, A's frame (the frame of ``goal_xy``).
        goal_xy: (N, P*G, 2) float, metres, A's goal candidates in lane order.
        goal_valid: (N, P*G) bool. goal_lane_segment_id: (N, P*G) int.
        goals_per_lane: G. goal_spacing_m: metres between candidates. max_distance_m: metres.
    """
    goals = as_float(goal_xy, "goal_xy", ndim=3, last=(2,))
    n, kc, _ = goals.shape
    if goals_per_lane < 1 or kc % goals_per_lane != 0:
        raise MetricInputError(
            f"goal_xy: {kc} candidates per sample is not a multiple of goals_per_lane={goals_per_lane}"
        )
    valid = as_bool(goal_valid, "goal_valid", ndim=2)
    require_shape(valid, "goal_valid", (n, kc))
    seg = as_int(goal_lane_segment_id, "goal_lane_segment_id", ndim=2)
    require_shape(seg, "goal_lane_segment_id", (n, kc))
    ea = as_float(endpoint_a_xy, "endpoint_a_xy", ndim=2)
    eb = as_float(endpoint_b_xy, "endpoint_b_xy", ndim=2)
    require_shape(ea, "endpoint_a_xy", (n, 2))
    require_shape(eb, "endpoint_b_xy", (n, 2))
    allowed = valid & (seg >= 0)
    pos_a = _snap(ea, goals, allowed, seg, goals_per_lane, goal_spacing_m, max_distance_m)
    pos_b = _snap(eb, goals, allowed, seg, goals_per_lane, goal_spacing_m, max_distance_m)

    # Paths share segments (a fork's trunk, a merge): measure both endpoints along one path. B's segment
    # on A's path -> B is re-read on A's path; else A's segment on B's path (A on the trunk before the
    # fork that B took: argmin put A on the lowest path index) -> A is re-read on B's path.
    path_of = np.arange(kc) // goals_per_lane
    pos_b = _move_onto_path(eb, pos_b, pos_a, goals, allowed, seg, path_of, goals_per_lane, goal_spacing_m,
                            max_distance_m)
    pos_a = _move_onto_path(ea, pos_a, pos_b, goals, allowed, seg, path_of, goals_per_lane, goal_spacing_m,
                            max_distance_m)
    return pos_a, pos_b


@dataclass(frozen=True)
class CutInResult:
    """Cut-in flags and rate.

    Attributes:
        cut_in: (N,) float64: 1.0 same segment with B ahead of A, 0.0 otherwise, NaN where the top pair
            overlaps (those samples are not in the denominator).
        eligible: (N,) bool, top pair does not overlap. num_eligible: int.
        cut_in_rate: mean of ``cut_in`` over eligible samples (NaN if none).
    """

    cut_in: NDArrayF64
    eligible: NDArrayBool
    num_eligible: int
    cut_in_rate: float


def cut_in_rate(
    top_pair_overlaps: Any,
    lane_segment_id_a: Any,
    lane_segment_id_b: Any,
    along_lane_a_m: Any,
    along_lane_b_m: Any,
) -> CutInResult:
    """CR from lane ids and along-lane positions of the top pair's predicted endpoints.

    Args:
        top_pair_overlaps: (N,) bool, the OR flag of each sample's top pair.
        lane_segment_id_a, lane_segment_id_b: (N,) int, lane segment under A's / B's endpoint (< 0: none).
        along_lane_a_m, along_lane_b_m: (N,) float, metres from a common origin on that lane (NaN allowed
            where the id is negative).

    A sample counts as a cut-in when both ids are equal and non-negative and ``along_b > along_a``
    strictly. Samples with an unknown lane stay in the denominator as "no cut-in".
    """
    ov = as_bool(top_pair_overlaps, "top_pair_overlaps", ndim=1)
    n = ov.shape[0]
    ida = as_int(lane_segment_id_a, "lane_segment_id_a", ndim=1)
    idb = as_int(lane_segment_id_b, "lane_segment_id_b", ndim=1)
    sa = np.asarray(along_lane_a_m, dtype=np.float64)
    sb = np.asarray(along_lane_b_m, dtype=np.float64)
    for name, arr in (
        ("lane_segment_id_a", ida),
        ("lane_segment_id_b", idb),
        ("along_lane_a_m", sa),
        ("along_lane_b_m", sb),
    ):
        require_shape(arr, name, (n,))
    same = (ida >= 0) & (ida == idb)
    with np.errstate(invalid="ignore"):
        ahead = np.nan_to_num(sb - sa, nan=0.0) > 0
    flag = (same & ahead).astype(np.float64)
    eligible = ~ov
    cut = np.where(eligible, flag, np.nan)
    num = int(eligible.sum())
    return CutInResult(
        cut_in=cut,
        eligible=eligible,
        num_eligible=num,
        cut_in_rate=float(np.nanmean(cut)) if num else float("nan"),
    )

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
import numpy.typing as npt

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


# --------------------------------------------------------------------------- both agents' lanes (issue 18)
MAX_MERGE_AHEAD_M: Final = 30.0
"""Two lanes that join count as one lane for CR when the joint lies at most this far ahead of both endpoints
(:func:`pair_lane_relation`): a merge still under way at the end of the future (both cars on the connectors of a
junction, 5 to 20 m before the lane they share)."""

RELATION_NONE: Final = 0
RELATION_ONE_PATH: Final = 1
RELATION_LANES_JOIN: Final = 2


@dataclass(frozen=True)
class PairLaneRelation:
    """Whether two endpoints lie on one lane, and how far B is ahead of A along it.

    Attributes (all (N,)):
        same_lane: bool, both endpoints on one lane (see :func:`pair_lane_relation`).
        b_ahead_m: float64 metres B is ahead of A along that lane (negative: behind), NaN where not ``same_lane``.
        relation: int8, :data:`RELATION_ONE_PATH` (one lane path holds both endpoints),
            :data:`RELATION_LANES_JOIN` (their lanes join ahead of both) or :data:`RELATION_NONE`.
        lane_segment_id_a, lane_segment_id_b: int64 lane segment under each endpoint, -1 when on no known lane.
    """

    same_lane: NDArrayBool
    b_ahead_m: NDArrayF64
    relation: npt.NDArray[np.int8]
    lane_segment_id_a: NDArrayI64
    lane_segment_id_b: NDArrayI64


def _candidate_paths(xy: Any, valid: Any, seg: Any, n: int, goals_per_lane: int,
                     names: tuple[str, str, str]) -> tuple[NDArrayF64, NDArrayBool, NDArrayI64]:
    """One agent's candidates as (N, P, G, 2), (N, P, G), (N, P, G); negative segment ids count as invalid."""
    goals = as_float(xy, names[0], ndim=3, last=(2,))
    kc = goals.shape[1]
    if goals.shape[0] != n:
        raise MetricInputError(f"{names[0]}: expected {n} samples, got shape {goals.shape}")
    if goals_per_lane < 1 or kc % goals_per_lane != 0:
        raise MetricInputError(f"{names[0]}: {kc} candidates per sample is not a multiple of "
                               f"goals_per_lane={goals_per_lane}")
    ok = as_bool(valid, names[1], ndim=2)
    require_shape(ok, names[1], (n, kc))
    ids = as_int(seg, names[2], ndim=2)
    require_shape(ids, names[2], (n, kc))
    p = kc // goals_per_lane
    ids = ids.reshape(n, p, goals_per_lane)
    return goals.reshape(n, p, goals_per_lane, 2), ok.reshape(n, p, goals_per_lane) & (ids >= 0), ids


def _arc_m(end: NDArrayF64, xy: NDArrayF64, ok: NDArrayBool, j: NDArrayI64, spacing_m: float) -> NDArrayF64:
    """Continuous arc length of ``end`` on paths, from the matched candidate ``j`` and the local tangent.

    Args:
        end: (N, 2). xy: (N, R, G, 2) paths. ok: (N, R, G). j: (N, R) matched candidate per path.
    """
    g = xy.shape[2]
    nxt = np.minimum(j + 1, g - 1)
    prv = np.maximum(j - 1, 0)
    take = np.take_along_axis
    p0 = take(xy, j[..., None, None], axis=2)[:, :, 0]
    p1 = take(xy, nxt[..., None, None], axis=2)[:, :, 0]
    pm = take(xy, prv[..., None, None], axis=2)[:, :, 0]
    nxt_ok = (j + 1 < g) & take(ok, nxt[..., None], axis=2)[..., 0]
    prv_ok = (j > 0) & take(ok, prv[..., None], axis=2)[..., 0]
    tangent = np.where(nxt_ok[..., None], p1 - p0, np.where(prv_ok[..., None], p0 - pm, 0.0))
    norm = np.linalg.norm(tangent, axis=-1, keepdims=True)
    unit = np.divide(tangent, norm, out=np.zeros_like(tangent), where=norm > 0)
    return j * spacing_m + np.sum((end[:, None, :] - p0) * unit, axis=-1)


SEGMENT_TIE_M: Final = 0.5
"""Segments whose nearest candidate lies within this of an endpoint's nearest one all hold the endpoint: where
a junction's connectors fork or join they overlap for metres, and the nearest one is a coin toss."""


def _endpoint_segments(end: NDArrayF64, own: tuple[NDArrayF64, NDArrayBool, NDArrayI64],
                       pool: tuple[NDArrayF64, NDArrayBool, NDArrayI64], max_distance_m: float) -> NDArrayI64:
    """(N, R) lane segments that hold each endpoint, -1 padded (R = paths of ``own``, or of ``pool``).

    The segments under the nearest candidate of each path, for the paths whose nearest candidate is within
    ``max_distance_m`` and within :data:`SEGMENT_TIE_M` of the best path's: the agent's own lanes where any is
    within ``max_distance_m``, else both agents' lanes (B ending on A's lane that B's paths miss).
    """
    n = end.shape[0]
    out = np.full((n, pool[0].shape[1]), -1, dtype=np.int64)
    for xy, ok, seg in (pool, own):  # own lanes last: they win wherever they match
        d = np.where(ok, np.linalg.norm(xy - end[:, None, None, :], axis=-1), np.inf)  # (N, R, G)
        j = np.argmin(d, axis=2)
        best = np.take_along_axis(d, j[..., None], axis=2)[..., 0]  # (N, R)
        low = best.min(axis=1, keepdims=True)
        keep = (best <= max_distance_m) & (best <= low + SEGMENT_TIE_M)
        ids = np.where(keep, np.take_along_axis(seg, j[..., None], axis=2)[..., 0], -1)
        hit = keep.any(axis=1)
        out[hit] = -1
        out[hit, : ids.shape[1]] = ids[hit]
    return out


def _on_segments(end: NDArrayF64, segments: NDArrayI64, xy: NDArrayF64, ok: NDArrayBool, seg: NDArrayI64,
                 spacing_m: float, max_distance_m: float) -> tuple[NDArrayBool, NDArrayI64, NDArrayF64]:
    """Per path: does it hold one of ``segments`` (N, S) within ``max_distance_m`` of ``end``, at which candidate
    (the nearest on those segments), at what arc length.

    Returns:
        on: (N, R) bool. j: (N, R) int64. arc: (N, R) float64 metres.
    """
    member = ((seg[..., None] == segments[:, None, None, :]) & (segments[:, None, None, :] >= 0)).any(axis=-1)
    d = np.where(ok & member, np.linalg.norm(xy - end[:, None, None, :], axis=-1), np.inf)
    j = np.argmin(d, axis=2)
    best = np.take_along_axis(d, j[..., None], axis=2)[..., 0]
    return best <= max_distance_m, j, _arc_m(end, xy, ok, j, spacing_m)


def _first_index(seg_row: NDArrayI64, ok_row: NDArrayBool, after: int) -> dict[int, int]:
    """First candidate index of every segment of one path strictly after candidate ``after`` (valid ones only)."""
    first: dict[int, int] = {}
    for idx in range(after + 1, seg_row.shape[0]):
        if ok_row[idx]:
            first.setdefault(int(seg_row[idx]), idx)
    return first


def _overlapping_paths(i: int, on_a: NDArrayBool, on_b: NDArrayBool, j_a: NDArrayI64, j_b: NDArrayI64,
                       arc_a: NDArrayF64, arc_b: NDArrayF64, xy: NDArrayF64, ok: NDArrayBool, seg: NDArrayI64,
                       spacing_m: float, max_distance_m: float) -> float | None:
    """B's lead over A (metres) where a path through A's endpoint and a path through B's endpoint overlap on one
    lane between them (the later path starts between the endpoints, the earlier one ends before the later
    endpoint: B ends beyond A's 100 m of candidates, and A behind the start of B's); None where none does.

    Measured through a point of the overlap: the later path's first candidate on a shared segment, found on the
    earlier path's copy of that segment.
    """
    for sign, first, second, j1, j2, arc1, arc2 in ((1.0, on_a, on_b, j_a, j_b, arc_a, arc_b),
                                                    (-1.0, on_b, on_a, j_b, j_a, arc_b, arc_a)):
        for r1 in np.flatnonzero(first[i]):
            later = ok[i, r1] & (np.arange(ok.shape[2]) >= j1[i, r1])  # the earlier endpoint's path, ahead of it
            for r2 in np.flatnonzero(second[i]):
                upto = ok[i, r2] & (np.arange(ok.shape[2]) <= j2[i, r2])  # the later endpoint's path, up to it
                shared = set(seg[i, r1][later].tolist()) & set(seg[i, r2][upto].tolist())
                for c in shared:
                    k0 = int(np.flatnonzero(upto & (seg[i, r2] == c))[0])
                    on_c = later & (seg[i, r1] == c)
                    d = np.where(on_c, np.linalg.norm(xy[i, r1] - xy[i, r2, k0], axis=-1), np.inf)
                    m = int(np.argmin(d))
                    if d[m] <= max_distance_m:
                        return sign * ((m * spacing_m - arc1[i, r1]) + (arc2[i, r2] - k0 * spacing_m))
    return None


def pair_lane_relation(
    endpoint_a_xy: Any,
    endpoint_b_xy: Any,
    goal_xy_a: Any,
    goal_valid_a: Any,
    goal_lane_segment_id_a: Any,
    goal_xy_b: Any,
    goal_valid_b: Any,
    goal_lane_segment_id_b: Any,
    goals_per_lane: int = GOALS_PER_LANE,
    goal_spacing_m: float = GOAL_SPACING_M,
    max_distance_m: float = MAX_SNAP_DISTANCE_M,
    max_merge_ahead_m: float = MAX_MERGE_AHEAD_M,
) -> PairLaneRelation:
    """Are A's and B's endpoints on one lane, and how far is B ahead of A along it (SPEC 5's CR)?

    Uses the lane paths of **both** agents (each agent's P DFS paths of G candidates, 100 m from its own
    position): A's lanes alone miss a B that ends more than 100 m past A's start (a highway merge ahead of A), and
    a B still on the junction connector that leads into A's lane.

    1. Each endpoint takes the lane segment of its nearest valid candidate within ``max_distance_m``: among its
       own agent's candidates first, else among both agents' (B ending on A's lane that its own paths miss).
    2. **One path**: if a lane path (of either agent) holds both segments, each endpoint within
       ``max_distance_m`` of that path's candidates on its segment, both are on one lane; ``b_ahead_m`` is the
       difference of their arc lengths along it (continuous: candidate index x spacing + the offset along the
       local tangent). This covers one segment, consecutive segments, a fork's trunk and branch. Two paths that
       overlap on the lane between the endpoints (B beyond A's 100 m, A behind the start of B's path) count as
       one path, measured through a point of the overlap.
    3. **Lanes that join**: else, if a path through A's segment and a path through B's segment reach a common
       segment strictly ahead of both endpoints, at most ``max_merge_ahead_m`` ahead of each, they are on one
       lane (a merge still under way); ``b_ahead_m`` = A's distance to the joint minus B's.
    4. Else not on one lane (adjacent lanes, crossing paths, diverging branches, an endpoint on no known lane).

    Args:
        endpoint_a_xy, endpoint_b_xy: (N, 2) float, metres, **A's frame**.
        goal_xy_a, goal_valid_a, goal_lane_segment_id_a: A's candidates (N, P*G, 2), (N, P*G), (N, P*G), A's frame.
        goal_xy_b, goal_valid_b, goal_lane_segment_id_b: B's candidates, **moved into A's frame**.
        goals_per_lane: G. goal_spacing_m: metres. max_distance_m, max_merge_ahead_m: metres.
    """
    ea = as_float(endpoint_a_xy, "endpoint_a_xy", ndim=2, last=(2,))
    n = ea.shape[0]
    eb = as_float(endpoint_b_xy, "endpoint_b_xy", ndim=2, last=(2,))
    require_shape(eb, "endpoint_b_xy", (n, 2))
    lanes_a = _candidate_paths(goal_xy_a, goal_valid_a, goal_lane_segment_id_a, n, goals_per_lane,
                               ("goal_xy_a", "goal_valid_a", "goal_lane_segment_id_a"))
    lanes_b = _candidate_paths(goal_xy_b, goal_valid_b, goal_lane_segment_id_b, n, goals_per_lane,
                               ("goal_xy_b", "goal_valid_b", "goal_lane_segment_id_b"))
    xy = np.concatenate([lanes_a[0], lanes_b[0]], axis=1)
    ok = np.concatenate([lanes_a[1], lanes_b[1]], axis=1)
    seg = np.concatenate([lanes_a[2], lanes_b[2]], axis=1)
    pool = (xy, ok, seg)
    segs_a = _endpoint_segments(ea, lanes_a, pool, max_distance_m)
    segs_b = _endpoint_segments(eb, lanes_b, pool, max_distance_m)
    on_a, j_a, arc_a = _on_segments(ea, segs_a, xy, ok, seg, goal_spacing_m, max_distance_m)
    on_b, j_b, arc_b = _on_segments(eb, segs_b, xy, ok, seg, goal_spacing_m, max_distance_m)

    rows = np.arange(n)
    both = on_a & on_b  # (N, R)
    one_path = both.any(axis=1)
    # Among the paths holding both, the one nearest to both endpoints (they agree where paths share geometry).
    d_a = np.linalg.norm(np.take_along_axis(xy, j_a[..., None, None], axis=2)[:, :, 0] - ea[:, None], axis=-1)
    d_b = np.linalg.norm(np.take_along_axis(xy, j_b[..., None, None], axis=2)[:, :, 0] - eb[:, None], axis=-1)
    pick = np.argmin(np.where(both, d_a + d_b, np.inf), axis=1)
    b_ahead = np.where(one_path, arc_b[rows, pick] - arc_a[rows, pick], np.nan)
    relation = np.where(one_path, RELATION_ONE_PATH, RELATION_NONE).astype(np.int8)

    for i in np.flatnonzero(~one_path & on_a.any(axis=1) & on_b.any(axis=1)):
        overlap = _overlapping_paths(int(i), on_a, on_b, j_a, j_b, arc_a, arc_b, xy, ok, seg, goal_spacing_m,
                                     max_distance_m)
        if overlap is not None:
            b_ahead[i] = overlap
            relation[i] = RELATION_ONE_PATH
            continue
        best: tuple[float, float] | None = None  # (max distance to the joint, b_ahead)
        for ra in np.flatnonzero(on_a[i]):
            ahead_a = _first_index(seg[i, ra], ok[i, ra], int(j_a[i, ra]))
            for rb in np.flatnonzero(on_b[i]):
                ahead_b = _first_index(seg[i, rb], ok[i, rb], int(j_b[i, rb]))
                here = {int(seg[i, ra, j_a[i, ra]]), int(seg[i, rb, j_b[i, rb]])}
                common = set(ahead_a) & set(ahead_b) - here
                for c in sorted(common, key=ahead_b.__getitem__):
                    to_joint_a = ahead_a[c] * goal_spacing_m - arc_a[i, ra]
                    to_joint_b = ahead_b[c] * goal_spacing_m - arc_b[i, rb]
                    far = max(to_joint_a, to_joint_b)
                    if far <= max_merge_ahead_m and (best is None or far < best[0]):
                        best = (far, to_joint_a - to_joint_b)
                    break  # the first common segment along B's path is the joint
        if best is not None:
            b_ahead[i] = best[1]
            relation[i] = RELATION_LANES_JOIN
    same = relation != RELATION_NONE
    seg_at_a = np.take_along_axis(seg, j_a[..., None], axis=2)[..., 0]
    seg_at_b = np.take_along_axis(seg, j_b[..., None], axis=2)[..., 0]
    return PairLaneRelation(same_lane=same, b_ahead_m=np.where(same, b_ahead, np.nan), relation=relation,
                            lane_segment_id_a=np.where(one_path, seg_at_a[rows, pick], segs_a.max(axis=1)),
                            lane_segment_id_b=np.where(one_path, seg_at_b[rows, pick], segs_b.max(axis=1)))


def cut_in_rate_on_lanes(top_pair_overlaps: Any, relation: PairLaneRelation) -> CutInResult:
    """CR from :func:`pair_lane_relation`: a cut-in is ``same_lane`` with B strictly ahead (``b_ahead_m > 0``).

    Same rule as :func:`cut_in_rate` (overlapping top pairs leave the denominator, unknown lanes stay in it as
    "no cut-in"), with "the same lane" and the common origin taken from the relation.
    """
    lane = np.where(relation.same_lane, 0, -1).astype(np.int64)
    return cut_in_rate(top_pair_overlaps, lane, lane, np.zeros(lane.shape), relation.b_ahead_m)


def ground_truth_cut_in_rate(relation: PairLaneRelation) -> CutInResult:
    """The ground truth's own CR: :func:`cut_in_rate_on_lanes` of the **true** endpoints' relation, every sample
    eligible (true boxes do not overlap). Read a model's CR against it: it is what the data allows."""
    n = relation.same_lane.shape[0]
    return cut_in_rate_on_lanes(np.zeros(n, dtype=bool), relation)

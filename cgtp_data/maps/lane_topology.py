"""Junction and turn flags derived from lane geometry and links, for maps that do not carry them (Waymo).

All inputs are the lanes' centerlines stacked into one ``(P, 2)`` float64 array (world frame, metres)
with ``num_points[k]`` rows for lane ``k`` (``k`` = position in the stack, not the lane id), each lane
at least 2 points. Everything is vectorised over the map (no Python loop over points or segments).

The rules (justified, and measured on the real Waymo samples, in ``docs/waymo.md``):

* **Crossing.** Two lanes cross when their centerlines, cut by ``END_MARGIN_M`` at both ends and
  simplified to chords of about ``CHORD_M``, properly intersect (each crosses the other's line, at an
  angle of at least ``MIN_CROSSING_ANGLE_RAD``), and neither is a predecessor or successor of the
  other. Lanes that only meet at a joint (a fork, a merge, a successor) never cross, because the
  joints are cut away.
* **Junction.** A lane is in a junction when it crosses another lane (conflicting movements), or
  when it forks from the same predecessor as, or merges into the same successor as, a lane that
  does (the right turn that hugs the corner of an intersection crosses nothing itself, but leaves
  the same entry lane as the straight and left movements that do), or when it is a sharp corner:
  it turns by more than ``SHARP_TURN_MIN_RAD`` on a mean radius (length / turn) below
  ``SHARP_TURN_MAX_RADIUS_M`` (a dedicated right-turn lane; streets do not bend 90 degrees on a
  7 m radius between junctions). A highway fork or merge crosses nothing, so neither it nor its
  siblings are junction lanes. Siblings (lanes sharing a predecessor or a successor) and linked
  lanes never count as crossing each other: forks overlap for their first metres.
* **Turn.** A junction lane whose heading turns by more than ``TURN_MIN_RAD`` from entry to exit
  (the unwrapped sum of the chords' direction changes, counter-clockwise positive) is LEFT or RIGHT.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Final

import numpy as np

from cgtp_data.maps.lane_graph import TurnDirection
from cgtp_data.types import NDArrayBool, NDArrayF64, NDArrayI64
from cgtp_data.vec2 import norm

CHORD_M: Final = 2.0
"""Centerlines are simplified to chords of about this length before the crossing and turn tests."""
END_MARGIN_M: Final = 1.0
"""The first and last metre of every centerline is left out of the crossing test (the joints)."""
MIN_CROSSING_ANGLE_RAD: Final = math.radians(10.0)
"""Two chords meeting at a smaller angle do not count as crossing (near-parallel, overlapping lanes)."""
TURN_MIN_RAD: Final = math.radians(30.0)
"""A junction lane turning by more than this from entry to exit is LEFT or RIGHT."""
SHARP_TURN_MIN_RAD: Final = math.radians(45.0)
SHARP_TURN_MAX_RADIUS_M: Final = 15.0
"""A lane turning more than ``SHARP_TURN_MIN_RAD`` on a mean radius below this is a junction corner."""
_CELL_M: Final = 4.0
"""Side of the grid cells that pair chords for the crossing test."""


def _arc_lengths(points: NDArrayF64, num_points: NDArrayI64) -> tuple[NDArrayF64, NDArrayI64, NDArrayF64]:
    """(arc length of each point from its lane's start, lane index of each point, lane lengths), metres."""
    lane = np.repeat(np.arange(len(num_points), dtype=np.int64), num_points)
    d = np.diff(points, axis=0)
    seg = norm(d)
    ends = np.cumsum(num_points)
    seg[ends[:-1] - 1] = 0.0  # no segment between the last point of a lane and the first of the next
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    first = ends - num_points
    s = cum - np.repeat(cum[first], num_points)
    return s, lane, s[ends - 1]


_Arcs = tuple[NDArrayF64, NDArrayI64, NDArrayF64]


def _chord_points(
    points: NDArrayF64, num_points: NDArrayI64, margin_m: float, arcs: _Arcs | None = None
) -> tuple[NDArrayI64, NDArrayI64]:
    """Indices (into ``points``) of the chord vertices of every lane, and their lane index.

    A lane keeps its points between ``margin_m`` from either end, thinned to one every ``CHORD_M`` of
    arc length, plus the last such point; lanes left with fewer than 2 vertices keep none. ``arcs``:
    :func:`_arc_lengths` of the points, if already computed.
    """
    s, lane, length = arcs if arcs is not None else _arc_lengths(points, num_points)
    inner = (s >= margin_m) & (s <= length[lane] - margin_m)
    bucket = np.floor(s / CHORD_M).astype(np.int64)
    keep = inner.copy()
    keep[1:] &= (bucket[1:] != bucket[:-1]) | (lane[1:] != lane[:-1])
    idx_inner = np.flatnonzero(inner)
    if idx_inner.size:
        lanes_inner = lane[idx_inner]
        last = np.ones(len(idx_inner), dtype=bool)
        last[:-1] = lanes_inner[1:] != lanes_inner[:-1]
        keep[idx_inner[last]] = True  # each lane's last inner point
    kept = np.flatnonzero(keep)
    kept_lane = lane[kept]
    enough = np.bincount(kept_lane, minlength=len(num_points))[kept_lane] >= 2
    return kept[enough], kept_lane[enough]


def heading_change_rad(points: NDArrayF64, num_points: NDArrayI64, arcs: _Arcs | None = None) -> NDArrayF64:
    """(L,) float64 radians: each lane's turn from entry to exit, counter-clockwise positive.

    The unwrapped sum of the direction changes between consecutive chords (about ``CHORD_M`` long, so
    the 0.5 m sampling noise of a surveyed centerline does not add up), so a U-turn gives about +-pi,
    plus half of the first and the last change (the chords' directions are the tangents half a chord
    in from the lane's ends).
    """
    idx, lane = _chord_points(points, num_points, 0.0, arcs)
    return _heading_change(points, len(num_points), idx, lane)


def _heading_change(points: NDArrayF64, num_lanes: int, idx: NDArrayI64, lane: NDArrayI64) -> NDArrayF64:
    out = np.zeros(num_lanes, dtype=np.float64)
    if idx.size < 2:
        return out
    same = lane[1:] == lane[:-1]
    d = points[idx[1:]] - points[idx[:-1]]
    chord_lane = lane[:-1][same]
    angle = np.arctan2(d[same, 1], d[same, 0])
    turn_same = chord_lane[1:] == chord_lane[:-1]
    change = np.remainder(np.diff(angle) + np.pi, 2.0 * np.pi) - np.pi
    change, change_lane = change[turn_same], chord_lane[1:][turn_same]
    out += np.bincount(change_lane, weights=change, minlength=num_lanes)
    # The chords' directions are the tangents half a chord in from the ends: add half of the first and of the
    # last direction change of each lane (exact for a constant curvature), so tight turns do not read short.
    if change.size:
        boundary = change_lane[1:] != change_lane[:-1]
        first = np.concatenate([[True], boundary])
        last = np.concatenate([boundary, [True]])
        out[change_lane[first]] += 0.5 * change[first]  # one entry per lane: no repeated indices
        out[change_lane[last]] += 0.5 * change[last]
    return out


def crossing_pairs(
    points: NDArrayF64,
    num_points: NDArrayI64,
    linked: Sequence[tuple[int, int]] = (),
    arcs: _Arcs | None = None,
) -> NDArrayI64:
    """(M, 2) int64 lane-index pairs ``(i, j)``, ``i < j``, whose centerlines cross (module docstring).

    Args:
        points, num_points: the stacked centerlines (module docstring).
        linked: lane-index pairs joined by a link or siblings (in either order); never reported.
        arcs: :func:`_arc_lengths` of the points, if already computed.
    """
    idx, lane = _chord_points(points, num_points, END_MARGIN_M, arcs)
    empty = np.zeros((0, 2), dtype=np.int64)
    if idx.size < 4:
        return empty
    same = lane[1:] == lane[:-1]
    a, b = points[idx[:-1][same]], points[idx[1:][same]]
    seg_lane = lane[:-1][same]
    # Each chord goes into every grid cell its bounding box touches; chords sharing a cell are paired.
    lo = np.floor(np.minimum(a, b) / _CELL_M).astype(np.int64)
    hi = np.floor(np.maximum(a, b) / _CELL_M).astype(np.int64)
    origin = lo.min(axis=0)
    lo -= origin
    hi -= origin
    span_y = hi[:, 1] - lo[:, 1] + 1
    per_seg = (hi[:, 0] - lo[:, 0] + 1) * span_y
    seg = np.repeat(np.arange(len(a), dtype=np.int64), per_seg)
    k = np.arange(len(seg), dtype=np.int64) - np.repeat(np.cumsum(per_seg) - per_seg, per_seg)
    key = (lo[seg, 0] + k // span_y[seg]) * (int(hi[:, 1].max()) + 1) + (lo[seg, 1] + k % span_y[seg])
    order = np.argsort(key)
    key, seg = key[order], seg[order]
    after = np.searchsorted(key, key, side="right") - np.arange(len(seg)) - 1  # later entries of the same cell
    first = np.repeat(np.arange(len(seg), dtype=np.int64), after)
    second = first + 1 + (np.arange(len(first), dtype=np.int64) - np.repeat(np.cumsum(after) - after, after))
    s1, s2 = seg[first], seg[second]
    l1, l2 = seg_lane[s1], seg_lane[s2]
    other = l1 != l2
    n = np.int64(len(num_points))
    s1, s2, l1, l2 = s1[other], s2[other], l1[other], l2[other]
    px, py = a[s1, 0], a[s1, 1]
    rx, ry = b[s1, 0] - px, b[s1, 1] - py
    qx, qy = a[s2, 0], a[s2, 1]
    tx, ty = b[s2, 0] - qx, b[s2, 1] - qy
    # Half-open sides (a point on the other line counts as on its left), so that a crossing exactly at a
    # chord vertex is found once (by one of the two chords meeting there), never zero times.
    d1 = rx * (qy - py) - ry * (qx - px)
    d2 = rx * (qy + ty - py) - ry * (qx + tx - px)
    d3 = tx * (py - qy) - ty * (px - qx)
    d4 = tx * (py + ry - qy) - ty * (px + rx - qx)
    sine = np.abs(rx * ty - ry * tx)
    steep = sine * sine >= math.sin(MIN_CROSSING_ANGLE_RAD) ** 2 * (rx * rx + ry * ry) * (tx * tx + ty * ty)
    hit = ((d1 >= 0) != (d2 >= 0)) & ((d3 >= 0) != (d4 >= 0)) & steep
    if not hit.any():
        return empty
    codes_hit = np.unique(np.minimum(l1[hit], l2[hit]) * n + np.maximum(l1[hit], l2[hit]))
    if linked:
        # Linked lanes are dropped from the few crossing pairs, not from every pair of chords sharing a cell.
        # fromiter and a search in the sorted links: a tenth of np.asarray on tuples and np.isin.
        flat = np.fromiter(itertools.chain.from_iterable(linked), dtype=np.int64, count=2 * len(linked))
        pairs = flat.reshape(-1, 2)
        codes_linked = np.sort(np.minimum(pairs[:, 0], pairs[:, 1]) * n + np.maximum(pairs[:, 0], pairs[:, 1]))
        at = np.minimum(np.searchsorted(codes_linked, codes_hit), len(codes_linked) - 1)
        codes_hit = codes_hit[codes_linked[at] != codes_hit]
        if not codes_hit.size:
            return empty
    return np.stack([codes_hit // n, codes_hit % n], axis=1)


def junction_mask(
    num_lanes: int,
    crossings: NDArrayI64,
    predecessors: Sequence[Sequence[int]],
    successors: Sequence[Sequence[int]],
    heading_change: NDArrayF64 | None = None,
    length_m: NDArrayF64 | None = None,
) -> NDArrayBool:
    """(L,) bool: lane ``k`` is in a junction (module docstring).

    Args:
        num_lanes: L. crossings: (M, 2) lane-index pairs from :func:`crossing_pairs`.
        predecessors, successors: per lane, the lane indices it is linked to (links to lanes outside the
            map already dropped).
        heading_change, length_m: (L,) turn (radians) and length (metres) of each lane, for the sharp
            corner rule; None: no such rule.
    """
    seed = np.zeros(num_lanes, dtype=bool)
    seed[crossings.reshape(-1)] = True
    out = seed.copy()
    for links_of, siblings_via in ((predecessors, successors), (successors, predecessors)):
        # A seed's parents' other children: the lanes forking from (merging into) the same lane.
        for k in np.flatnonzero(seed).tolist():
            for parent in links_of[k]:
                for sibling in siblings_via[parent]:
                    out[sibling] = True
    if heading_change is not None and length_m is not None:
        turn = np.abs(heading_change)
        out |= (turn > SHARP_TURN_MIN_RAD) & (length_m < SHARP_TURN_MAX_RADIUS_M * turn)
    return out


def sibling_pairs(predecessors: Sequence[Sequence[int]], successors: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
    """Lane-index pairs that fork from one lane or merge into one lane (each pair once, both orders allowed)."""
    pairs: list[tuple[int, int]] = []
    for children in (*successors, *predecessors):
        if len(children) > 1:
            pairs.extend((a, b) for i, a in enumerate(children) for b in children[i + 1 :])
    return pairs


def lane_flags(
    points: NDArrayF64,
    num_points: NDArrayI64,
    predecessors: Sequence[Sequence[int]],
    successors: Sequence[Sequence[int]],
) -> tuple[NDArrayBool, list[TurnDirection], NDArrayF64]:
    """Junction flags, turn directions and turns (radians) of every lane, by the rules of the module docstring.

    Args:
        points, num_points: the stacked centerlines. predecessors, successors: per lane, the lane indices
            it is linked to (within the map).

    Returns:
        ((L,) bool junction, L turn directions, (L,) float64 heading change, counter-clockwise positive).
    """
    linked = [(k, j) for k, succ in enumerate(successors) for j in succ]
    linked += [(k, j) for k, pred in enumerate(predecessors) for j in pred]
    linked += sibling_pairs(predecessors, successors)
    arcs = _arc_lengths(points, num_points)
    crossings = crossing_pairs(points, num_points, linked, arcs)
    heading = heading_change_rad(points, num_points, arcs)
    length = arcs[2]
    junction = junction_mask(len(num_points), crossings, predecessors, successors, heading, length)
    return junction, turn_directions(heading, junction), heading


def turn_directions(heading_change: NDArrayF64, junction: NDArrayBool) -> list[TurnDirection]:
    """LEFT / RIGHT for junction lanes turning by more than ``TURN_MIN_RAD``, else NONE."""
    left = junction & (heading_change > TURN_MIN_RAD)
    right = junction & (heading_change < -TURN_MIN_RAD)
    table = (TurnDirection.NONE, TurnDirection.LEFT, TurnDirection.RIGHT)
    return [table[c] for c in (left.astype(np.int8) + 2 * right.astype(np.int8)).tolist()]

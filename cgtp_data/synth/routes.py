"""Routes: a lane sequence a vehicle drives, resampled every ``ROUTE_DS_M`` metres.

A vehicle's longitudinal state is its arc length ``s`` along its route (metres, from the start of
the route's first lane). Pairwise relations between two routes (conflict zones, diverging and
zipper-merging stretches) are found from the lane relations of the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from cgtp_data.maps.lane_graph import TurnDirection
from cgtp_data.synth.road_network import LaneKind, SynthMap
from cgtp_data.types import NDArrayF64

ROUTE_DS_M: Final = 1.0
LATERAL_ACCEL_MPS2: Final = 2.2
"""Comfortable lateral acceleration; sets the speed through curves, v = sqrt(a_lat / curvature)."""
CURVE_BRAKE_MPS2: Final = 1.6
ZIPPER_WINDOW_M: Final = 80.0

TURN_WEIGHTS: Final = {TurnDirection.NONE: 0.6, TurnDirection.LEFT: 0.2, TurnDirection.RIGHT: 0.2}


@dataclass(frozen=True, eq=False)
class Route:
    """One route.

    Attributes:
        lanes: lane ids in driving order.
        starts: (L,) float64, arc length of each lane's start, metres.
        xy: (M, 2) float64, world metres, the centreline at ``s = k * ROUTE_DS_M``.
        heading: (M,) float64, radians, world frame.
        v_env: (M,) float64, m/s, the curve speed limit with its braking envelope.
        length_m: total arc length.
    """

    lanes: tuple[int, ...]
    starts: NDArrayF64
    xy: NDArrayF64
    heading: NDArrayF64
    v_env: NDArrayF64
    length_m: float


def build_route(smap: SynthMap, lanes: list[int]) -> Route:
    """Concatenate the centrelines of ``lanes`` (consecutive lanes share their joint point)."""
    pieces = []
    starts = []
    total = 0.0
    for i, lid in enumerate(lanes):
        cl = smap.lane(lid).centerline
        starts.append(total)
        total += smap.lengths_m[lid]
        pieces.append(cl if i == 0 else cl[1:])
    pts = np.concatenate(pieces)
    seg = np.sqrt((np.diff(pts, axis=0) ** 2).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    grid = np.arange(0.0, s[-1] + ROUTE_DS_M, ROUTE_DS_M)
    xy = np.stack([np.interp(grid, s, pts[:, 0]), np.interp(grid, s, pts[:, 1])], axis=1)
    d = np.empty_like(xy)
    d[1:-1] = xy[2:] - xy[:-2]
    d[0] = xy[1] - xy[0]
    d[-1] = xy[-1] - xy[-2]
    heading = np.arctan2(d[:, 1], d[:, 0])
    dh = np.abs((np.diff(heading) + np.pi) % (2.0 * np.pi) - np.pi)
    kappa = np.convolve(np.concatenate([dh, dh[-1:]]), np.ones(5) / 5.0, mode="same") / ROUTE_DS_M
    v_curve2 = LATERAL_ACCEL_MPS2 / np.maximum(kappa, 1e-4)
    # braking envelope: v_env(s)^2 = min_{s' >= s} v_curve(s')^2 + 2 b (s' - s)
    two_b_s = 2.0 * CURVE_BRAKE_MPS2 * grid
    env2 = np.minimum.accumulate((v_curve2 + two_b_s)[::-1])[::-1] - two_b_s
    return Route(
        lanes=tuple(lanes),
        starts=np.asarray(starts),
        xy=xy,
        heading=heading,
        v_env=np.sqrt(np.maximum(env2, 1.0)),
        length_m=float(s[-1]),
    )


_ROUTE_CACHE: dict[tuple[int, tuple[int, ...]], Route] = {}
_ROUTE_CACHE_MAX: Final = 4096


def cached_route(smap: SynthMap, lanes: tuple[int, ...]) -> Route:
    """``build_route`` with a per-process cache (routes are immutable; the cache is cleared when full)."""
    key = (id(smap), lanes)
    route = _ROUTE_CACHE.get(key)
    if route is None:
        if len(_ROUTE_CACHE) >= _ROUTE_CACHE_MAX:
            _ROUTE_CACHE.clear()
        route = build_route(smap, list(lanes))
        _ROUTE_CACHE[key] = route
    return route


def extend_lanes(
    smap: SynthMap,
    start: list[int],
    min_length_m: float,
    turns: list[TurnDirection],
    rng: np.random.Generator,
    take_exits: bool = False,
) -> list[int]:
    """Lane sequence beginning with ``start`` and continuing until it is ``min_length_m`` long.

    At an intersection the next entry of ``turns`` is taken where that connector exists (then it
    is consumed), else a random one by ``TURN_WEIGHTS``. Highway off-ramps are taken only with
    ``take_exits``. Branches whose reach is too short for the remaining length are avoided.
    """
    lanes = list(start)
    turns = list(turns)
    length = sum(smap.lengths_m[lid] for lid in lanes)
    seen = set(lanes)
    while length < min_length_m:
        cur = lanes[-1]
        succ = [s for s in smap.successors(cur) if s not in seen]
        if not succ:
            break
        need = min_length_m - length
        ok = [s for s in succ if smap.reach_m[s] >= min(need, 590.0)] or [max(succ, key=lambda s: smap.reach_m[s])]
        if len(ok) == 1:
            nxt = ok[0]
        elif smap.meta[ok[0]].kind is LaneKind.CONNECTOR:
            by_turn = {smap.lane(s).turn_direction: s for s in ok}
            if turns and turns[0] in by_turn:
                nxt = by_turn[turns.pop(0)]
            else:
                if turns:
                    turns.pop(0)
                options = sorted(by_turn, key=lambda t: t.value)
                cum = np.cumsum([TURN_WEIGHTS[t] for t in options])
                pick = min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), len(options) - 1)
                nxt = by_turn[options[pick]]
        else:
            exits = [s for s in ok if smap.meta[s].kind is LaneKind.OFFRAMP]
            stay = [s for s in ok if s not in exits]
            nxt = (exits if take_exits and exits else stay or exits)[0]
        lanes.append(nxt)
        seen.add(nxt)
        length += smap.lengths_m[nxt]
    return lanes


@dataclass(frozen=True)
class PairRelation:
    """Relation of route ``b`` seen from route ``a`` (arc lengths along each route, metres).

    follow: b, while ``follow_lo <= s_b <= follow_hi``, is at ``s_b + follow_off`` in a's coordinates
        (diverging or zipper-merging stretches); NaN when none.
    conflict: zone ``[a0, a1]`` on a and ``[b0, b1]`` on b (crossing or merging paths), and whether a
        gives way; NaN when none.
    """

    follow_lo: float = math.nan
    follow_hi: float = math.nan
    follow_off: float = math.nan
    a0: float = math.nan
    a1: float = math.nan
    b0: float = math.nan
    b1: float = math.nan
    a_yields: bool = False


NO_RELATION: Final = PairRelation()


def pair_relation(smap: SynthMap, ra: Route, rb: Route) -> PairRelation:
    """The first diverge/zipper stretch and the first conflict zone between two routes."""
    pos_b = {lid: i for i, lid in enumerate(rb.lanes)}
    follow: tuple[float, float, float] | None = None
    conflict: tuple[float, float, float, float, bool] | None = None
    for ia, la in enumerate(ra.lanes):
        rels = smap.relations(la)
        if not rels:
            continue
        sa = float(ra.starts[ia])
        for lb, rel in rels.items():
            ib = pos_b.get(lb)
            if ib is None or la in pos_b:
                continue
            sb = float(rb.starts[ib])
            if rel.kind == "diverge":
                if follow is None:
                    follow = (sb, sb + rel.b1, sa - sb)
            elif rel.kind == "zipper":
                if follow is None:
                    end_b = sb + rel.b1
                    follow = (end_b - ZIPPER_WINDOW_M, end_b, (sa + rel.a1) - end_b)
            elif conflict is None:
                conflict = (sa + rel.a0, sa + rel.a1, sb + rel.b0, sb + rel.b1, rel.a_yields)
        if follow is not None and conflict is not None:
            break
    if follow is None and conflict is None:
        return NO_RELATION
    f = follow or (math.nan, math.nan, math.nan)
    c = conflict or (math.nan, math.nan, math.nan, math.nan, False)
    return PairRelation(f[0], f[1], f[2], c[0], c[1], c[2], c[3], bool(c[4]))

"""The synthetic road network: a grid city of two-way streets plus a highway with ramps.

Everything is built in a local frame and then rotated and shifted into the world frame (metres,
float64), so lanes are not axis-aligned and coordinates have Argoverse-like magnitudes. The
network is a ``LaneGraph`` of ``LaneSegment`` s (ids int) plus the metadata the simulator needs:
which lanes form a street link, which connectors leave an incoming lane, ramp geometry, and the
conflict zones between lanes that cross, merge or diverge. The same lanes are written to the
Argoverse 1 XML map by :mod:`cgtp_data.synth.map_writer`.

Right-hand traffic. A directed carriageway along unit vector ``u`` with left normal ``n`` has its
lane ``k`` (0 = leftmost, next to the road centre line) at lateral offset ``-(k + 0.5) * W``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, unique
from functools import lru_cache
from typing import Final

import numpy as np

from cgtp_data.errors import ConfigError
from cgtp_data.maps.lane_graph import LaneGraph, LaneSegment, TurnDirection
from cgtp_data.types import NDArrayF64

LANE_WIDTH_M: Final = 3.6
HIGHWAY_LANE_WIDTH_M: Final = 3.7
STREET_LANES: Final = 2
HIGHWAY_LANES: Final = 3
INTERSECTION_HALF_M: Final = 12.0
"""Distance from an intersection centre to the stop line of each arm."""
STREET_SEGMENT_M: Final = 20.0
HIGHWAY_SEGMENT_M: Final = 25.0
POINTS_PER_SEGMENT: Final = 10
FIRST_LANE_ID: Final = 1_000_001
MAP_ROTATION_RAD: Final = 0.2618  # 15 degrees
MAP_OFFSET_M: Final = (2500.0, 1200.0)
MAP_SEED: Final = 10001

CONFLICT_ZONE_M: Final = 4.0
"""Points of a lane closer than this to the other lane's centreline belong to their conflict zone."""
DIVERGE_ZONE_M: Final = 2.8
"""Diverging lanes share the road until their centrelines are this far apart."""


@unique
class MapSize(Enum):
    """Map presets: ``small`` (about 1,000 lane segments) and ``city`` (more than 5,000)."""

    SMALL = "small"
    CITY = "city"


@unique
class LaneKind(Enum):
    STREET = "street"
    CONNECTOR = "connector"
    HIGHWAY = "highway"
    RAMP = "ramp"  # on-ramp curve
    AUX = "aux"  # acceleration lane next to the rightmost highway lane
    TAPER = "taper"  # end of the acceleration lane, converging into the highway
    OFFRAMP = "offramp"


@dataclass(frozen=True)
class LaneMeta:
    """What the simulator knows about a lane besides its ``LaneSegment``.

    Attributes:
        kind: role of the lane.
        road: index into ``SynthMap.links`` (streets) or the highway carriageway (0 east, 1 west); -1 else.
        lane_index: 0 = leftmost lane of its carriageway; -1 for connectors and ramps.
        seg_index: position of the segment along its link or carriageway.
        intersection: intersection index for connectors and for the last segment of a link; -1 else.
        priority: connector rank for right of way (higher goes first); 0 for other lanes.
    """

    kind: LaneKind
    road: int = -1
    lane_index: int = -1
    seg_index: int = -1
    intersection: int = -1
    priority: int = 0


@dataclass
class Link:
    """One direction of a street between two intersections.

    Attributes:
        start, end: intersection indices.
        lanes: ``lanes[k]`` = lane ids of lane ``k`` in driving order.
        length_m: stop line to stop line.
        direction: (2,) unit vector of travel, world frame.
        arm_end: index (0..3 = E, N, W, S of the local frame) of the arm through which it enters ``end``.
    """

    start: int
    end: int
    lanes: list[list[int]]
    length_m: float
    direction: NDArrayF64
    arm_end: int


@dataclass
class Intersection:
    """A street intersection. ``connectors[in_lane][turn] = connector lane id``."""

    center: NDArrayF64
    major_axis: int  # 0: east-west roads have right of way, 1: north-south
    has_traffic_control: bool
    arms: tuple[int, ...]
    connectors: dict[int, dict[TurnDirection, int]] = field(default_factory=dict)


@dataclass
class Ramp:
    """An on-ramp of the highway.

    Attributes:
        carriageway: 0 eastbound, 1 westbound.
        ramp_lanes: the curving ramp, in driving order (the first has no predecessor).
        aux_lanes: the acceleration lane, right neighbour of the rightmost highway lane.
        main_lanes: the rightmost highway lane segments beside ``aux_lanes`` (same order).
        taper: the converging segment; its successor is ``merge_lane``.
        merge_lane: the rightmost highway segment right after the merge.
    """

    carriageway: int
    ramp_lanes: list[int]
    aux_lanes: list[int]
    main_lanes: list[int]
    taper: int
    merge_lane: int


@dataclass(frozen=True)
class LaneRelation:
    """How lane ``b`` relates to lane ``a`` (arc lengths in metres along each centreline).

    kind ``cross`` / ``merge``: conflict zone ``[a0, a1]`` on ``a`` and ``[b0, b1]`` on ``b``;
    ``a_yields`` says whether a vehicle on ``a`` gives way to one on ``b``.
    kind ``diverge``: the lanes start together; ``b`` is beside ``a`` for its first ``b1`` metres.
    kind ``zipper``: highway merge; vehicles are ordered by their distance to the common end.
    """

    kind: str
    a0: float
    a1: float
    b0: float
    b1: float
    a_yields: bool


class SynthMap:
    """The network: lanes (``graph``), their metadata and the structures scene builders use."""

    def __init__(self, size: MapSize) -> None:
        self.size = size
        self.meta: dict[int, LaneMeta] = {}
        self.links: list[Link] = []
        self.intersections: list[Intersection] = []
        self.ramps: list[Ramp] = []
        self.highway: list[list[list[int]]] = []  # [carriageway][lane k][segment] lane ids
        self._segments: list[LaneSegment] = []
        self._succ: dict[int, list[int]] = {}
        self._pred: dict[int, list[int]] = {}
        self._next_id = FIRST_LANE_ID
        self._relations: dict[int, dict[int, LaneRelation]] | None = None
        self.graph: LaneGraph = LaneGraph([], map_id="SYN")
        self.reach_m: dict[int, float] = {}
        self.lengths_m: dict[int, float] = {}
        self.aux_lane_ids = np.zeros(0, dtype=np.int64)

    # ------------------------------------------------------------------ building helpers
    def _new_id(self) -> int:
        lid = self._next_id
        self._next_id += 1
        return lid

    def _connect(self, a: int, b: int) -> None:
        self._succ.setdefault(a, []).append(b)
        self._pred.setdefault(b, []).append(a)

    def _finish(self, raw: dict[int, tuple[NDArrayF64, LaneMeta, TurnDirection, bool]],
                neighbors: dict[int, tuple[int | None, int | None]]) -> None:
        rot = np.array(
            [[math.cos(MAP_ROTATION_RAD), -math.sin(MAP_ROTATION_RAD)],
             [math.sin(MAP_ROTATION_RAD), math.cos(MAP_ROTATION_RAD)]]
        )
        offset = np.asarray(MAP_OFFSET_M)
        for lid in sorted(raw):
            local, meta, turn, control = raw[lid]
            world = local @ rot.T + offset
            left, right = neighbors.get(lid, (None, None))
            self._segments.append(
                LaneSegment(
                    lane_id=lid,
                    centerline=np.round(world, 4),
                    successors=tuple(self._succ.get(lid, [])),
                    predecessors=tuple(self._pred.get(lid, [])),
                    left_neighbor=left,
                    right_neighbor=right,
                    is_intersection=meta.kind is LaneKind.CONNECTOR,
                    has_traffic_control=control,
                    turn_direction=turn,
                )
            )
            self.meta[lid] = meta
        for inter in self.intersections:
            inter.center = inter.center @ rot.T + offset
        for link in self.links:
            link.direction = link.direction @ rot.T
        self.graph = LaneGraph(self._segments, map_id=f"SYN ({self.size.value})")
        self.lengths_m = {ln.lane_id: ln.length_m for ln in self._segments}
        self.aux_lane_ids = np.array(sorted(lid for lid, m in self.meta.items() if m.kind is LaneKind.AUX),
                                     dtype=np.int64)
        self._compute_reach()

    def _compute_reach(self, cap_m: float = 600.0) -> None:
        """Longest drivable distance from each lane's start, capped (route building avoids dead ends)."""
        reach = dict(self.lengths_m)
        for _ in range(64):
            changed = False
            for lid, length in self.lengths_m.items():
                succ = self._succ.get(lid)
                if not succ:
                    continue
                best = min(cap_m, length + max(reach[s] for s in succ))
                if best > reach[lid] + 1e-9:
                    reach[lid] = best
                    changed = True
            if not changed:
                break
        self.reach_m = reach

    # ------------------------------------------------------------------ queries
    def lane(self, lane_id: int) -> LaneSegment:
        return self.graph.lane(lane_id)

    def successors(self, lane_id: int) -> tuple[int, ...]:
        return self.graph.lane(lane_id).successors

    def relations(self, lane_id: int) -> dict[int, LaneRelation]:
        """Conflict / diverge / zipper relations of ``lane_id`` with other lanes (computed once)."""
        if self._relations is None:
            self._relations = self._compute_relations()
        return self._relations.get(lane_id, {})

    def _compute_relations(self) -> dict[int, dict[int, LaneRelation]]:
        rel: dict[int, dict[int, LaneRelation]] = {}
        groups: list[list[int]] = []
        by_inter: dict[int, list[int]] = {}
        for lid, meta in self.meta.items():
            if meta.kind is LaneKind.CONNECTOR:
                by_inter.setdefault(meta.intersection, []).append(lid)
        groups.extend(sorted(v) for _, v in sorted(by_inter.items()))
        for lid in sorted(self.meta):  # highway forks (off-ramps) diverge
            succ = self._succ.get(lid, [])
            if len(succ) > 1 and self.meta[lid].kind is not LaneKind.STREET:
                groups.append(sorted(succ))
        for group in groups:
            pts = {lid: _resample(self.lane(lid).centerline, 0.5) for lid in group}
            for ia, a in enumerate(group):
                for b in group[ia + 1:]:
                    pair = _lane_pair_relation(pts[a], pts[b], self.meta[a].priority, self.meta[b].priority, a, b)
                    if pair is not None:
                        rel.setdefault(a, {})[b] = pair[0]
                        rel.setdefault(b, {})[a] = pair[1]
        for ramp in self.ramps:
            ta = self.lane(ramp.taper).length_m
            main_last = ramp.main_lanes[-1]
            ma = self.lane(main_last).length_m
            rel.setdefault(ramp.taper, {})[main_last] = LaneRelation("zipper", 0.0, ta, 0.0, ma, True)
            rel.setdefault(main_last, {})[ramp.taper] = LaneRelation("zipper", 0.0, ma, 0.0, ta, False)
        return rel


def _resample(points: NDArrayF64, spacing_m: float) -> NDArrayF64:
    """(M, 3) ``[x, y, s]`` points every ``spacing_m`` along the polyline (the end point included)."""
    d = np.sqrt((np.diff(points, axis=0) ** 2).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(d)])
    grid = np.append(np.arange(0.0, s[-1], spacing_m), s[-1])
    return np.stack([np.interp(grid, s, points[:, 0]), np.interp(grid, s, points[:, 1]), grid], axis=1)


def _lane_pair_relation(
    pa: NDArrayF64, pb: NDArrayF64, rank_a: int, rank_b: int, id_a: int, id_b: int
) -> tuple[LaneRelation, LaneRelation] | None:
    """Relation of two connector lanes of one intersection, seen from each side (or None)."""
    if np.hypot(*(pa[0, :2] - pb[0, :2])) < 0.5:  # same incoming lane: they diverge
        d_b = np.sqrt(((pb[:, None, :2] - pa[None, :, :2]) ** 2).sum(-1)).min(axis=1)
        d_a = np.sqrt(((pa[:, None, :2] - pb[None, :, :2]) ** 2).sum(-1)).min(axis=1)
        end_b = float(pb[np.argmax(d_b > DIVERGE_ZONE_M), 2]) if (d_b > DIVERGE_ZONE_M).any() else float(pb[-1, 2])
        end_a = float(pa[np.argmax(d_a > DIVERGE_ZONE_M), 2]) if (d_a > DIVERGE_ZONE_M).any() else float(pa[-1, 2])
        return (
            LaneRelation("diverge", 0.0, end_a, 0.0, end_b, False),
            LaneRelation("diverge", 0.0, end_b, 0.0, end_a, False),
        )
    dist = np.sqrt(((pa[:, None, :2] - pb[None, :, :2]) ** 2).sum(-1))
    merge = np.hypot(*(pa[-1, :2] - pb[-1, :2])) < 0.5
    if not merge:
        if dist.min() > 2.0:
            return None  # parallel or apart: lanes that never cross
    close_a = dist.min(axis=1) < CONFLICT_ZONE_M
    close_b = dist.min(axis=0) < CONFLICT_ZONE_M
    a0, a1 = float(pa[close_a, 2].min()), float(pa[close_a, 2].max())
    b0, b1 = float(pb[close_b, 2].min()), float(pb[close_b, 2].max())
    a_yields = rank_a < rank_b or (rank_a == rank_b and id_a > id_b)
    kind = "merge" if merge else "cross"
    return LaneRelation(kind, a0, a1, b0, b1, a_yields), LaneRelation(kind, b0, b1, a0, a1, not a_yields)


# ====================================================================== geometry builders
_ARM_DIRS: Final = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])  # E, N, W, S


def _polyline(p0: NDArrayF64, p1: NDArrayF64, n: int = POINTS_PER_SEGMENT) -> NDArrayF64:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0[None, :] * (1 - t) + p1[None, :] * t


def _bezier(p0: NDArrayF64, d0: NDArrayF64, p3: NDArrayF64, d3: NDArrayF64, n: int) -> NDArrayF64:
    """Cubic Bezier from ``p0`` leaving along ``d0`` to ``p3`` arriving along ``d3`` (unit vectors)."""
    chord = float(np.hypot(*(p3 - p0)))
    k = 0.55 * chord if abs(float(d0[0] * d3[1] - d0[1] * d3[0])) > 0.5 else chord / 3.0
    p1, p2 = p0 + k * d0, p3 - k * d3
    t = np.linspace(0.0, 1.0, n)[:, None]
    return ((1 - t) ** 3) * p0 + 3 * ((1 - t) ** 2) * t * p1 + 3 * (1 - t) * t * t * p2 + t**3 * p3


def _split_polyline(points: NDArrayF64, num: int) -> list[NDArrayF64]:
    """Cut a dense polyline into ``num`` pieces of equal arc length, ``POINTS_PER_SEGMENT`` points each."""
    d = np.sqrt((np.diff(points, axis=0) ** 2).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(d)])
    out = []
    for i in range(num):
        g = np.linspace(s[-1] * i / num, s[-1] * (i + 1) / num, POINTS_PER_SEGMENT)
        out.append(np.stack([np.interp(g, s, points[:, 0]), np.interp(g, s, points[:, 1])], axis=1))
    return out


def _grid_spec(size: MapSize) -> tuple[int, int, int]:
    """(columns, rows, highway on-ramps per direction)."""
    if size is MapSize.SMALL:
        return 4, 3, 1
    if size is MapSize.CITY:
        return 10, 10, 3
    raise ConfigError(f"unknown map size {size!r}; use one of {[m.value for m in MapSize]}")


def build_map(size: MapSize) -> SynthMap:
    """Build the network for ``size`` (deterministic: it depends on nothing else)."""
    rng = np.random.default_rng(MAP_SEED)
    ncols, nrows, nramps = _grid_spec(size)
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(140.0, 220.0, ncols - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(140.0, 220.0, nrows - 1))])
    smap = SynthMap(size)
    raw: dict[int, tuple[NDArrayF64, LaneMeta, TurnDirection, bool]] = {}
    neighbors: dict[int, tuple[int | None, int | None]] = {}

    # ---- intersections
    index: dict[tuple[int, int], int] = {}
    for j in range(nrows):
        for i in range(ncols):
            arms = []
            if i < ncols - 1:
                arms.append(0)
            if j < nrows - 1:
                arms.append(1)
            if i > 0:
                arms.append(2)
            if j > 0:
                arms.append(3)
            index[(i, j)] = len(smap.intersections)
            smap.intersections.append(
                Intersection(
                    center=np.array([xs[i], ys[j]]),
                    major_axis=int(rng.integers(0, 2)),
                    has_traffic_control=bool(rng.random() < 0.5),
                    arms=tuple(arms),
                )
            )

    # ---- street links: incoming[(inter, arm)] = link index entering through that arm
    incoming: dict[tuple[int, int], int] = {}
    outgoing: dict[tuple[int, int], int] = {}
    for (i, j), a in sorted(index.items()):
        for arm, (di, dj) in ((0, (1, 0)), (1, (0, 1))):
            if (i + di, j + dj) not in index:
                continue
            b = index[(i + di, j + dj)]
            for src, dst, arm_out, arm_in in ((a, b, arm, arm + 2), (b, a, arm + 2, arm)):
                c0, c1 = smap.intersections[src].center, smap.intersections[dst].center
                u = (c1 - c0) / np.hypot(*(c1 - c0))
                n = np.array([-u[1], u[0]])
                length = float(np.hypot(*(c1 - c0))) - 2 * INTERSECTION_HALF_M
                nseg = max(1, round(length / STREET_SEGMENT_M))
                link_idx = len(smap.links)
                lanes: list[list[int]] = []
                for k in range(STREET_LANES):
                    off = -(k + 0.5) * LANE_WIDTH_M * n
                    p0 = c0 + INTERSECTION_HALF_M * u + off
                    p1 = c1 - INTERSECTION_HALF_M * u + off
                    ids: list[int] = []
                    for sidx, piece in enumerate(_split_polyline(_polyline(p0, p1, 50), nseg)):
                        lid = smap._new_id()
                        meta = LaneMeta(LaneKind.STREET, road=link_idx, lane_index=k, seg_index=sidx,
                                        intersection=dst if sidx == nseg - 1 else -1)
                        raw[lid] = (piece, meta, TurnDirection.NONE, False)
                        if ids:
                            smap._connect(ids[-1], lid)
                        ids.append(lid)
                    lanes.append(ids)
                for k in range(STREET_LANES):
                    for sidx in range(nseg):
                        left = lanes[k - 1][sidx] if k > 0 else None
                        right = lanes[k + 1][sidx] if k + 1 < STREET_LANES else None
                        neighbors[lanes[k][sidx]] = (left, right)
                smap.links.append(Link(src, dst, lanes, length, u.copy(), arm_in % 4))
                incoming[(dst, arm_in % 4)] = link_idx
                outgoing[(src, arm_out % 4)] = link_idx

    # ---- connectors
    for inter_idx, inter in enumerate(smap.intersections):
        for arm_in in inter.arms:
            link_in = smap.links[incoming[(inter_idx, arm_in)]]
            travel = (arm_in + 2) % 4  # direction of travel, as an arm index
            exits = {
                TurnDirection.NONE: travel,
                TurnDirection.LEFT: (travel + 1) % 4,
                TurnDirection.RIGHT: (travel + 3) % 4,
            }
            avail = {t: a for t, a in exits.items() if a in inter.arms}
            plan: list[tuple[int, TurnDirection, int]] = []  # (lane in, turn, lane out)
            if TurnDirection.NONE in avail:
                plan += [(k, TurnDirection.NONE, k) for k in range(STREET_LANES)]
                if TurnDirection.LEFT in avail:
                    plan.append((0, TurnDirection.LEFT, 0))
                if TurnDirection.RIGHT in avail:
                    plan.append((STREET_LANES - 1, TurnDirection.RIGHT, STREET_LANES - 1))
            elif len(avail) == 2:
                plan += [(0, TurnDirection.LEFT, 0), (STREET_LANES - 1, TurnDirection.RIGHT, STREET_LANES - 1)]
            else:
                (turn, _), = avail.items()
                plan += [(k, turn, k) for k in range(STREET_LANES)]
            major = (arm_in % 2) == (0 if inter.major_axis == 0 else 1)
            for k_in, turn, k_out in plan:
                link_out = smap.links[outgoing[(inter_idx, avail[turn])]]
                lane_in = link_in.lanes[k_in][-1]
                lane_out = link_out.lanes[k_out][0]
                p0, p3 = raw[lane_in][0][-1], raw[lane_out][0][0]
                d0 = _ARM_DIRS[travel]
                d3 = _ARM_DIRS[avail[turn]]
                pts = _polyline(p0, p3) if turn is TurnDirection.NONE else _bezier(p0, d0, p3, d3, POINTS_PER_SEGMENT)
                base = 3 if major else 1
                rank = base - (1 if turn is TurnDirection.LEFT else 0)
                lid = smap._new_id()
                raw[lid] = (pts, LaneMeta(LaneKind.CONNECTOR, intersection=inter_idx, priority=rank), turn,
                            inter.has_traffic_control)
                smap._connect(lane_in, lid)
                smap._connect(lid, lane_out)
                inter.connectors.setdefault(lane_in, {})[turn] = lid
        # stop-line segments carry the intersection's traffic-control flag
        for arm_in in inter.arms:
            for ids in smap.links[incoming[(inter_idx, arm_in)]].lanes:
                pts, meta, turn, _ = raw[ids[-1]]
                raw[ids[-1]] = (pts, meta, turn, inter.has_traffic_control)

    _build_highway(smap, raw, neighbors, xs, ys, nramps)
    smap._finish(raw, neighbors)
    return smap


def _build_highway(
    smap: SynthMap,
    raw: dict[int, tuple[NDArrayF64, LaneMeta, TurnDirection, bool]],
    neighbors: dict[int, tuple[int | None, int | None]],
    xs: NDArrayF64,
    ys: NDArrayF64,
    nramps: int,
) -> None:
    """A straight two-way highway south of the grid, with on-ramps (and off-ramps) on both sides."""
    w = HIGHWAY_LANE_WIDTH_M
    x0 = float(xs[0]) - 150.0
    length = max(1100.0, float(xs[-1] - xs[0]) + 300.0)
    nseg = round(length / HIGHWAY_SEGMENT_M)
    seg = length / nseg
    y_c = float(ys[0]) - 260.0
    aux_segs, ramp_len = 6, 140.0
    # on-ramp positions (segment index where the acceleration lane starts), spread along the road
    starts = [int(round(nseg * (i + 1) / (nramps + 1))) - aux_segs // 2 for i in range(nramps)]
    for cw, (u, n) in enumerate(((np.array([1.0, 0.0]), np.array([0.0, 1.0])),
                                 (np.array([-1.0, 0.0]), np.array([0.0, -1.0])))):
        origin = np.array([x0, y_c]) if cw == 0 else np.array([x0 + length, y_c])
        lanes: list[list[int]] = []
        for k in range(HIGHWAY_LANES):
            off = -(k + 0.5) * w * n
            ids: list[int] = []
            for sidx in range(nseg):
                p0 = origin + sidx * seg * u + off
                lid = smap._new_id()
                raw[lid] = (_polyline(p0, p0 + seg * u), LaneMeta(LaneKind.HIGHWAY, road=cw, lane_index=k,
                                                               seg_index=sidx), TurnDirection.NONE, False)
                if ids:
                    smap._connect(ids[-1], lid)
                ids.append(lid)
            lanes.append(ids)
        nb: dict[int, tuple[int | None, int | None]] = {}
        for k in range(HIGHWAY_LANES):
            for sidx in range(nseg):
                nb[lanes[k][sidx]] = (lanes[k - 1][sidx] if k > 0 else None,
                                      lanes[k + 1][sidx] if k + 1 < HIGHWAY_LANES else None)
        smap.highway.append(lanes)
        right = HIGHWAY_LANES - 1
        aux_off = -(HIGHWAY_LANES + 0.5) * w * n
        main_off = -(right + 0.5) * w * n
        for st in starts:
            a_start = origin + st * seg * u + aux_off
            # ramp: from far outside, curving in to the start of the acceleration lane
            r0 = a_start - ramp_len * u + 40.0 * (-n)
            d0 = (a_start - r0) / np.hypot(*(a_start - r0))
            dense = _bezier(r0, 0.8 * d0 + 0.2 * u, a_start, u, 80)
            ramp_ids: list[int] = []
            for sidx, piece in enumerate(_split_polyline(dense, 6)):
                lid = smap._new_id()
                raw[lid] = (piece, LaneMeta(LaneKind.RAMP, road=cw, seg_index=sidx), TurnDirection.NONE, False)
                if ramp_ids:
                    smap._connect(ramp_ids[-1], lid)
                ramp_ids.append(lid)
            aux_ids: list[int] = []
            for sidx in range(aux_segs):
                p0 = origin + (st + sidx) * seg * u + aux_off
                lid = smap._new_id()
                raw[lid] = (_polyline(p0, p0 + seg * u), LaneMeta(LaneKind.AUX, road=cw, lane_index=HIGHWAY_LANES,
                                                               seg_index=st + sidx), TurnDirection.NONE, False)
                smap._connect(ramp_ids[-1] if not aux_ids else aux_ids[-1], lid)
                main = lanes[right][st + sidx]
                nb[lid] = (main, None)
                nb[main] = (nb[main][0], lid)
                aux_ids.append(lid)
            # taper: S-curve from the aux lane into the rightmost lane over one segment
            t_idx = st + aux_segs
            p0 = origin + t_idx * seg * u + aux_off
            p3 = origin + (t_idx + 1) * seg * u + main_off
            taper_pts = _bezier(p0, u, p3, u, POINTS_PER_SEGMENT)
            taper = smap._new_id()
            raw[taper] = (taper_pts, LaneMeta(LaneKind.TAPER, road=cw, lane_index=HIGHWAY_LANES, seg_index=t_idx),
                          TurnDirection.NONE, False)
            smap._connect(aux_ids[-1], taper)
            merge_lane = lanes[right][t_idx + 1]
            smap._connect(taper, merge_lane)
            smap.ramps.append(Ramp(cw, ramp_ids, aux_ids, [lanes[right][st + i] for i in range(aux_segs)] +
                                   [lanes[right][t_idx]], taper, merge_lane))
            # off-ramp a few segments after the merge: the rightmost lane forks away
            o_idx = t_idx + 8
            if o_idx + 1 < nseg:
                fork = lanes[right][o_idx]
                q0 = origin + (o_idx + 1) * seg * u + main_off
                q3 = q0 + 130.0 * u + 45.0 * (-n)
                dense = _bezier(q0, u, q3, 0.8 * u - 0.6 * n, 80)
                prev = fork
                for sidx, piece in enumerate(_split_polyline(dense, 6)):
                    lid = smap._new_id()
                    raw[lid] = (piece, LaneMeta(LaneKind.OFFRAMP, road=cw, seg_index=sidx), TurnDirection.NONE, False)
                    smap._connect(prev, lid)
                    prev = lid
        neighbors.update(nb)


@lru_cache(maxsize=2)
def cached_map(size: MapSize) -> SynthMap:
    """The map of ``size``, built once per process (workers share nothing but rebuild it identically)."""
    smap = build_map(size)
    smap.relations(smap.graph.lane_ids[0])  # compute the relation tables eagerly
    return smap

"""Scene designs: where A and B start, how they behave, the background, and the checks that the
intended interaction really happened.

Vehicle 0 is A (``AGENT``, the lane keeper / influencer), vehicle 1 is B (``AV``, the one that cuts
in, yields, merges or turns left). A scene is *junction* when A or B is inside an intersection or
on the last lane segment before its stop line at some step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum, unique
from typing import Final

import numpy as np

from cgtp_data.maps.lane_graph import TurnDirection
from cgtp_data.synth.road_network import HIGHWAY_LANES, Intersection, LaneKind, Link, SynthMap
from cgtp_data.synth.routes import ROUTE_DS_M, build_route, cached_route, extend_lanes
from cgtp_data.synth.simulator import SimResult, VehicleSpec
from cgtp_data.types import NDArrayF64

SCENE_HORIZON_S: Final = 4.9


@unique
class InteractionKind(Enum):
    CUT_IN = "cut-in"
    YIELD = "yield"
    MERGE = "merge"
    LEFT_TURN = "left-turn"


JUNCTION_ONLY: Final = frozenset({InteractionKind.LEFT_TURN})


@dataclass
class Design:
    """A scene to simulate: vehicle specs (0 = A, 1 = B) and what to verify afterwards.

    Attributes:
        conflict_a / conflict_b: for junction yield / left-turn / merge scenes, the conflict zone
            ``(start, end)`` in metres along A's and B's initial routes.
        b_connector: the connector lane B must enter (left-turn, junction merge), or -1.
        hidden: B's hidden decision, for the hidden-intention kinds (``cgtp_data.synth.hidden``); None otherwise.
    """

    kind: InteractionKind
    junction: bool
    specs: list[VehicleSpec]
    conflict_a: tuple[float, float] | None = None
    conflict_b: tuple[float, float] | None = None
    b_connector: int = -1
    notes: dict[str, float] = field(default_factory=dict)
    hidden: HiddenIntention | None = None


@dataclass(frozen=True)
class HiddenIntention:
    """B's decision in a hidden-intention scene: made at ``decision_step``, after the observation window.

    Attributes:
        decision_step: the two branches (B goes / B does not) are identical up to and including this
            step (10 Hz, 0 = the first step) and may differ from the next one on.
        probability: P(B goes), the design's stated probability (see ``cgtp_data.synth.hidden``).
        observable: the part of the logit that the observed state carries, in [-1, 1] before weighting.
        trait: B's hidden temperament, the part of the logit nothing in the scene shows.
    """

    decision_step: int
    probability: float
    observable: float
    trait: float


# ---------------------------------------------------------------------------- vehicles
def _car(rng: np.random.Generator, background: bool) -> tuple[float, float]:
    """(length, width) in metres of a random vehicle: cars, some vans, and (background) trucks."""
    r, a, b = rng.random(3)
    return _car_from(float(r), float(a), float(b), background)


def _car_from(r: float, a: float, b: float, background: bool) -> tuple[float, float]:
    if background and r < 0.05:
        return 7.5 + 3.5 * a, 2.4 + 0.15 * b  # truck / bus
    if r < 0.15:
        return 5.0 + 0.8 * a, 1.95 + 0.15 * b  # van / SUV
    return 4.2 + 0.8 * a, 1.75 + 0.2 * b


def _spec(
    rng: np.random.Generator, lanes: list[int], s0: float, v0: float, v_des: float, background: bool, **kw: object
) -> VehicleSpec:
    length, width = _car(rng, background)
    if length > 7.0:
        v_des = min(v_des, 0.85 * v_des + 1.0)
    r = rng.random(7).tolist()
    params: dict[str, object] = {
        "headway_s": 1.0 + 0.8 * r[0],
        "a_max": 1.2 + 0.8 * r[1],
        "b_comf": 1.7 + 0.8 * r[2],
        "s_min": 1.8 + 1.0 * r[3],
        "crit_gap_s": 4.0 + 2.0 * r[4],
        "politeness": 0.1 + 0.4 * r[5],
        "lc_duration_s": 3.0 + 1.5 * r[6],
    }
    params.update(kw)
    return VehicleSpec(lanes=lanes, s0=s0, v0=v0, v_des=v_des, length=length, width=width,
                       **params)  # type: ignore[arg-type]


def _gap_for_decel(follower: VehicleSpec, v_f: float, v_l: float, v0: float, decel: float) -> float:
    """Bumper gap (m) at which IDM makes ``follower`` (speed ``v_f``) brake at ``decel`` behind a
    leader at ``v_l`` (m/s)."""
    s_star = follower.s_min + max(0.0, v_f * follower.headway_s + v_f * (v_f - v_l) / (
        2.0 * math.sqrt(follower.a_max * follower.b_comf)))
    free = (v_f / v0) ** 4
    return s_star / math.sqrt(max(1.0 - free + decel / follower.a_max, 0.05))


def _link_pos(smap: SynthMap, link: Link, k: int, x: float) -> tuple[int, float]:
    """(lane id, arc length in it) at ``x`` metres from the start of lane ``k`` of ``link``."""
    ids = link.lanes[k]
    for lid in ids:
        length = smap.lengths_m[lid]
        if x < length or lid == ids[-1]:
            return lid, min(max(x, 0.0), length)
        x -= length
    raise AssertionError("unreachable")


def _hw_pos(smap: SynthMap, cw: int, k: int, x: float) -> tuple[int, float]:
    ids = smap.highway[cw][k]
    seg = smap.lengths_m[ids[0]]
    i = min(max(int(x // seg), 0), len(ids) - 1)
    return ids[i], x - i * seg


def _route(smap: SynthMap, lane: int, u: float, v_des: float, turns: list[TurnDirection],
           rng: np.random.Generator, exits: bool = False) -> list[int]:
    return extend_lanes(smap, [lane], u + v_des * 6.5 + 60.0, turns, rng, exits)


def _urban_speed(rng: np.random.Generator) -> float:
    return float(rng.uniform(10.0, 14.0))


def _highway_speed(rng: np.random.Generator) -> float:
    return float(rng.uniform(24.0, 31.0))


def _lane_point(smap: SynthMap, lane: int, u: float) -> tuple[NDArrayF64, float]:
    cl = smap.lane(lane).centerline
    d = np.sqrt((np.diff(cl, axis=0) ** 2).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(d)])
    k = int(np.clip(np.searchsorted(s, u) - 1, 0, len(d) - 1))
    w = (u - s[k]) / max(d[k], 1e-9)
    p = cl[k] + w * (cl[k + 1] - cl[k])
    return p, math.atan2(cl[k + 1, 1] - cl[k, 1], cl[k + 1, 0] - cl[k, 0])


def _incoming(smap: SynthMap, inter: int) -> dict[int, Link]:
    """Links entering ``inter``, keyed by the arm they enter through."""
    cache: dict[int, dict[int, Link]] | None = getattr(smap, "_incoming_cache", None)
    if cache is None:
        cache = {}
        for link in smap.links:
            cache.setdefault(link.end, {})[link.arm_end] = link
        smap._incoming_cache = cache  # type: ignore[attr-defined]
    return cache.get(inter, {})


def _conn(inter: Intersection, link: Link, k: int, turn: TurnDirection) -> int:
    return inter.connectors.get(link.lanes[k][-1], {}).get(turn, -1)


# ---------------------------------------------------------------------------- designs
def design_scene(smap: SynthMap, kind: InteractionKind, junction: bool, rng: np.random.Generator) -> Design | None:
    """One random design of ``kind`` at a junction or not; None when this draw does not fit the map."""
    if kind is InteractionKind.CUT_IN:
        d = _cut_in_junction(smap, rng) if junction else _cut_in_road(smap, rng)
    elif kind is InteractionKind.MERGE:
        d = _junction_conflict(smap, rng, kind) if junction else _highway_merge(smap, rng, yielding=False)
    elif kind is InteractionKind.YIELD:
        d = _junction_conflict(smap, rng, kind) if junction else _highway_merge(smap, rng, yielding=True)
    else:
        d = _junction_conflict(smap, rng, kind)
    if d is None:
        return None
    _add_background(smap, d, rng)
    return d


@dataclass(frozen=True)
class SideBySide:
    """Where a two-lane interaction happens: A's lane ``k_a``, the adjacent lane ``k_b``, A's start.

    Attributes:
        k_a / k_b: lane indices (k grows to the right). x_a_m: A's start along the road, metres.
        v_a_mps / v_des_a_mps: A's initial and desired speed, m/s.
        pos: lane index and distance along the road (metres) to (lane id, arc length on it).
    """

    k_a: int
    k_b: int
    x_a_m: float
    v_a_mps: float
    v_des_a_mps: float
    pos: Callable[[int, float], tuple[int, float]]


@dataclass(frozen=True)
class SideBySideRanges:
    """The draws of :func:`side_by_side`: speeds in m/s, distances in metres, as (low, high) ranges."""

    highway_end_margin_m: float
    highway_v_a: tuple[float, float]
    highway_v_extra: tuple[float, float]
    link_min_length_m: float
    link_x_a: tuple[float, float]
    link_v_a: tuple[float, float]
    link_v_extra: tuple[float, float]


def side_by_side(smap: SynthMap, rng: np.random.Generator, r: SideBySideRanges) -> SideBySide | None:
    """Two adjacent lanes, on the highway (half the time) or on a long two-lane link; None if no link is long enough."""
    if rng.random() < 0.5:
        cw = int(rng.integers(0, 2))
        k_a = int(rng.integers(0, HIGHWAY_LANES))
        k_b = k_a + int(rng.choice([-1, 1]))
        if not 0 <= k_b < HIGHWAY_LANES:
            k_b = k_a - (k_b - k_a)
        total = smap.lengths_m[smap.highway[cw][0][0]] * len(smap.highway[cw][0])
        x_a = float(rng.uniform(150.0, total - r.highway_end_margin_m))
        v_a = float(rng.uniform(*r.highway_v_a))
        v_des_a = v_a + float(rng.uniform(*r.highway_v_extra))

        def pos(k: int, x: float) -> tuple[int, float]:
            return _hw_pos(smap, cw, k, x)
    else:
        long_links = [link for link in smap.links if link.length_m > r.link_min_length_m]
        if not long_links:
            return None
        link = long_links[int(rng.integers(0, len(long_links)))]
        k_a = int(rng.integers(0, 2))
        k_b = 1 - k_a
        x_a = float(rng.uniform(*r.link_x_a))
        v_a = float(rng.uniform(*r.link_v_a))
        v_des_a = v_a + float(rng.uniform(*r.link_v_extra))

        def pos(k: int, x: float) -> tuple[int, float]:
            return _link_pos(smap, link, k, x)
    return SideBySide(k_a, k_b, x_a, v_a, v_des_a, pos)


_CUT_IN_PLACE: Final = SideBySideRanges(
    highway_end_margin_m=450.0, highway_v_a=(20.0, 28.0), highway_v_extra=(0.0, 3.0),
    link_min_length_m=150.0, link_x_a=(3.0, 12.0), link_v_a=(8.0, 12.0), link_v_extra=(0.5, 2.5),
)


def _cut_in_road(smap: SynthMap, rng: np.random.Generator) -> Design | None:
    """B, in the lane beside A and a little ahead, moves in front of A (a slow car blocks B's lane)."""
    place = side_by_side(smap, rng, _CUT_IN_PLACE)
    if place is None:
        return None
    k_a, k_b, x_a, v_a, v_des_a, pos = (place.k_a, place.k_b, place.x_a_m, place.v_a_mps, place.v_des_a_mps,
                                        place.pos)
    specs = []
    la, ua = pos(k_a, x_a)
    a = _spec(rng, _route(smap, la, ua, v_des_a, [TurnDirection.NONE], rng), ua, v_a, v_des_a, False,
              discretionary_lc=False, turns=[TurnDirection.NONE])
    specs.append(a)
    len_b, _ = _car(rng, False)
    v_b = v_a + float(rng.uniform(1.0, 3.0))
    brake = float(rng.uniform(0.8, 3.0))  # how hard A will have to brake when B cuts in
    x_b = x_a + 0.5 * (a.length + len_b) + _gap_for_decel(a, v_a, v_b, v_des_a, brake)
    lb, ub = pos(k_b, x_b)
    side = 1 if k_a < k_b else -1  # lane k grows to the right
    b = _spec(rng, _route(smap, lb, ub, v_b + 3, [TurnDirection.NONE], rng), ub, v_b, v_b + 3.0, False,
              discretionary_lc=False, mandatory_side=side, mandatory_after_s=float(rng.uniform(0.3, 1.2)),
              lc_ahead_of=0, b_safe=brake + 1.5, lc_duration_s=float(rng.uniform(2.4, 3.4)),
              turns=[TurnDirection.NONE])
    specs.append(b)
    x_slow = x_b + v_b * float(rng.uniform(3.0, 4.0))
    v_slow = v_b * float(rng.uniform(0.7, 0.85))
    ls, us = pos(k_b, x_slow)
    specs.append(_spec(rng, _route(smap, ls, us, v_slow, [TurnDirection.NONE], rng), us, v_slow, v_slow, True,
                       discretionary_lc=False, turns=[TurnDirection.NONE]))
    return Design(InteractionKind.CUT_IN, False, specs, notes={"protect_m": x_slow - x_a + 10.0})


def _cut_in_junction(smap: SynthMap, rng: np.random.Generator) -> Design | None:
    """Before an intersection, B moves into A's lane ahead of A because it has to turn from there."""
    link = smap.links[int(rng.integers(0, len(smap.links)))]
    if link.length_m < 110.0:
        return None
    inter = smap.intersections[link.end]
    k_a = int(rng.integers(0, 2))
    turn_b = TurnDirection.LEFT if k_a == 0 else TurnDirection.RIGHT
    if _conn(inter, link, k_a, turn_b) < 0:
        return None
    d_stop = float(rng.uniform(55.0, 80.0))
    v_a = float(rng.uniform(8.0, 11.0))
    x_a = link.length_m - d_stop
    la, ua = _link_pos(smap, link, k_a, x_a)
    turns_a = [TurnDirection.NONE if _conn(inter, link, k_a, TurnDirection.NONE) >= 0 else turn_b]
    a = _spec(rng, _route(smap, la, ua, v_a + 2, turns_a, rng), ua, v_a, v_a + 2.0, False,
              discretionary_lc=False, turns=turns_a)
    len_b, _ = _car(rng, False)
    v_b = v_a + float(rng.uniform(1.0, 3.0))
    brake = float(rng.uniform(0.8, 3.0))
    x_b = x_a + 0.5 * (a.length + len_b) + _gap_for_decel(a, v_a, v_b, v_a + 2.0, brake)
    lb, ub = _link_pos(smap, link, 1 - k_a, x_b)
    side = 1 if k_a == 0 else -1
    b = _spec(rng, _route(smap, lb, ub, v_b + 2, [TurnDirection.NONE], rng), ub, v_b, v_b + 2.0, False,
              discretionary_lc=False, mandatory_side=side, mandatory_after_s=float(rng.uniform(0.2, 1.0)),
              lc_ahead_of=0, b_safe=brake + 1.5, lc_duration_s=float(rng.uniform(2.2, 3.0)),
              turns=[turn_b])
    return Design(InteractionKind.CUT_IN, True, [a, b], notes={"protect_m": 40.0})


def _highway_merge(smap: SynthMap, rng: np.random.Generator, yielding: bool) -> Design | None:
    """B comes up the on-ramp and merges into A's (rightmost) lane, before or behind A (``yielding``: behind)."""
    ramp = smap.ramps[int(rng.integers(0, len(smap.ramps)))]
    ramp_len = sum(smap.lengths_m[lid] for lid in ramp.ramp_lanes)
    # B: from the last part of the ramp to the start of the acceleration lane
    d_b = float(rng.uniform(-40.0, 10.0))  # distance to the acceleration lane's start (negative: on it)
    if d_b > 0:
        x = ramp_len - d_b
        lane_b, u_b = ramp.ramp_lanes[-1], 0.0
        for lid in ramp.ramp_lanes:
            if x < smap.lengths_m[lid]:
                lane_b, u_b = lid, x
                break
            x -= smap.lengths_m[lid]
    else:
        lane_b, u_b = ramp.aux_lanes[0], -d_b
    v_a = float(rng.uniform(22.0, 27.0))
    v_b = float(rng.uniform(19.0, 23.0)) if not yielding else v_a - float(rng.uniform(0.5, 3.0))
    v_des_b = float(rng.uniform(24.0, 28.0))
    len_a, _ = _car(rng, False)
    # A on the rightmost lane, timed to meet B at the acceleration lane
    main0 = ramp.main_lanes[0]
    seg_idx = smap.meta[main0].seg_index
    seg_len = smap.lengths_m[main0]
    x_b = seg_idx * seg_len - d_b  # B's position projected onto the highway (m from its start)
    if yielding:  # A level with B or a little ahead, and faster: B holds back and merges behind A
        x_a = x_b + float(rng.uniform(-3.0, 8.0))
    elif rng.random() < 0.7:  # A behind B: B merges in front of A, and A brakes
        probe = _spec(rng, [ramp.main_lanes[0]], 0.0, v_a, v_a + 2.0, False)
        x_a = x_b - 0.5 * (probe.length + 4.6) - _gap_for_decel(probe, v_a, v_b, v_a + 2.0,
                                                               float(rng.uniform(2.0, 3.5)))
    else:  # A about level: B lets A pass, then merges behind it
        x_a = x_b + float(rng.uniform(-4.0, 6.0))
    la, ua = _hw_pos(smap, ramp.carriageway, HIGHWAY_LANES - 1, x_a)
    a = _spec(rng, _route(smap, la, ua, v_a + 2, [], rng), ua, v_a, v_a + 2.0, False, discretionary_lc=False)
    b_lanes = extend_lanes(smap, [lane_b], u_b + v_des_b * 6.5 + 60.0, [], rng)
    b = _spec(rng, b_lanes, u_b, v_b, v_des_b, False, discretionary_lc=False,
              b_safe=float(rng.uniform(2.5, 4.0)), lc_duration_s=float(rng.uniform(2.5, 3.5)),
              a_max=float(rng.uniform(2.0, 2.6)),
              yield_to=0 if yielding else -1, lc_behind_of=0 if yielding else -1)
    kind = InteractionKind.YIELD if yielding else InteractionKind.MERGE
    return Design(kind, False, [a, b], notes={"protect_m": 30.0})


def _junction_conflict(smap: SynthMap, rng: np.random.Generator, kind: InteractionKind) -> Design | None:
    """A goes straight through an intersection; B crosses, merges into or turns left across A's path."""
    options = _junction_options(smap, kind)
    if not options:
        return None
    link_a, k_a, c_a, link_b, k_b, turn_b, c_b = options[int(rng.integers(0, len(options)))]
    rel = smap.relations(c_a)[c_b]
    v_a = float(rng.uniform(9.0, 13.0))
    # times at which A's and B's fronts would reach the conflict zone, undisturbed
    if kind is InteractionKind.YIELD:
        t_a = float(rng.uniform(1.5, 3.2))
        t_b = t_a + float(rng.uniform(-1.5, 0.8))
    elif rng.random() < 0.5:  # left turn, merge: A passes first and B goes right after ...
        t_a = float(rng.uniform(1.0, 2.5))
        t_b = t_a + float(rng.uniform(-0.5, 1.0))
    else:  # ... or B takes the gap in front of a distant A, which may have to slow down
        t_b = float(rng.uniform(0.5, 1.5))
        t_a = t_b + float(rng.uniform(5.5, 8.0))
    v_b = float(rng.uniform(6.0, 10.0))
    turns_a, turns_b = [TurnDirection.NONE], [turn_b]
    placed_a = _place_before(smap, link_a, k_a, turns_a, rng, v_a, v_a + 1.5, c_a, rel.a0, t_a)
    placed_b = _place_before(smap, link_b, k_b, turns_b, rng, v_b, v_b + 2.0, c_b, rel.b0, max(t_b, 0.3))
    if placed_a is None or placed_b is None:
        return None
    a = _spec(rng, placed_a[0], placed_a[1], v_a, v_a + 1.5, False, discretionary_lc=False, turns=turns_a)
    b = _spec(rng, placed_b[0], placed_b[1], v_b, v_b + 2.0, False, discretionary_lc=False, turns=turns_b,
              crit_gap_s=float(rng.uniform(4.5, 6.0) if kind is InteractionKind.YIELD else rng.uniform(3.8, 5.0)))
    sa = _arc_of(smap, a.lanes, c_a)
    sb = _arc_of(smap, b.lanes, c_b)
    return Design(kind, True, [a, b], conflict_a=(sa + rel.a0, sa + rel.a1), conflict_b=(sb + rel.b0, sb + rel.b1),
                  b_connector=c_b, notes={"protect_m": 25.0})


def _place_before(
    smap: SynthMap, link: Link, k: int, turns: list[TurnDirection], rng: np.random.Generator, v: float, v_des: float,
    connector: int, zone_offset_m: float, t_target_s: float,
) -> tuple[list[int], float] | None:
    """Start a vehicle on lane ``k`` of ``link`` so that, at speed ``v`` slowed by curves, its front
    reaches ``zone_offset_m`` into ``connector`` after about ``t_target_s``; (lanes, s0) or None."""
    first = link.lanes[k][0]
    lanes = extend_lanes(smap, link.lanes[k], link.length_m + v_des * 6.5 + 80.0, turns, rng)
    if connector not in lanes:
        return None
    route = build_route(smap, lanes)
    s_zone = _arc_of(smap, lanes, connector) + zone_offset_m - 2.5
    grid = np.arange(route.v_env.shape[0]) * ROUTE_DS_M
    speed = np.minimum(v, route.v_env)
    t_cum = np.concatenate([[0.0], np.cumsum(ROUTE_DS_M / np.maximum(speed[:-1], 0.5))])
    t_zone = float(np.interp(s_zone, grid, t_cum))
    s0 = float(np.interp(t_zone - t_target_s, t_cum, grid))
    s0 = min(max(s0, 2.0), link.length_m - 3.0)
    # drop the lanes behind the start
    while len(lanes) > 1 and smap.lengths_m[lanes[0]] <= s0 and lanes[0] != connector:
        s0 -= smap.lengths_m[lanes[0]]
        lanes = lanes[1:]
    if lanes[0] == first and s0 < 0:
        return None
    return lanes, s0


_JunctionOption = tuple[Link, int, int, Link, int, TurnDirection, int]


def _junction_options(smap: SynthMap, kind: InteractionKind) -> list[_JunctionOption]:
    """Every (A's link, lane, straight connector, B's link, lane, turn, connector) that makes ``kind``."""
    cache: dict[InteractionKind, list[_JunctionOption]] = getattr(smap, "_junction_options_cache", {})
    if kind in cache:
        return cache[kind]
    out = []
    for inter_idx, inter in enumerate(smap.intersections):
        incoming = _incoming(smap, inter_idx)
        for arm_a, link_a in sorted(incoming.items()):
            if kind is InteractionKind.YIELD and arm_a % 2 != inter.major_axis:
                continue
            for k_a in range(2):
                c_a = _conn(inter, link_a, k_a, TurnDirection.NONE)
                if c_a < 0:
                    continue
                rels = smap.relations(c_a)
                for arm_b, link_b in sorted(incoming.items()):
                    if arm_b == arm_a:
                        continue
                    for k_b in range(2):
                        conns = inter.connectors.get(link_b.lanes[k_b][-1], {})
                        for turn, c_b in sorted(conns.items(), key=lambda t: t[0].value):
                            rel = rels.get(c_b)
                            if rel is None:
                                continue
                            if kind is InteractionKind.LEFT_TURN:
                                ok = turn is TurnDirection.LEFT and (arm_b - arm_a) % 4 == 2 and rel.kind == "cross"
                            elif kind is InteractionKind.MERGE:
                                ok = rel.kind == "merge"
                            else:
                                ok = rel.kind in ("cross", "merge") and not rel.a_yields
                            if ok:
                                out.append((link_a, k_a, c_a, link_b, k_b, turn, c_b))
    cache[kind] = out
    smap._junction_options_cache = cache  # type: ignore[attr-defined]
    return out


def _arc_of(smap: SynthMap, lanes: list[int], lane: int) -> float:
    return float(sum(smap.lengths_m[lid] for lid in lanes[: lanes.index(lane)]))


# ---------------------------------------------------------------------------- background
_SPAWN_KINDS: Final = frozenset({LaneKind.STREET, LaneKind.HIGHWAY, LaneKind.RAMP, LaneKind.AUX})


def _add_background(smap: SynthMap, design: Design, rng: np.random.Generator) -> None:
    """Random traffic on the lanes around A and B, spaced so nobody starts inside another's gap.

    Nothing spawns on A's or B's path from 12 m behind to ``protect_m`` ahead, so the designed
    interaction is not blocked from the start.
    """
    specs = design.specs
    table = _lane_table(smap)
    accepted_xy, accepted_h, accepted_v, accepted_len = [], [], [], []
    protect = []
    for k, sp in enumerate(specs):
        route = cached_route(smap, tuple(sp.lanes))
        i0 = int(sp.s0 / ROUTE_DS_M)
        accepted_xy.append(route.xy[min(i0, len(route.xy) - 1)])
        accepted_h.append(float(route.heading[min(i0, len(route.xy) - 1)]))
        accepted_v.append(sp.v0)
        accepted_len.append(sp.length)
        if k < 2:
            lo = max(i0 - 12, 0)
            hi = min(i0 + int(design.notes.get("protect_m", 30.0)), len(route.xy))
            protect.append(route.xy[lo:hi:3])
    protect_xy = np.concatenate(protect)
    center = 0.5 * (accepted_xy[0] + accepted_xy[1])
    near = _spawn_lanes(smap, center)
    if near.size == 0:
        return
    highway = smap.meta[specs[0].lanes[0]].kind is LaneKind.HIGHWAY
    target = int(rng.integers(4, 15))
    m = 4 * target
    lanes = near[rng.integers(0, near.size, m)]
    lengths = np.array([smap.lengths_m[int(lid)] for lid in lanes])
    u = rng.uniform(0.0, 1.0, m) * lengths
    idx = table.offset[np.searchsorted(table.lane_ids, lanes)] + np.minimum(u / ROUTE_DS_M, lengths - 0.5).astype(
        np.int64)
    pts, hdg = table.xy[idx], table.heading[idx]
    v_des = rng.uniform(24.0, 31.0, m) if highway else rng.uniform(10.0, 14.0, m)
    v0 = v_des * rng.uniform(0.65, 1.0, m)
    keep = np.hypot(*(pts - center).T) <= 100.0
    keep &= np.sqrt(((pts[:, None, :] - protect_xy[None]) ** 2).sum(-1)).min(axis=1) >= 7.0
    draws = rng.random((m, 6))
    added = 0
    for c in np.flatnonzero(keep).tolist():
        if added >= target:
            break
        p, h = pts[c], float(hdg[c])
        length, width = _car_from(draws[c, 0], draws[c, 1], draws[c, 2], True)
        vd = float(v_des[c])
        lane = int(lanes[c])
        if smap.meta[lane].kind is LaneKind.RAMP:
            vd = min(vd, 22.0)
        v_start = min(float(v0[c]), vd)
        rel = np.asarray(accepted_xy) - p
        t_dir = np.array([math.cos(h), math.sin(h)])
        lon = rel @ t_dir
        lat = rel[:, 1] * t_dir[0] - rel[:, 0] * t_dir[1]
        same_dir = (np.abs(lat) < 2.8) & (np.cos(np.asarray(accepted_h) - h) > 0.5)
        need = 0.5 * (length + np.asarray(accepted_len)) + 3.0 + 1.1 * np.where(lon > 0, v_start,
                                                                                  np.asarray(accepted_v))
        if (same_dir & (np.abs(lon) < need)).any():
            continue
        if (~same_dir & (np.hypot(lon, lat) < 0.5 * (length + np.asarray(accepted_len)) + 2.0)).any():
            continue
        turns = [TurnDirection.NONE if r < 0.6 else (TurnDirection.LEFT if r < 0.8 else TurnDirection.RIGHT)
                 for r in draws[c, 3:6]]
        exits = bool(draws[c, 0] < 0.2)
        route_lanes = _route(smap, lane, float(u[c]), vd, turns, rng, exits)
        sp = _spec(rng, route_lanes, float(u[c]), v_start, vd, True, turns=turns, take_exits=exits)
        sp.length, sp.width = length, width
        specs.append(sp)
        accepted_xy.append(p)
        accepted_h.append(h)
        accepted_v.append(v_start)
        accepted_len.append(length)
        added += 1


_SPAWN_CELL_M: Final = 40.0


def _spawn_lanes(smap: SynthMap, center: NDArrayF64) -> np.ndarray:
    """Sorted ids of spawnable lanes near ``center`` (cached per 40 m cell; covers 100 m around it)."""
    cache: dict[tuple[int, int], np.ndarray] | None = getattr(smap, "_spawn_cache", None)
    if cache is None:
        cache = {}
        smap._spawn_cache = cache  # type: ignore[attr-defined]
    key = (int(center[0] // _SPAWN_CELL_M), int(center[1] // _SPAWN_CELL_M))
    lanes = cache.get(key)
    if lanes is None:
        mid = (np.asarray(key, dtype=np.float64) + 0.5) * _SPAWN_CELL_M
        lanes = np.array(sorted(c.lane_id for c in smap.graph.lanes_near(mid, 100.0 + _SPAWN_CELL_M)
                                if smap.meta[c.lane_id].kind in _SPAWN_KINDS), dtype=np.int64)
        cache[key] = lanes
    return lanes


@dataclass(frozen=True)
class _LaneTable:
    """Every lane's centreline sampled each metre, concatenated (for fast spawn-point lookups)."""

    lane_ids: np.ndarray
    offset: np.ndarray
    xy: NDArrayF64
    heading: NDArrayF64


def _lane_table(smap: SynthMap) -> _LaneTable:
    table: _LaneTable | None = getattr(smap, "_lane_table", None)
    if table is None:
        ids = np.array(smap.graph.lane_ids, dtype=np.int64)
        xys, hs, offs = [], [], []
        total = 0
        for lid in ids.tolist():
            route = build_route(smap, [lid])
            offs.append(total)
            xys.append(route.xy)
            hs.append(route.heading)
            total += len(route.xy)
        table = _LaneTable(ids, np.asarray(offs, dtype=np.int64), np.concatenate(xys), np.concatenate(hs))
        smap._lane_table = table  # type: ignore[attr-defined]
    return table


# ---------------------------------------------------------------------------- checks
def is_junction(smap: SynthMap, result: SimResult) -> bool:
    """A or B on an intersection lane, or on the segment before a stop line, at some step."""
    lanes = np.unique(result.lane[:2])
    return any(smap.meta[int(lid)].intersection >= 0 for lid in lanes)


def _same_lane(smap: SynthMap, la: int, lb: int) -> bool:
    if la == lb:
        return True
    ma, mb = smap.meta[la], smap.meta[lb]
    return (ma.kind is mb.kind and ma.kind in (LaneKind.STREET, LaneKind.HIGHWAY) and ma.road == mb.road
            and ma.lane_index == mb.lane_index)


def _lateral_to_lane(smap: SynthMap, xy: NDArrayF64, lane: int) -> float:
    cl = smap.lane(lane).centerline
    a, b = cl[:-1], cl[1:]
    ab = b - a
    t = np.clip(((xy - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    return float(np.sqrt(((a + t[:, None] * ab - xy) ** 2).sum(1)).min())


def interaction_ok(smap: SynthMap, design: Design, result: SimResult) -> bool:
    """Did the designed interaction happen? (The same criteria as the tests.)"""
    kind = design.kind
    lane_a_end = int(result.lane[0, -1])
    lane_b_end = int(result.lane[1, -1])
    heading_a = result.heading[0, -1]
    ahead = float((result.xy[1, -1] - result.xy[0, -1]) @ np.array([math.cos(heading_a), math.sin(heading_a)]))
    if kind is InteractionKind.CUT_IN:
        step = int(result.lc_start_step[1])
        if step < 0 or not _same_lane(smap, lane_a_end, lane_b_end) or ahead <= 0:
            return False
        if _lateral_to_lane(smap, result.xy[1, -1], lane_b_end) > 1.5:
            return False
        return bool(result.accel[0, step:].min() < -0.3)
    if not design.junction:  # highway merge / yield
        start_kind = smap.meta[int(result.lane[1, 0])].kind
        end_kind = smap.meta[lane_b_end].kind
        if start_kind not in (LaneKind.RAMP, LaneKind.AUX) or end_kind is not LaneKind.HIGHWAY:
            return False
        if _lateral_to_lane(smap, result.xy[1, -1], lane_b_end) > 1.5:
            return False
        if kind is InteractionKind.YIELD:
            return ahead < 0 and bool(result.accel[1].min() < -0.3)
        step = max(int(result.lc_start_step[1]), 0)
        if np.hypot(*(result.xy[0, step] - result.xy[1, step])) > 50.0:
            return False
        return ahead < 0 or bool(result.accel[0, step:].min() < -0.2)  # B behind A, or A reacts
    if design.conflict_a is None or design.conflict_b is None:
        return False
    a_done = first_step(result.s[0] - 0.5 * design.specs[0].length > design.conflict_a[1])
    b_in = first_step(result.s[1] + 0.5 * design.specs[1].length > design.conflict_b[0])
    if kind is InteractionKind.YIELD:
        slowed = result.speed[1].min() < 0.8 * result.speed[1, 0] or result.accel[1].min() < -1.0
        return a_done >= 0 and (b_in < 0 or b_in > a_done) and bool(slowed)
    entered = bool((result.lane[1] == design.b_connector).any())
    if kind is InteractionKind.LEFT_TURN:
        return entered and (a_done >= 0 or b_in >= 0)
    # junction merge: B turns into the lane A takes, and one of them reaches the merge zone
    return entered and (a_done >= 0 or b_in >= 0)


def first_step(mask: np.ndarray) -> int:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else -1

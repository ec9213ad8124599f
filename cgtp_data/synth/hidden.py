"""Hidden-intention scenes: B decides *after* the observation window whether it goes.

In the classic kinds (``scenarios``) B's manoeuvre is already under way at the last observed step,
so the two histories fix the joint future. Here the same four interactions are built around a
decision that falls at ``decision_step`` >= ``T_OBS - 1 + MIN_DECISION_DELAY_STEPS``:

- Until the decision B is *undecided* (``VehicleSpec.hold_until_s``): it changes no lane and commits
  at no conflict zone; at a junction it approaches its yield line as if the gap were refused.
- At the decision B **goes** (cuts in, merges ahead of A, takes the conflict zone before A) or
  **does not** (keeps its lane, lets A pass and merges behind, waits). A is coupled to B: it brakes
  or gives way only when B goes. A keeping its speed while B goes would be a collision.
- Both branches are simulated, from the same state and the same random stream, as two scenes of one
  batch. They are identical up to and including the decision step (checked), each must pass its own
  check, and A's and B's endpoints must differ between them by at least ``MIN_MODE_SEPARATION_M``.
  The two branches are the scene's two **joint modes**; their endpoints go into the sidecar.
- The decision is drawn with the design's stated probability ``p = P(B goes)``, from a random stream
  of its own, so it is independent of everything else given ``p``::

      p = clip(sigmoid(OBSERVABLE_WEIGHT * z + u), P_MIN, P_MAX)

  ``z`` in [-1, 1] is the room B has, which the observed state shows (the gap A would have to brake
  for, the time until A reaches the conflict zone, B's lead over A at the merge), and ``u`` ~ U(-1, 1)
  is B's temperament, which nothing in the scene shows. So the outcome is partly, not fully,
  predictable, and no predictor can know more than ``p``.

Modes are indexed 0 = B does not go, 1 = B goes; :data:`JOINT_MODES` names them per kind.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Final

import numpy as np

from cgtp_data.maps.lane_graph import TurnDirection
from cgtp_data.synth.road_network import HIGHWAY_LANES, LaneKind, Link, SynthMap
from cgtp_data.synth.routes import extend_lanes
from cgtp_data.synth.scenarios import (
    Design,
    HiddenIntention,
    InteractionKind,
    SideBySideRanges,
    _add_background,
    _arc_of,
    _car,
    _conn,
    _gap_for_decel,
    _hw_pos,
    _junction_options,
    _JunctionOption,
    _lateral_to_lane,
    _link_pos,
    _place_before,
    _route,
    _same_lane,
    _spec,
    first_step,
    is_junction,
    side_by_side,
)
from cgtp_data.synth.simulator import DT_S, MOBIL_EVERY, SimResult, VehicleSpec
from cgtp_data.types import NDArrayF64

T_OBS_STEPS: Final = 20
"""Observed steps of a scene (the last observed step is ``T_OBS_STEPS - 1``)."""
MIN_DECISION_DELAY_STEPS: Final = 3
"""The decision comes at least 0.3 s after the last observed step."""
LANE_CHANGE_DECISION_STEP: Final = 25
"""Cut-in and highway-merge decisions: 2.5 s (lane changes are checked every ``MOBIL_EVERY`` steps)."""
JUNCTION_DECISION_STEPS: Final = (22, 24)
"""Junction decisions: a step drawn uniformly in [22, 24] (2.2 to 2.4 s)."""
OBSERVABLE_WEIGHT: Final = 1.5
P_MIN: Final = 0.1
P_MAX: Final = 0.9
MIN_MODE_SEPARATION_M: Final = 2.0
"""A's and B's endpoints must each differ by at least this between the two branches."""
A_BRAKES_MPS2: Final = -0.5
"""A "brakes" when its acceleration after the decision falls below this (checked when B goes) ..."""
A_REACTION_MPS2: Final = 0.5
"""A brakes at least this much harder (m/s^2, minimum acceleration after the decision) when B goes."""
A_KEEPS_GOING_MPS2: Final = -1.0
"""... and "keeps going" when it stays above this (checked when B does not go: A may ease off a little
before a junction, but does not brake)."""

JOINT_MODES: Final[dict[InteractionKind, tuple[str, str]]] = {
    InteractionKind.CUT_IN: ("b-keeps-lane", "b-cuts-in"),
    InteractionKind.MERGE: ("b-merges-behind", "b-merges-ahead"),
    InteractionKind.YIELD: ("b-yields", "b-goes-first"),
    InteractionKind.LEFT_TURN: ("b-waits", "b-turns-first"),
}
"""Per kind, the labels of joint mode 0 (B does not go; A keeps going) and 1 (B goes; A gives way)."""

assert LANE_CHANGE_DECISION_STEP % MOBIL_EVERY == 0
assert min(LANE_CHANGE_DECISION_STEP, JUNCTION_DECISION_STEPS[0]) >= T_OBS_STEPS - 1 + MIN_DECISION_DELAY_STEPS


def decision_probability(observable: float, trait: float) -> float:
    """P(B goes) = clip(sigmoid(OBSERVABLE_WEIGHT * observable + trait), P_MIN, P_MAX)."""
    logit = OBSERVABLE_WEIGHT * observable + trait
    return float(min(max(1.0 / (1.0 + math.exp(-logit)), P_MIN), P_MAX))


def joint_mode_label(kind: InteractionKind, goes: bool) -> str:
    """The name of the joint mode where B goes (``goes``) or does not."""
    return JOINT_MODES[kind][int(goes)]


def _intention(rng: np.random.Generator, decision_step: int, observable: float) -> HiddenIntention:
    z = float(min(max(observable, -1.0), 1.0))
    trait = float(rng.uniform(-1.0, 1.0))
    return HiddenIntention(decision_step, decision_probability(z, trait), z, trait)


def _hold_s(decision_step: int) -> float:
    """``hold_until_s`` that lets B act first at ``decision_step`` (half a step early: no float ties)."""
    return (decision_step - 0.5) * DT_S


# ---------------------------------------------------------------------------- designs
def design_hidden_scene(smap: SynthMap, kind: InteractionKind, junction: bool,
                        rng: np.random.Generator) -> Design | None:
    """One random hidden-intention design of ``kind``; None when this draw does not fit the map.

    The returned design's specs are B's undecided behaviour; :func:`branch_specs` gives each branch.
    """
    if kind is InteractionKind.CUT_IN:
        d = _cut_in_junction(smap, rng) if junction else _cut_in_road(smap, rng)
    elif junction:
        d = _junction_conflict(smap, rng, kind)
    elif kind is InteractionKind.LEFT_TURN:
        return None
    else:
        d = _highway_merge(smap, rng, kind)
    if d is None:
        return None
    _add_background(smap, d, rng)
    if junction and kind is not InteractionKind.CUT_IN:
        _clear_intersection(smap, d)
    return d


def _clear_intersection(smap: SynthMap, design: Design) -> None:
    """Drop the background vehicles whose route enters the pair's intersection: B's decision is about A alone."""
    inter = smap.meta[design.b_connector].intersection
    keep = [sp for sp in design.specs[2:] if not any(smap.meta[lid].intersection == inter for lid in sp.lanes)]
    design.specs[2:] = keep


_CUT_IN_PLACE: Final = SideBySideRanges(
    highway_end_margin_m=500.0, highway_v_a=(20.0, 27.0), highway_v_extra=(0.0, 2.0),
    link_min_length_m=170.0, link_x_a=(3.0, 10.0), link_v_a=(8.0, 12.0), link_v_extra=(0.5, 2.0),
)


def _cut_in_road(smap: SynthMap, rng: np.random.Generator) -> Design | None:
    """B, beside A and a little ahead, comes up behind a slow car; at the decision it cuts in or stays."""
    k_d = LANE_CHANGE_DECISION_STEP
    t_d = k_d * DT_S
    place = side_by_side(smap, rng, _CUT_IN_PLACE)
    if place is None:
        return None
    k_a, k_b, x_a, v_a, v_des_a, pos = (place.k_a, place.k_b, place.x_a_m, place.v_a_mps, place.v_des_a_mps,
                                        place.pos)
    la, ua = pos(k_a, x_a)
    a = _spec(rng, _route(smap, la, ua, v_des_a, [TurnDirection.NONE], rng), ua, v_a, v_des_a, False,
              discretionary_lc=False, turns=[TurnDirection.NONE])
    len_b, _ = _car(rng, False)
    v_b = v_a + float(rng.uniform(-1.5, 1.0))
    brake = float(rng.uniform(1.5, 3.5))  # how hard A would brake if B cut in at the decision
    gap_d = _gap_for_decel(a, v_a, v_b, v_des_a, brake)
    x_b = x_a + 0.5 * (a.length + len_b) + gap_d + max(v_a - v_b, 0.0) * t_d
    lb, ub = pos(k_b, x_b)
    side = 1 if k_a < k_b else -1  # lane k grows to the right
    b = _spec(rng, _route(smap, lb, ub, v_b + 3, [TurnDirection.NONE], rng), ub, v_b, v_b + 3.0, False,
              discretionary_lc=False, mandatory_side=side, mandatory_after_s=_hold_s(k_d), lc_ahead_of=0,
              b_safe=brake + 2.0, lc_duration_s=float(rng.uniform(2.2, 3.0)), turns=[TurnDirection.NONE],
              hold_until_s=_hold_s(k_d))
    x_slow = x_b + v_b * float(rng.uniform(4.5, 6.0))
    v_slow = v_b * float(rng.uniform(0.7, 0.85))
    ls, us = pos(k_b, x_slow)
    slow = _spec(rng, _route(smap, ls, us, v_slow, [TurnDirection.NONE], rng), us, v_slow, v_slow, True,
                 discretionary_lc=False, turns=[TurnDirection.NONE])
    hidden = _intention(rng, k_d, (2.5 - brake) / 1.0)
    return Design(InteractionKind.CUT_IN, False, [a, b, slow], notes={"protect_m": x_slow - x_a + 10.0, "side": side},
                  hidden=hidden)


def _cut_in_junction(smap: SynthMap, rng: np.random.Generator) -> Design | None:
    """Before an intersection, B must turn from A's lane: at the decision it cuts in ahead of A, or
    gives up the turn and goes straight on in its own lane. B decides just before the last point
    where a lane change may start (``v T_lc + 8`` m, at least 25 m, before the stop line)."""
    k_d = LANE_CHANGE_DECISION_STEP
    t_d = k_d * DT_S
    options = _cut_in_junction_options(smap)
    link, k_a = options[int(rng.integers(0, len(options)))]
    turn_b = TurnDirection.LEFT if k_a == 0 else TurnDirection.RIGHT
    v_a = float(rng.uniform(8.0, 11.0))
    v_b = v_a + float(rng.uniform(-1.5, 1.0))
    lc_duration = float(rng.uniform(2.0, 2.6))
    # B's distance to the stop line at the decision: just beyond the last point a change may start
    d_b = max(25.0, (v_b + 1.0) * lc_duration + 8.0) + float(rng.uniform(3.0, 12.0))
    x_b = link.length_m - d_b - v_b * t_d
    len_b, _ = _car(rng, False)
    turns_a = [TurnDirection.NONE]
    probe = _spec(rng, [link.lanes[k_a][0]], 0.0, v_a, v_a + 2.0, False, discretionary_lc=False, turns=turns_a)
    brake = float(rng.uniform(1.5, 3.5))
    gap_d = _gap_for_decel(probe, v_a, v_b, v_a + 2.0, brake)
    x_a = x_b - 0.5 * (probe.length + len_b) - gap_d - max(v_a - v_b, 0.0) * t_d
    if x_a < 2.0:
        return None
    la, ua = _link_pos(smap, link, k_a, x_a)
    a = replace(probe, lanes=_route(smap, la, ua, v_a + 2, turns_a, rng), s0=ua)
    lb, ub = _link_pos(smap, link, 1 - k_a, x_b)
    side = 1 if k_a == 0 else -1
    b = _spec(rng, _route(smap, lb, ub, v_b + 1, [TurnDirection.NONE], rng), ub, v_b, v_b + 1.0, False,
              discretionary_lc=False, mandatory_side=side, mandatory_after_s=_hold_s(k_d), lc_ahead_of=0,
              b_safe=brake + 3.0, lc_duration_s=lc_duration, turns=[turn_b], hold_until_s=_hold_s(k_d))
    b.length = len_b
    hidden = _intention(rng, k_d, (2.5 - brake) / 1.0)
    return Design(InteractionKind.CUT_IN, True, [a, b], notes={"protect_m": 45.0, "side": side}, hidden=hidden)


def _cut_in_junction_options(smap: SynthMap) -> list[tuple[Link, int]]:
    """(link, A's lane) pairs where B, in the other lane, may turn from A's lane or go straight on."""
    cached: list[tuple[Link, int]] | None = getattr(smap, "_hidden_cut_in_options", None)
    if cached is None:
        cached = []
        for link in smap.links:
            inter = smap.intersections[link.end]
            for k_a in range(2):
                turn_b = TurnDirection.LEFT if k_a == 0 else TurnDirection.RIGHT
                if _conn(inter, link, k_a, turn_b) >= 0 and _conn(inter, link, 1 - k_a, TurnDirection.NONE) >= 0 \
                        and _conn(inter, link, k_a, TurnDirection.NONE) >= 0:
                    cached.append((link, k_a))
        smap._hidden_cut_in_options = cached  # type: ignore[attr-defined]
    return cached


def _aux_pos(smap: SynthMap, aux_lanes: list[int], x: float) -> tuple[int, float]:
    """(lane, arc length in it) at ``x`` metres from the start of the acceleration lane."""
    for lid in aux_lanes:
        length = smap.lengths_m[lid]
        if x < length or lid == aux_lanes[-1]:
            return lid, min(max(x, 0.0), length)
        x -= length
    raise AssertionError("unreachable")


def _highway_merge(smap: SynthMap, rng: np.random.Generator, kind: InteractionKind) -> Design | None:
    """B on the acceleration lane, ahead of a faster A in the rightmost lane: at the decision B merges
    in front of A (A brakes to let it in), or stays on the acceleration lane, slows down and lets A pass.

    ``merge`` and ``yield`` differ only in the gap B has in front of A, hence in how likely B goes.
    """
    k_d = LANE_CHANGE_DECISION_STEP
    t_d = k_d * DT_S
    ramp = smap.ramps[int(rng.integers(0, len(smap.ramps)))]
    u_b = float(rng.uniform(0.0, 20.0))  # B's start along the acceleration lane
    lane_b, ub = _aux_pos(smap, ramp.aux_lanes, u_b)
    v_b = float(rng.uniform(18.0, 21.0))
    v_des_b = v_b + float(rng.uniform(4.0, 7.0))
    v_a = v_b + float(rng.uniform(2.5, 5.0))
    lo, hi = (3.0, 4.4) if kind is InteractionKind.YIELD else (2.0, 4.0)
    brake = float(rng.uniform(lo, hi))  # how hard A would brake if B merged in front of it at the decision
    main0 = ramp.main_lanes[0]
    x_b = smap.meta[main0].seg_index * smap.lengths_m[main0] + u_b  # B projected onto the highway
    probe = _spec(rng, [main0], 0.0, v_a, v_a + 1.0, False)
    len_b, _ = _car(rng, False)
    gap_d = _gap_for_decel(probe, v_a, v_b, v_a + 1.0, brake)
    x_a = x_b - 0.5 * (probe.length + len_b) - gap_d - (v_a - v_b) * t_d
    la, ua = _hw_pos(smap, ramp.carriageway, HIGHWAY_LANES - 1, x_a)
    a = replace(probe, lanes=_route(smap, la, ua, v_a + 1, [], rng), s0=ua, discretionary_lc=False)
    b_lanes = extend_lanes(smap, [lane_b], ub + v_des_b * 6.5 + 60.0, [], rng)
    b = _spec(rng, b_lanes, ub, v_b, v_des_b, False, discretionary_lc=False,
              b_safe=float(rng.uniform(3.0, 4.0)), lc_duration_s=float(rng.uniform(2.2, 3.0)),
              a_max=float(rng.uniform(1.8, 2.4)), lc_ahead_of=0, hold_until_s=_hold_s(k_d))
    b.length = len_b
    hidden = _intention(rng, k_d, (0.5 * (lo + hi) - brake) / (0.5 * (hi - lo)))
    return Design(kind, False, [a, b], notes={"protect_m": 35.0}, hidden=hidden)


def _yielding_options(smap: SynthMap, kind: InteractionKind) -> list[_JunctionOption]:
    """The junction options of ``kind`` where B must give way to A (so that going is B's decision)."""
    cache: dict[InteractionKind, list[_JunctionOption]] = getattr(smap, "_hidden_options_cache", {})
    if kind not in cache:
        cache[kind] = [o for o in _junction_options(smap, kind) if not smap.relations(o[2])[o[6]].a_yields
                       and smap.relations(o[6])[o[2]].a_yields]
        smap._hidden_options_cache = cache  # type: ignore[attr-defined]
    return cache[kind]


def _junction_conflict(smap: SynthMap, rng: np.random.Generator, kind: InteractionKind) -> Design | None:
    """A goes straight through an intersection; B, who must give way, reaches its yield line about
    when it decides, with A 1.9 to 2.4 s from the conflict zone: B goes first (A brakes) or waits."""
    options = _yielding_options(smap, kind)
    if not options:
        return None
    link_a, k_a, c_a, link_b, k_b, turn_b, c_b = options[int(rng.integers(0, len(options)))]
    rel = smap.relations(c_a)[c_b]
    k_d = int(rng.integers(JUNCTION_DECISION_STEPS[0], JUNCTION_DECISION_STEPS[1] + 1))
    t_d = k_d * DT_S
    v_a = float(rng.uniform(9.0, 13.0))
    v_b = float(rng.uniform(6.0, 10.0))
    margin = float(rng.uniform(1.9, 2.4))  # A's time to the zone after the decision, undisturbed
    t_a = t_d + margin
    t_b = t_d + float(rng.uniform(0.3, 1.0))  # B would reach the zone soon after deciding, undisturbed
    turns_a, turns_b = [TurnDirection.NONE], [turn_b]
    placed_a = _place_before(smap, link_a, k_a, turns_a, rng, v_a, v_a + 1.5, c_a, rel.a0, t_a)
    placed_b = _place_before(smap, link_b, k_b, turns_b, rng, v_b, v_b + 2.0, c_b, rel.b0, t_b)
    if placed_a is None or placed_b is None:
        return None
    a = _spec(rng, placed_a[0], placed_a[1], v_a, v_a + 1.5, False, discretionary_lc=False, turns=turns_a)
    b = _spec(rng, placed_b[0], placed_b[1], v_b, v_b + 2.0, False, discretionary_lc=False, turns=turns_b,
              crit_gap_s=float(rng.uniform(4.0, 5.0)), hold_until_s=_hold_s(k_d))
    sa = _arc_of(smap, a.lanes, c_a)
    sb = _arc_of(smap, b.lanes, c_b)
    hidden = _intention(rng, k_d, (margin - 2.15) / 0.25)
    return Design(kind, True, [a, b], conflict_a=(sa + rel.a0, sa + rel.a1), conflict_b=(sb + rel.b0, sb + rel.b1),
                  b_connector=c_b, notes={"protect_m": 25.0}, hidden=hidden)


# ---------------------------------------------------------------------------- branches
def branch_specs(design: Design, goes: bool) -> list[VehicleSpec]:
    """The vehicle specs of one branch: B (index 1) decided to go (``goes``) or not; others shared."""
    if design.hidden is None:
        raise ValueError("branch_specs: not a hidden-intention design")
    b = design.specs[1]
    if design.kind is InteractionKind.CUT_IN:
        b = b if goes else replace(b, mandatory_side=0)
    elif not design.junction:  # highway merge: ahead of A, or behind it
        b = b if goes else replace(b, lc_ahead_of=-1, lc_behind_of=0, yield_to=0, wait_for=0)
    else:
        b = replace(b, go_before=0) if goes else replace(b, wait_for=0)
    return [design.specs[0], b, *design.specs[2:]]


def branch_ok(smap: SynthMap, design: Design, result: SimResult, goes: bool) -> bool:
    """Did this branch do what its decision says? (The same criteria as the tests.)"""
    hidden = design.hidden
    if hidden is None:
        raise ValueError("branch_ok: not a hidden-intention design")
    k = hidden.decision_step
    a_min_after = float(result.accel[0, k:].min())
    lane_a_end, lane_b_end = int(result.lane[0, -1]), int(result.lane[1, -1])
    heading_a = result.heading[0, -1]
    ahead = float((result.xy[1, -1] - result.xy[0, -1]) @ np.array([math.cos(heading_a), math.sin(heading_a)]))
    lc = int(result.lc_start_step[1])
    if not goes and a_min_after < A_KEEPS_GOING_MPS2:
        return False  # A gives way only when B goes
    if design.kind is InteractionKind.CUT_IN:
        if not goes:
            return lc < 0 and not _same_lane(smap, lane_a_end, lane_b_end)
        if lc < k or not _same_lane(smap, lane_a_end, lane_b_end) or ahead <= 0:
            return False
        return _lateral_to_lane(smap, result.xy[1, -1], lane_b_end) < 1.5 and a_min_after < A_BRAKES_MPS2
    if not design.junction:  # highway merge: B ends behind A, or ahead of A with A braking for it
        if 0 <= lc < k or smap.meta[lane_b_end].kind not in (LaneKind.AUX, LaneKind.TAPER, LaneKind.HIGHWAY):
            return False
        if not goes:
            return lc < 0 or ahead < 0
        return lc >= 0 and ahead > 0 and a_min_after < A_BRAKES_MPS2
    if design.conflict_a is None or design.conflict_b is None:
        return False
    a_in = first_step(result.s[0] + 0.5 * design.specs[0].length > design.conflict_a[0])
    a_done = first_step(result.s[0] - 0.5 * design.specs[0].length > design.conflict_a[1])
    b_in = first_step(result.s[1] + 0.5 * design.specs[1].length > design.conflict_b[0])
    if b_in >= 0 and b_in <= k or a_in >= 0 and a_in <= k:
        return False  # nobody may be in the zone before the decision
    if not goes:  # B waits: it does not enter the zone before A has left it (A may not reach it in time)
        return b_in < 0 or 0 <= a_done < b_in
    if design.kind is not InteractionKind.YIELD and not bool((result.lane[1] == design.b_connector).any()):
        return False
    return b_in >= 0 and (a_in < 0 or a_in > b_in) and a_min_after < A_BRAKES_MPS2


def _zone_steps(design: Design, result: SimResult, agent: int) -> np.ndarray:
    """(T,) bool: the agent's box is inside its conflict zone (front past the start, rear not past the end)."""
    zone = design.conflict_a if agent == 0 else design.conflict_b
    if zone is None:
        raise ValueError("not a junction conflict design")
    half = 0.5 * design.specs[agent].length
    s = result.s[agent]
    return np.asarray((s + half > zone[0]) & (s - half < zone[1]))


def incoherent_conflict(design: Design, nogo: SimResult, go: SimResult) -> bool:
    """Junction kinds: A keeping going (its no-go future) and B going (its go future) would both be in
    the conflict zone at one step: the incoherent combination is a collision course."""
    return bool((_zone_steps(design, nogo, 0) & _zone_steps(design, go, 1)).any())


def same_until_decision(design: Design, nogo: SimResult, go: SimResult) -> bool:
    """Every vehicle's ground truth is identical in both branches up to and including the decision step."""
    if design.hidden is None:
        raise ValueError("same_until_decision: not a hidden-intention design")
    k = design.hidden.decision_step + 1
    return bool(np.array_equal(nogo.xy[:, :k], go.xy[:, :k]) and np.array_equal(nogo.heading[:, :k], go.heading[:, :k]))


def check_branches(smap: SynthMap, design: Design, nogo: SimResult, go: SimResult) -> str | None:
    """Every check of a hidden-intention attempt that does not need box overlaps; None when it passes,
    else the first failure. The generator redraws an attempt that fails any.

    1. the branches are identical up to and including the decision step;
    2. each has the junction flag of the design and passes :func:`branch_ok`;
    3. A reacts to B: after the decision, A brakes at least ``A_REACTION_MPS2`` harder when B goes;
    4. A's and B's endpoints each differ by at least ``MIN_MODE_SEPARATION_M`` between the branches;
    5. junction kinds: A keeping going and B going would share the conflict zone (:func:`incoherent_conflict`).
    """
    hidden = design.hidden
    if hidden is None:
        raise ValueError("check_branches: not a hidden-intention design")
    if not same_until_decision(design, nogo, go):
        return "the branches differ before the decision"
    for result, goes in ((nogo, False), (go, True)):
        if is_junction(smap, result) != design.junction:
            return f"junction flag of the {'go' if goes else 'no-go'} branch"
        if not branch_ok(smap, design, result, goes):
            return f"the {'go' if goes else 'no-go'} branch misses its behaviour"
    k = hidden.decision_step
    if float(go.accel[0, k:].min()) > float(nogo.accel[0, k:].min()) - A_REACTION_MPS2:
        return "A does not react to B"
    if not modes_separated(mode_endpoints(nogo, go)):
        return "mode endpoints too close"
    if design.junction and design.kind is not InteractionKind.CUT_IN and not incoherent_conflict(design, nogo, go):
        return "no conflict if both went"
    return None


def mode_endpoints(nogo: SimResult, go: SimResult) -> NDArrayF64:
    """(2 modes, 2 agents, 2) float64 world metres: A's and B's last positions; mode 0 = B does not go."""
    return np.stack([nogo.xy[:2, -1], go.xy[:2, -1]])


def modes_separated(endpoints: NDArrayF64) -> bool:
    """A's and B's endpoints each differ between the two modes by at least ``MIN_MODE_SEPARATION_M``."""
    return bool((np.linalg.norm(endpoints[1] - endpoints[0], axis=-1) >= MIN_MODE_SEPARATION_M).all())

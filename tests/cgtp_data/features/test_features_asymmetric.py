"""Asymmetric known-answer cases for the features (issue 9): rotated frames, curves, crowds, two-way roads.

Each test guards one plausible bug, named in its docstring; each was checked to fail with that bug in place.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cgtp_data.config import FeatureConfig
from cgtp_data.features.frames import to_world
from cgtp_data.features.future_lanes import find_start_lanes, future_lane_paths
from cgtp_data.features.heading import HeadingSource, estimate_heading
from cgtp_data.features.neighbors import SceneArrays, select_surrounding
from cgtp_data.features.sample import build_sample
from cgtp_data.maps.lane_graph import LaneGraph, LaneSegment
from cgtp_data.scene import ObjectType, Track
from tests.builders import arc, constant_velocity_track, fork_road, make_scene, polyline, straight_road

CFG = FeatureConfig()
T_CUR = CFG.t_obs - 1


def _track(track_id: str, xy: np.ndarray, valid: np.ndarray | None = None,
           object_type: ObjectType = ObjectType.VEHICLE) -> Track:
    mask = np.ones(len(xy), dtype=bool) if valid is None else valid
    xy = np.where(mask[:, None], xy, 0.0)
    return Track(track_id=track_id, object_type=object_type, xy=xy, valid=mask)


# ============================================================================ rotated frames
HEADING_DEG = 37.0
H = math.radians(HEADING_DEG)
FORWARD = np.array([math.cos(H), math.sin(H)])
LEFT = np.array([-math.sin(H), math.cos(H)])
ORIGIN_A = np.array([512.0, -208.0])


def _world(x_right: float, y_forward: float) -> np.ndarray:
    """A point given in A's frame (x to A's right, y ahead), written out with 37 degree cos/sin."""
    return ORIGIN_A + y_forward * FORWARD - x_right * LEFT


def _rotated_scene():
    """A straight two-lane road at 37 degrees; A 0.3 m right of its lane's centre, B 12 m ahead on the left lane.

    Both drive along the road: A at 8 m/s, B at 7 m/s. The lane centres are at x = -0.3 (A's lane) and
    x = -3.8 (the left lane) in A's frame.
    """
    segs = []
    for k, x_right in enumerate((-0.3, -3.8)):
        for i in range(16):
            lid = 100 * (k + 1) + i
            p0, p1 = _world(x_right, -150.0 + 25.0 * i), _world(x_right, -125.0 + 25.0 * i)
            segs.append(LaneSegment(lid, polyline(tuple(p0), tuple(p1)),
                                    successors=(lid + 1,) if i < 15 else (), predecessors=(lid - 1,) if i else ()))
    graph = LaneGraph(segs, "rotated")
    steps = np.arange(50) - T_CUR
    a = _track("A", np.stack([_world(0.0, 0.8 * s) for s in steps]))
    b = _track("B", np.stack([_world(-3.5, 12.0 + 0.7 * s) for s in steps]))
    return make_scene([a, b], graph)


@pytest.mark.unit
def test_rotated_frame_features_have_the_hand_computed_agent_frame_coordinates() -> None:
    """Guards the rotation's sign and direction: a flipped angle moves every point below off its place."""
    sample = build_sample(_rotated_scene(), CFG)
    a, b = sample.agent_a, sample.agent_b
    assert math.isclose(a.world_to_agent[2], math.pi / 2 - H, abs_tol=1e-9)
    # A's own history: straight behind it, 0.8 m per step.
    expected_hist = np.stack([np.zeros(20), -0.8 * np.arange(19, -1, -1)], axis=1)
    np.testing.assert_allclose(a.history_xy, expected_hist, atol=1e-4)
    # The goals of A's own lane: 0.3 m to its left, every 0.5 m from its projection.
    lane0 = a.goal_xy[:200]
    np.testing.assert_allclose(lane0[:, 0], -0.3, atol=1e-4)
    np.testing.assert_allclose(lane0[:, 1], 0.5 * np.arange(200), atol=1e-4)
    # B's last vector seen from A: from (3.5 left, 11.3 ahead) to (3.5 left, 12 ahead).
    np.testing.assert_allclose(a.agent_vectors[1, -1, :4], [-3.5, 11.3, -3.5, 12.0], atol=1e-4)
    # A seen from B: 3.5 m to B's right and 12 m behind it at the current step.
    np.testing.assert_allclose(b.agent_vectors[1, -1, 2:4], [3.5, -12.0], atol=1e-4)
    np.testing.assert_allclose(b.history_xy[0], [0.0, -0.7 * 19], atol=1e-4)
    # A's future endpoint: 24 m straight ahead.
    np.testing.assert_allclose(a.future_xy[-1], [0.0, 0.8 * 30], atol=1e-4)


# ============================================================================ heading
@pytest.mark.unit
def test_heading_on_a_curve_is_the_tangent_at_the_current_step() -> None:
    """Guards the window and the fit: a car enters a 20 m radius curve 1 s before the current step.

    Its tangent then is 0.5 rad. A straight-line fit over the last 1 s lags 14 deg, one over the whole
    history 23 deg, a quadratic over the whole history (straight part included) 8 deg.
    """
    radius = 20.0
    xy = np.array([(t * 1.0, 0.0) if t <= 9 else
                   (9.0 + radius * math.sin((t - 9) / radius), radius * (1.0 - math.cos((t - 9) / radius)))
                   for t in range(50)])
    heading, source = estimate_heading(_track("A", xy), T_CUR, CFG, None)
    tangent = (T_CUR - 9) / radius
    assert source is HeadingSource.FIT
    assert abs(math.degrees(heading - tangent)) < 1.0


@pytest.mark.unit
def test_heading_of_a_noisy_track_uses_many_points() -> None:
    """Guards against a single displacement: 5 cm of jitter on a 1 m step turns it by several degrees."""
    rng = np.random.default_rng(3)
    xy = np.stack([np.arange(50) * 1.0, np.zeros(50)], axis=1) + rng.normal(0.0, 0.05, (50, 2))
    last_step = xy[T_CUR] - xy[T_CUR - 1]
    single = abs(math.degrees(math.atan2(last_step[1], last_step[0])))
    heading, _ = estimate_heading(_track("A", xy), T_CUR, CFG, None)
    assert single > 3.0  # the case is a real test of the fit (fixed seed)
    assert abs(math.degrees(heading)) < 1.5


def _two_way_road() -> LaneGraph:
    """Lane 1 along +x at y = 0, and the oncoming lane 2 along -x at y = 3.5 (ids: the oncoming one is higher)."""
    return LaneGraph([
        LaneSegment(1, polyline((0.0, 0.0), (300.0, 0.0))),
        LaneSegment(2, polyline((300.0, 3.5), (0.0, 3.5))),
    ], "two-way")


@pytest.mark.unit
def test_slow_agent_takes_the_lane_that_agrees_with_its_motion_not_the_nearer_oncoming_one() -> None:
    """Guards the lane fallback: the nearest lane (oncoming, 0.5 m away) must not be taken against known motion."""
    xy = np.stack([100.0 + 0.015 * np.arange(50), np.full(50, 3.0)], axis=1)  # 0.3 m in 2 s, along +x
    heading, source = estimate_heading(_track("A", xy), T_CUR, CFG, _two_way_road())
    assert source is HeadingSource.LANE and abs(heading) < 1e-6
    still = np.tile([100.0, 3.0], (50, 1))  # no motion at all: the nearest lane is all there is
    heading, source = estimate_heading(_track("S", still), T_CUR, CFG, _two_way_road())
    assert source is HeadingSource.LANE and math.isclose(abs(heading), math.pi, abs_tol=1e-6)


@pytest.mark.unit
def test_no_start_lane_or_goal_on_the_oncoming_lane() -> None:
    """Guards the start-lane heading tolerance: widened to pi, the oncoming lane 3.5 m away becomes a start lane."""
    graph = _two_way_road()
    a = constant_velocity_track("A", (50.0, 0.3), (10.0, 0.0))
    b = constant_velocity_track("B", (20.0, 0.0), (9.0, 0.0))
    starts = find_start_lanes(graph, a.xy[T_CUR], 0.0, CFG)
    assert [s.lane_id for s in starts] == [1]
    sample = build_sample(make_scene([a, b], graph), CFG)
    ids = sample.agent_a.goal_lane_segment_id[sample.agent_a.goal_valid]
    assert set(ids.tolist()) == {1}
    world = to_world(sample.agent_a.goal_xy[sample.agent_a.goal_valid].astype(np.float64),
                     sample.agent_a.world_to_agent)
    np.testing.assert_allclose(world[:, 1], 0.0, atol=1e-4)


# ============================================================================ future lanes
def _fork_with_neighbour() -> LaneGraph:
    """``fork_road`` (1 -> {2 -> 3 straight, 4 -> 5 left}) plus a parallel lane 50 3.5 m to the right."""
    segs = list(fork_road().lanes())
    segs.append(LaneSegment(50, polyline((0.0, -3.5), (200.0, -3.5))))
    return LaneGraph(segs, "fork+neighbour")


@pytest.mark.unit
def test_path_order_is_round_robin_over_ranked_start_lanes_with_ascending_successors() -> None:
    """Guards the DFS successor order (descending ids would put 1-4-5 first) and the round robin."""
    graph = _fork_with_neighbour()
    a = constant_velocity_track("A", (0.0, 0.2), (5.0, 0.0))  # x = 9.5, just off lane 1
    paths = future_lane_paths(graph, a.xy[T_CUR], 0.0, CFG)
    assert [p.lane_ids for p in paths] == [(1, 2, 3), (50,), (1, 4, 5)]
    b = constant_velocity_track("B", (-30.0, -3.5), (5.0, 0.0))
    sample = build_sample(make_scene([a, b], graph), CFG)
    first_ids = sample.agent_a.goal_lane_segment_id.reshape(6, 200)
    assert [sorted({int(i) for i in row if i >= 0}) for row in first_ids[:3]] == [[1, 2, 3], [50], [1, 4, 5]]


@pytest.mark.unit
def test_a_short_stub_does_not_hide_the_lane_that_continues() -> None:
    """Guards the dedup rule: a 10 m stub with a lower id must not remove the 160 m lane it coincides with."""
    graph = LaneGraph([
        LaneSegment(1, polyline((0.0, 0.0), (30.0, 0.0)), successors=(2, 3)),
        LaneSegment(2, polyline((30.0, 0.0), (40.0, 0.0)), predecessors=(1,)),  # the stub, a dead end
        LaneSegment(3, polyline((30.0, 0.0), (190.0, 0.0)), predecessors=(1,)),
    ], "stub")
    a = constant_velocity_track("A", (6.0, 0.0), (10.0, 0.0))  # x = 25 at the current step
    b = constant_velocity_track("B", (0.0, 0.0), (5.0, 0.0))
    sample = build_sample(make_scene([a, b], graph), CFG)
    agent = sample.agent_a
    assert agent.lane_valid.tolist() == [True] + [False] * 5
    assert int(agent.goal_valid[:200].sum()) == 200
    assert set(agent.goal_lane_segment_id[:200].tolist()) == {1, 3}


def _ladder(levels: int, first_id: int, y: float, x0: float) -> tuple[list[LaneSegment], int, int]:
    """``levels`` rungs of two overlapping 5 m lanes, each rung leading to both lanes of the next.

    2**levels paths through ``2 * levels`` lanes, all with the same geometry. Returns the lanes, the
    two first ids' smaller one, and the x where the ladder ends.
    """
    segs = []
    for k in range(levels):
        for side in (0, 1):
            lid = first_id + 2 * k + side
            nxt = (first_id + 2 * k + 2, first_id + 2 * k + 3) if k + 1 < levels else ()
            segs.append(LaneSegment(lid, polyline((x0 + 5.0 * k, y), (x0 + 5.0 * k + 5.0, y)), successors=nxt))
    return segs, first_id, x0 + 5.0 * levels


@pytest.mark.unit
def test_each_start_lane_has_its_own_dfs_budget() -> None:
    """Guards the per-start budget: a bushy first start lane must not starve the adjacent lane."""
    ladder, first, _ = _ladder(25, 10, 0.0, 30.0)  # 2**25 paths: far more than any budget
    segs = [LaneSegment(1, polyline((0.0, 0.0), (30.0, 0.0)), successors=(first, first + 1)), *ladder,
            LaneSegment(500, polyline((0.0, 3.5), (300.0, 3.5)))]
    graph = LaneGraph(segs, "bushy")
    a = constant_velocity_track("A", (1.0, 0.0), (10.0, 0.0))  # x = 20 on lane 1
    b = constant_velocity_track("B", (0.0, 3.5), (1.0, 0.0))
    cfg = replace(CFG, max_dfs_expansions=300)
    paths = future_lane_paths(graph, a.xy[T_CUR], 0.0, cfg)
    assert (500,) in [p.lane_ids for p in paths]
    sample = build_sample(make_scene([a, b], graph), cfg)
    ids = {int(i) for i in sample.agent_a.goal_lane_segment_id if i >= 0}
    assert 500 in ids


@pytest.mark.unit
def test_p_distinct_paths_are_collected_past_many_duplicates() -> None:
    """Guards "collect until P distinct": 32 identical ladder paths come before the one distinct branch."""
    ladder, first, end_x = _ladder(5, 10, 0.0, 30.0)
    ladder[-2] = replace(ladder[-2], successors=(900,))
    ladder[-1] = replace(ladder[-1], successors=(900,))
    segs = [LaneSegment(1, polyline((0.0, 0.0), (30.0, 0.0)), successors=(first, first + 1, 950)), *ladder,
            LaneSegment(900, polyline((end_x, 0.0), (end_x + 150.0, 0.0))),
            LaneSegment(950, arc((30.0, 40.0), 40.0, -math.pi / 2, 0.0, 20))]  # the left turn, id last
    graph = LaneGraph(segs, "ladder")
    a = constant_velocity_track("A", (1.0, 0.0), (10.0, 0.0))  # x = 20 on lane 1
    b = constant_velocity_track("B", (-10.0, 0.0), (10.0, 0.0))
    paths = future_lane_paths(graph, a.xy[T_CUR], 0.0, CFG)
    assert len(paths) == 33 and paths[-1].lane_ids == (1, 950)
    sample = build_sample(make_scene([a, b], graph), CFG)
    assert sample.agent_a.lane_valid.tolist() == [True, True] + [False] * 4
    assert 950 in {int(i) for i in sample.agent_a.goal_lane_segment_id}


@pytest.mark.unit
def test_agent_on_a_joint_takes_the_lane_it_enters() -> None:
    """Guards the joint rule: an agent exactly where lane 1 ends and lane 2 begins is on lane 2."""
    graph = LaneGraph([
        LaneSegment(1, polyline((0.0, 0.0), (30.0, 0.0)), successors=(2,)),
        LaneSegment(2, polyline((30.0, 0.0), (60.0, 20.0)), predecessors=(1,), successors=(3,)),
        LaneSegment(3, polyline((60.0, 20.0), (200.0, 20.0)), predecessors=(2,)),
    ], "joint")
    a = constant_velocity_track("A", (11.0, 0.0), (10.0, 0.0))  # x = 30.0 exactly at the current step
    starts = find_start_lanes(graph, a.xy[T_CUR], 0.0, CFG)
    assert [s.lane_id for s in starts] == [2]
    b = constant_velocity_track("B", (0.0, 0.0), (1.0, 0.0))
    sample = build_sample(make_scene([a, b], graph), CFG)
    assert int(sample.agent_a.goal_lane_segment_id[0]) == 2


# ============================================================================ surrounding agents
def _crowd_scene(extra: list[Track]):
    graph = straight_road(lanes=3)
    a = constant_velocity_track("A", (100.0, 3.5), (10.0, 0.0))  # at (119, 3.5) at the current step
    b = constant_velocity_track("B", (120.0, 0.0), (10.0, 0.0))
    return make_scene([a, b, *extra], graph)


@pytest.mark.unit
def test_many_neighbours_come_nearest_first_at_the_current_step() -> None:
    """Guards the ranking direction (farthest first) and its reference point, with 20 others at asymmetric spots."""
    rng = np.random.default_rng(11)
    offsets = rng.permutation(np.arange(1, 21)) * 3.7  # distinct distances, shuffled against the ids
    others = []
    for i, off in enumerate(offsets):
        side = 1.0 if i % 3 else -1.0
        # Same velocity as A, so each stays at distance ``off`` from it, along a (0.8, 0.6) diagonal.
        others.append(constant_velocity_track(f"N{i:02d}", (100.0 + side * off * 0.8, 3.5 + side * off * 0.6),
                                              (10.0, 0.0)))
    sample = build_sample(_crowd_scene(others), CFG)
    by_distance = [f"N{i:02d}" for i in np.argsort(offsets)]
    assert list(sample.agent_a.agent_track_ids) == ["A", "B", *by_distance[:13]]


@pytest.mark.unit
def test_stale_and_vectorless_tracks_do_not_take_slots() -> None:
    """Guards "distance at the current step" and "at least one valid vector"."""
    valid_stale = np.zeros(50, dtype=bool)
    valid_stale[:3] = True  # seen at steps 0-2 only: 17 steps ago
    stale = _track("STALE", np.tile([118.0, 3.5], (50, 1)), valid_stale)  # 1 m from A, but long gone
    valid_dots = np.zeros(50, dtype=bool)
    valid_dots[[15, 19]] = True  # two points, no two consecutive: no valid vector
    dots = _track("DOTS", np.tile([120.0, 0.0], (50, 1)), valid_dots)
    # Last seen 4 steps ago at x = 95 (24 m from A) at +10 m/s: carried to x = 99 now, 20 m from A.
    valid_recent = np.ones(50, dtype=bool)
    valid_recent[16:] = False
    recent = _track("RECENT", np.stack([np.arange(50) * 1.0 + 80.0, np.full(50, 3.5)], axis=1), valid_recent)
    far = constant_velocity_track("FAR", (78.0, 3.5), (10.0, 0.0))  # 22 m behind A: between the two
    scene = _crowd_scene([stale, dots, recent, far])
    arrays = SceneArrays.of(scene)
    np.testing.assert_allclose(arrays.current_xy[4], [99.0, 3.5])
    order = select_surrounding(arrays, 0, 1, 14, 2, CFG.neighbor_window_steps)
    assert [scene.tracks[k].track_id for k in order] == ["B", "RECENT", "FAR"]


@pytest.mark.unit
def test_vehicles_first_is_an_option() -> None:
    ped = constant_velocity_track("P", (100.0, 5.5), (10.0, 0.0), object_type=ObjectType.PEDESTRIAN)  # 2 m away
    car = constant_velocity_track("C", (60.0, 3.5), (10.0, 0.0))  # 40 m behind
    scene = _crowd_scene([ped, car])
    arrays = SceneArrays.of(scene)
    ids = lambda order: [scene.tracks[k].track_id for k in order]  # noqa: E731
    assert ids(select_surrounding(arrays, 0, 1, 14, 2, 10, vehicles_first=True)) == ["B", "C", "P"]
    assert ids(select_surrounding(arrays, 0, 1, 14, 2, 10, vehicles_first=False)) == ["B", "P", "C"]

"""Feature extraction on hand-built scenes with known answers (issue 3)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cgtp_data.config import FeatureConfig
from cgtp_data.errors import SceneError
from cgtp_data.features.frames import agent_to_agent, to_agent, to_world
from cgtp_data.features.future_lanes import future_lane_paths
from cgtp_data.features.sample import build_sample
from cgtp_data.scene import ObjectType
from cgtp_data.store.schema import StoreDims, lane_vectors_from_goals
from tests.builders import (
    constant_velocity_track,
    dead_end_road,
    fork_road,
    make_scene,
    straight_road,
)

CFG = FeatureConfig()


def _pair_on_straight_road(**kw):
    graph = straight_road(lanes=2)
    a = constant_velocity_track("A", (10.0, 0.2), (10.0, 0.0))
    b = constant_velocity_track("B", (40.0, 3.5), (8.0, 0.0))
    return make_scene([a, b], graph, **kw)


@pytest.mark.unit
def test_straight_lane_candidates_are_exactly_half_a_metre_apart_from_the_projection() -> None:
    sample = build_sample(_pair_on_straight_road(), CFG)
    a = sample.agent_a
    # A is at x = 10 + 19 * 1.0 = 29 m, y = 0.2 at the current step; its lane is y = 0.
    lane0 = a.goal_xy[:200][a.goal_valid[:200]]
    steps = np.linalg.norm(np.diff(lane0, axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.5, atol=1e-5)
    world0 = to_world(lane0[:1].astype(np.float64), a.world_to_agent)[0]
    np.testing.assert_allclose(world0, [29.0, 0.0], atol=1e-5)  # the projection onto y = 0
    assert a.goal_valid[:200].all()  # 100 m ahead exist on a 300 m road
    assert not a.lane_fallback


@pytest.mark.unit
def test_agent_sits_at_origin_heading_along_plus_y() -> None:
    sample = build_sample(_pair_on_straight_road(), CFG)
    for agent in (sample.agent_a, sample.agent_b):
        np.testing.assert_allclose(agent.history_xy[-1], [0.0, 0.0], atol=1e-6)
        # Moving along world +x at constant speed: the history lies on the -y axis in the agent frame.
        np.testing.assert_allclose(agent.history_xy[:, 0], 0.0, atol=1e-4)
        assert (np.diff(agent.history_xy[:, 1]) > 0).all()
        assert agent.velocity_xy[1] > 0 and abs(agent.velocity_xy[0]) < 1e-4
        assert agent.future_xy[-1, 1] > 0


@pytest.mark.unit
def test_fork_dfs_finds_both_branches() -> None:
    graph = fork_road()
    a = constant_velocity_track("A", (0.0, 0.0), (5.0, 0.0))  # at x = 9.5 on lane 1 at the current step
    b = constant_velocity_track("B", (-20.0, 0.0), (5.0, 0.0))
    scene = make_scene([a, b], graph)
    paths = future_lane_paths(graph, a.xy[19], 0.0, CFG)
    assert {p.lane_ids for p in paths} == {(1, 2, 3), (1, 4, 5)}
    sample = build_sample(scene, CFG)
    assert sample.agent_a.lane_valid.tolist() == [True, True, False, False, False, False]
    ids = sample.agent_a.goal_lane_segment_id.reshape(6, 200)
    assert {int(i) for i in ids[0] if i >= 0} | {int(i) for i in ids[1] if i >= 0} == {1, 2, 3, 4, 5}


@pytest.mark.unit
def test_short_dead_end_masks_candidates_past_its_end() -> None:
    graph = dead_end_road(40.0)
    a = constant_velocity_track("A", (0.0, 0.0), (5.0, 0.0))  # x = 9.5 at the current step
    b = constant_velocity_track("B", (0.0, 3.0), (5.0, 0.0))
    sample = build_sample(make_scene([a, b], graph), CFG)
    valid = sample.agent_a.goal_valid[:200]
    # 40 - 9.5 = 30.5 m of lane left: candidates at 0, 0.5, ..., 30.5 m -> 62 valid.
    assert valid.sum() == 62
    assert valid[:62].all() and not valid[62:].any()
    assert (sample.agent_a.goal_xy[:200][~valid] == 0).all()
    assert (sample.agent_a.goal_lane_segment_id[:200][~valid] == -1).all()


@pytest.mark.unit
def test_partner_always_among_the_surrounding_agents() -> None:
    graph = straight_road(lanes=2)
    a = constant_velocity_track("A", (10.0, 0.0), (10.0, 0.0))
    far_b = constant_velocity_track("B", (250.0, 3.5), (1.0, 0.0))
    crowd = [constant_velocity_track(f"N{i:02d}", (20.0 + 5 * i, 3.5 * (i % 2)), (10.0, 0.0)) for i in range(20)]
    sample = build_sample(make_scene([a, far_b, *crowd], graph), CFG)
    ids = sample.agent_a.agent_track_ids
    assert len(ids) == 15 and ids[0] == "A" and ids[1] == "B"
    assert sample.agent_b.agent_track_ids[:2] == ("B", "A")
    assert sample.agent_a.agent_vectors_valid.all()  # 15 agents available, all fully observed


@pytest.mark.unit
def test_fewer_agents_are_padded_and_masked() -> None:
    sample = build_sample(_pair_on_straight_road(), CFG)
    a = sample.agent_a
    assert a.agent_track_ids[2:] == ("",) * 13
    assert not a.agent_vectors_valid[2:].any() and (a.agent_vectors[2:] == 0).all()


@pytest.mark.unit
def test_nearest_candidate_label_is_right() -> None:
    sample = build_sample(_pair_on_straight_road(), CFG)
    a = sample.agent_a
    end = a.future_xy[-1]  # A drives 30 m ahead: the endpoint is 30 m along its lane, 0.2 m to its left
    d = np.linalg.norm(a.goal_xy - end, axis=1)
    d[~a.goal_valid] = np.inf
    assert a.goal_target_index == int(np.argmin(d))
    np.testing.assert_allclose(a.goal_xy[a.goal_target_index] + a.goal_target_offset, end, atol=1e-5)
    assert np.linalg.norm(a.goal_target_offset) < 0.3


@pytest.mark.unit
def test_point_a_frame_to_world_to_b_frame_matches_direct() -> None:
    sample = build_sample(_pair_on_straight_road(), CFG)
    ta, tb = sample.agent_a.world_to_agent, sample.agent_b.world_to_agent
    world = np.array([[12.3, -4.5], [100.0, 7.0]])
    in_a = to_agent(world, ta)
    np.testing.assert_allclose(agent_to_agent(in_a, ta, tb), to_agent(world, tb), atol=1e-9)
    np.testing.assert_allclose(to_world(in_a, ta), world, atol=1e-9)
    # B's frame origin is B's world position at the current step.
    b_world = np.array([40.0 + 19 * 0.8, 3.5])
    np.testing.assert_allclose(to_world(np.zeros((1, 2)), tb)[0], b_world, atol=1e-9)


@pytest.mark.unit
def test_track_gaps_are_masked_not_interpolated() -> None:
    graph = straight_road()
    valid = np.ones(50, dtype=bool)
    valid[[5, 6, 12]] = False
    a = constant_velocity_track("A", (10.0, 0.0), (10.0, 0.0))
    b = constant_velocity_track("B", (40.0, 0.0), (10.0, 0.0), valid=valid)
    sample = build_sample(make_scene([a, b], graph), CFG)
    vv = sample.agent_a.agent_vectors_valid[1]  # B seen from A
    expected = valid[:19] & valid[1:20]
    assert vv.tolist() == expected.tolist()
    assert (sample.agent_a.agent_vectors[1][~vv] == 0).all()
    assert sample.agent_b.history_valid.tolist() == valid[:20].tolist()


@pytest.mark.unit
def test_no_map_uses_a_flagged_virtual_lane_along_plus_y() -> None:
    sample = build_sample(_pair_on_straight_road(), replace(CFG, use_map=False))
    a = sample.agent_a
    assert a.lane_fallback and a.lane_valid.tolist() == [True] + [False] * 5
    np.testing.assert_allclose(a.goal_xy[:200, 0], 0.0)
    np.testing.assert_allclose(np.diff(a.goal_xy[:200, 1]), 0.5)


@pytest.mark.unit
def test_off_map_agent_falls_back() -> None:
    graph = straight_road()
    a = constant_velocity_track("A", (10.0, 500.0), (10.0, 0.0))
    b = constant_velocity_track("B", (10.0, 0.0), (10.0, 0.0))
    sample = build_sample(make_scene([a, b], graph), CFG)
    assert sample.agent_a.lane_fallback and not sample.agent_b.lane_fallback


@pytest.mark.unit
def test_adjacent_lane_is_searched_for_lane_changes() -> None:
    sample = build_sample(_pair_on_straight_road(), CFG)
    ids = sample.agent_b.goal_lane_segment_id.reshape(6, 200)[:, 0]
    lanes = {int(i) // 1000 for i in ids if i >= 0}
    assert lanes == {1, 2}  # B's own lane (y=3.5, ids 2xxx) and the neighbour A drives in (1xxx)


@pytest.mark.unit
def test_stationary_agent_takes_the_lane_direction() -> None:
    graph = straight_road()
    a = constant_velocity_track("A", (50.0, 0.1), (0.0, 0.0))
    b = constant_velocity_track("B", (10.0, 0.0), (10.0, 0.0))
    sample = build_sample(make_scene([a, b], graph), CFG)
    # Heading along +x: the transform's angle is pi/2 - 0.
    assert math.isclose(sample.agent_a.world_to_agent[2], math.pi / 2, abs_tol=1e-6)


@pytest.mark.unit
def test_lane_vectors_rebuilt_from_goals_connect_consecutive_points() -> None:
    sample = build_sample(_pair_on_straight_road(), CFG)
    a = sample.agent_a
    vec, valid = lane_vectors_from_goals(a.goal_xy, a.goal_valid, a.goal_lane_flags, StoreDims(20, 30))
    assert vec.shape == (6, 199, 8) and valid.shape == (6, 199)
    np.testing.assert_array_equal(vec[0, :, 2:4], a.goal_xy[1:200])
    assert (vec[:, :, 7][valid] >= 15).all()


@pytest.mark.unit
@pytest.mark.parametrize(
    "change, match",
    [
        (lambda v: v.__setitem__(19, False), "not observed at the current step"),
        (lambda v: v.__setitem__(slice(0, 19), False), "fewer than"),
    ],
    ids=["absent-at-current-step", "too-short-history"],
)
def test_unusable_pair_is_a_scene_error(change, match) -> None:
    graph = straight_road()
    valid = np.ones(50, dtype=bool)
    change(valid)
    a = constant_velocity_track("A", (10.0, 0.0), (10.0, 0.0), valid=valid)
    b = constant_velocity_track("B", (40.0, 0.0), (10.0, 0.0))
    with pytest.raises(SceneError, match=match):
        build_sample(make_scene([a, b], graph), CFG)


@pytest.mark.unit
def test_vehicles_come_before_other_types() -> None:
    graph = straight_road()
    a = constant_velocity_track("A", (10.0, 0.0), (10.0, 0.0))
    b = constant_velocity_track("B", (40.0, 0.0), (10.0, 0.0))
    ped = constant_velocity_track("P", (30.0, 2.0), (10.0, 0.0), object_type=ObjectType.PEDESTRIAN)
    car = constant_velocity_track("C", (80.0, 0.0), (10.0, 0.0))
    sample = build_sample(make_scene([a, b, ped, car], graph), CFG)
    assert sample.agent_a.agent_track_ids[:4] == ("A", "B", "C", "P")
    assert sample.agent_a.agent_vectors[3, 0, 5] == ObjectType.PEDESTRIAN.code

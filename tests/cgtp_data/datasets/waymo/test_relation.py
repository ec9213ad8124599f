"""The influencer / reactor rule on hand-built trajectories with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgtp_data.datasets.waymo.relation import (
    RELATION_NONE,
    RELATION_PASS,
    RELATION_YIELD,
    AgentPath,
    boxes_overlap,
    classify_pair,
)

CAR = (4.5, 2.0)
PED = (0.6, 0.6)
STEPS = 81  # current step + 80 future steps at 10 Hz


def _straight(start: tuple[float, float], velocity: tuple[float, float], box=CAR, steps: int = STEPS) -> AgentPath:
    t = np.arange(steps, dtype=np.float64) * 0.1
    xy = np.asarray(start) + t[:, None] * np.asarray(velocity)
    heading = np.full(steps, math.atan2(velocity[1], velocity[0]) if any(velocity) else 0.0)
    return AgentPath(xy=xy, valid=np.ones(steps, dtype=bool), heading_rad=heading, box_length_width_m=box)


@pytest.mark.unit
def test_crossing_agent_that_reaches_the_conflict_first_is_the_influencer() -> None:
    # Both cross the origin: agent 1 (east-bound, 10 m/s) is there at t = 2 s, agent 2 (north-bound) at t = 4 s.
    first = _straight((-20.0, 0.0), (10.0, 0.0))
    second = _straight((0.0, -40.0), (0.0, 10.0))
    rel = classify_pair(first, second)
    assert rel.conflict and rel.influencer == 0 and rel.relation == RELATION_PASS
    assert rel.step_1 == 20 and rel.step_2 == 40 and rel.distance_m == pytest.approx(0.0)
    swapped = classify_pair(second, first)
    assert swapped.influencer == 1 and swapped.relation == RELATION_YIELD


@pytest.mark.unit
def test_pedestrian_crossing_before_the_car_is_the_influencer() -> None:
    car = _straight((-50.0, 0.0), (8.0, 0.0))  # at x = 0 after 6.25 s
    ped = _straight((0.0, -3.0), (0.0, 1.5), box=PED)  # at y = 0 after 2 s, gone by 4 s
    rel = classify_pair(car, ped)
    assert rel.conflict and rel.influencer == 1 and rel.relation == RELATION_YIELD


@pytest.mark.unit
def test_adjacent_parallel_lanes_are_no_conflict_and_the_one_ahead_influences() -> None:
    # Same direction, 3.7 m apart laterally: the boxes (2 m wide) never overlap.
    behind = _straight((0.0, 0.0), (10.0, 0.0))
    ahead = _straight((8.0, 3.7), (10.0, 0.0))
    rel = classify_pair(behind, ahead)
    assert not rel.conflict and rel.relation == RELATION_NONE
    assert rel.influencer == 1 and rel.step_1 is None
    assert rel.distance_m == pytest.approx(3.7)
    assert classify_pair(ahead, behind).influencer == 0


@pytest.mark.unit
def test_leader_on_the_same_lane_is_the_influencer() -> None:
    # The follower drives over the leader's earlier positions: a conflict, and the leader got there first.
    follower = _straight((0.0, 0.0), (10.0, 0.0))
    leader = _straight((15.0, 0.0), (10.0, 0.0))
    rel = classify_pair(follower, leader)
    assert rel.conflict and rel.influencer == 1 and rel.relation == RELATION_YIELD
    assert rel.step_1 is not None and rel.step_2 is not None and rel.step_1 > rel.step_2


@pytest.mark.unit
def test_invalid_steps_are_ignored() -> None:
    first = _straight((-20.0, 0.0), (10.0, 0.0))
    second = _straight((0.0, -40.0), (0.0, 10.0))
    # Agent 2 unobserved around the crossing: then the only overlap left is gone.
    valid = second.valid.copy()
    valid[30:] = False
    hidden = AgentPath(second.xy, valid, second.heading_rad, second.box_length_width_m)
    rel = classify_pair(first, hidden)
    assert not rel.conflict and rel.relation == RELATION_NONE


@pytest.mark.unit
def test_no_valid_step_gives_no_relation_and_keeps_the_order() -> None:
    first = _straight((0.0, 0.0), (10.0, 0.0))
    empty = AgentPath(first.xy, np.zeros(STEPS, dtype=bool), first.heading_rad, CAR)
    rel = classify_pair(first, empty)
    assert rel.influencer == 0 and rel.relation == RELATION_NONE and math.isinf(rel.distance_m)


@pytest.mark.unit
def test_history_window_uses_the_last_step_as_reference() -> None:
    # Observed part only (test split): agent 1 crossed the origin at step 2, agent 2 at step 8 of 11.
    first = _straight((-2.0, 0.0), (10.0, 0.0), steps=11)
    second = _straight((0.0, -8.0), (0.0, 10.0), steps=11)
    rel = classify_pair(first, second, ref_step=10)
    assert rel.conflict and rel.influencer == 0 and (rel.step_1, rel.step_2) == (2, 8)


@pytest.mark.unit
@pytest.mark.parametrize(
    ("center_2", "heading_2", "expected"),
    [
        ((4.0, 0.0), 0.0, True),  # end to end, overlapping by 0.5 m
        ((4.6, 0.0), 0.0, False),  # 0.1 m gap
        ((0.0, 1.9), 0.0, True),  # side by side, overlapping
        ((0.0, 2.1), 0.0, False),
    ],
    ids=["end-overlap", "end-gap", "side-overlap", "side-gap"],
)
def test_boxes_overlap_separating_axes(center_2: tuple[float, float], heading_2: float, expected: bool) -> None:
    got = boxes_overlap(
        np.zeros((1, 2)), np.zeros(1), (2.25, 1.0), np.asarray([center_2]), np.asarray([heading_2]), (2.25, 1.0)
    )
    assert bool(got[0]) is expected


@pytest.mark.unit
def test_boxes_overlap_agrees_with_shapely_on_random_boxes() -> None:
    from shapely.geometry import Polygon

    def polygon(center: np.ndarray, heading: float, half: tuple[float, float]) -> Polygon:
        u = np.array([math.cos(heading), math.sin(heading)])
        v = np.array([-u[1], u[0]])
        corners = [center + sx * half[0] * u + sy * half[1] * v for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
        return Polygon(corners)

    rng = np.random.default_rng(7)
    k = 400
    c1, c2 = rng.uniform(-4, 4, (k, 2)), rng.uniform(-4, 4, (k, 2))
    h1, h2 = rng.uniform(-math.pi, math.pi, k), rng.uniform(-math.pi, math.pi, k)
    half_1, half_2 = (2.25, 1.0), (0.4, 0.3)
    got = boxes_overlap(c1, h1, half_1, c2, h2, half_2)
    expected = [polygon(c1[i], h1[i], half_1).intersects(polygon(c2[i], h2[i], half_2)) for i in range(k)]
    assert got.tolist() == expected
    assert 0 < got.sum() < k  # both outcomes exercised

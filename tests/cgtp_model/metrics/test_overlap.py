"""Oriented-box overlap, the paper's OR and Waymo's true-box overlap."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from cgtp_model.metrics import (
    agent_to_world_heading,
    agent_to_world_xy,
    box_corners,
    boxes_overlap,
    headings_from_motion,
    pair_overlap_rate,
    waymo_prediction_headings,
    waymo_true_box_overlap_rate,
)

CAR = np.array([4.0, 2.0])  # length, width (m)


def _overlap(ca, ha, cb, hb, lwa=CAR, lwb=CAR) -> bool:
    return bool(boxes_overlap(np.array(ca, float), ha, lwa, np.array(cb, float), hb, lwb))


@pytest.mark.unit
def test_boxes_that_only_touch_do_not_overlap() -> None:
    assert not _overlap([0, 0], 0.0, [4.0, 0], 0.0)  # rear bumper on front bumper
    assert not _overlap([0, 0], 0.0, [0, 2.0], 0.0)  # side by side
    assert not _overlap([0, 0], 0.0, [4.0, 2.0], 0.0)  # corner to corner
    assert not _overlap([0, 0], math.pi / 2, [0, 4.0], math.pi / 2)  # rotated, touching exactly
    d = 2.0 + math.sqrt(2.0)  # a 45-degree box whose corner touches the front face (at x = 2)
    assert not _overlap([0, 0], 0.0, [d, 0], math.pi / 4, lwb=np.array([2.0, 2.0]))


@pytest.mark.unit
def test_slightly_overlapping_boxes_overlap() -> None:
    assert _overlap([0, 0], 0.0, [3.999, 0], 0.0)
    assert _overlap([0, 0], 0.0, [0, 1.999], 0.0)
    assert _overlap([0, 0], 0.0, [3.99, 1.99], 0.0)
    d = 2.0 + math.sqrt(2.0) - 1e-4
    assert _overlap([0, 0], 0.0, [d, 0], math.pi / 4, lwb=np.array([2.0, 2.0]))


@pytest.mark.unit
def test_crossing_boxes_overlap_even_without_corners_inside() -> None:
    # A plus sign: neither box has a corner inside the other.
    assert _overlap([0, 0], 0.0, [0, 0], math.pi / 2, lwa=np.array([10.0, 1.0]), lwb=np.array([10.0, 1.0]))


@pytest.mark.unit
def test_agrees_with_shapely_on_random_boxes() -> None:
    rng = np.random.default_rng(7)
    n = 400
    ca = rng.uniform(-3, 3, (n, 2))
    cb = rng.uniform(-3, 3, (n, 2))
    ha = rng.uniform(-math.pi, math.pi, n)
    hb = rng.uniform(-math.pi, math.pi, n)
    lwa = rng.uniform(0.5, 5.0, (n, 2))
    lwb = rng.uniform(0.5, 5.0, (n, 2))
    ours = boxes_overlap(ca, ha, lwa, cb, hb, lwb)
    pa = shapely.polygons(box_corners(ca, ha, lwa[:, 0], lwa[:, 1]))
    pb = shapely.polygons(box_corners(cb, hb, lwb[:, 0], lwb[:, 1]))
    area = shapely.area(shapely.intersection(pa, pb))
    clear = (area > 1e-6) | (area == 0.0)  # skip grazing cases where rounding decides
    np.testing.assert_array_equal(ours[clear], area[clear] > 0)
    assert 50 < int(ours.sum()) < n - 50  # both outcomes are exercised


@pytest.mark.unit
def test_box_corners_area_and_orientation() -> None:
    corners = box_corners(np.array([1.0, 2.0]), math.pi / 2, 4.0, 2.0)
    assert shapely.area(shapely.polygons(corners)) == pytest.approx(8.0)
    np.testing.assert_allclose(corners[0], [0.0, 4.0], atol=1e-12)  # front-left of a box facing +y


@pytest.mark.unit
def test_headings_from_motion_hold_when_barely_moving() -> None:
    xy = np.array([[1.0, 0.0], [1.0, 1.0], [1.001, 1.0], [1.001, 1.0], [0.001, 1.0]])
    h = headings_from_motion(xy, start_xy=np.array([0.0, 0.0]))
    np.testing.assert_allclose(h, [0.0, math.pi / 2, math.pi / 2, math.pi / 2, math.pi])
    # Never moving: the initial heading, else 0.
    still = np.zeros((3, 2))
    np.testing.assert_allclose(headings_from_motion(still, initial_heading_rad=1.0), 1.0)
    np.testing.assert_allclose(headings_from_motion(still), 0.0)
    # Standing first, then moving: the first moving direction is used backwards.
    np.testing.assert_allclose(headings_from_motion(np.array([[0, 0], [0, 0], [0, 1.0]])), math.pi / 2)


@pytest.mark.unit
def test_waymo_prediction_headings_average_neighbours() -> None:
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(waymo_prediction_headings(xy), [0.0, math.pi / 4, math.pi / 2])


def _pair(n_steps: int = 5, gap_m: float = 4.0) -> np.ndarray:
    """(1, 2, 2, T, 2): pair 0 has A and B following each other along +x with a given gap; pair 1 collides."""
    t = np.arange(1, n_steps + 1, dtype=np.float64)
    pred = np.zeros((1, 2, 2, n_steps, 2))
    pred[0, :, 0, :, 0] = t
    pred[0, 0, 1, :, 0] = t + gap_m
    pred[0, 1, 1, :, 0] = t + 1.0
    return pred


@pytest.mark.unit
def test_pair_overlap_rate_uses_the_top_pair() -> None:
    lw = np.array([[[4.0, 2.0], [4.0, 2.0]]])
    touching = pair_overlap_rate(_pair(gap_m=4.0), np.array([[0.9, 0.1]]), lw)
    assert not touching.overlap[0] and touching.overlap_rate == 0.0 and touching.first_overlap_step[0] == -1
    colliding = pair_overlap_rate(_pair(gap_m=4.0), np.array([[0.1, 0.9]]), lw)
    assert colliding.overlap[0] and colliding.top_index[0] == 1 and colliding.first_overlap_step[0] == 0
    slightly = pair_overlap_rate(_pair(gap_m=3.99), np.array([[0.9, 0.1]]), lw)
    assert slightly.overlap[0]


@pytest.mark.unit
def test_pair_overlap_rate_headings_change_the_answer() -> None:
    # A stands still facing +x (given initial heading); B passes 2.5 m to its left along +x: with A's box
    # along +x (width 2) there is no overlap; if A were turned to +y (length 4 across) there would be.
    pred = np.zeros((1, 1, 2, 3, 2))
    pred[0, 0, 1, :, 0] = [-1.0, 0.0, 1.0]
    pred[0, 0, 1, :, 1] = 2.5
    lw = np.array([[[4.0, 2.0], [4.0, 2.0]]])
    scores = np.ones((1, 1))
    facing_x = pair_overlap_rate(pred, scores, lw, initial_heading_rad=np.array([[0.0, 0.0]]))
    facing_y = pair_overlap_rate(pred, scores, lw, initial_heading_rad=np.array([[math.pi / 2, 0.0]]))
    assert not facing_x.overlap[0] and facing_y.overlap[0]


@pytest.mark.unit
def test_agent_to_world_round_trip() -> None:
    # Agent at (10, 5) with world heading 0: angle = pi/2; +y in the agent frame is +x in the world.
    tf = np.array([[10.0, 5.0, math.pi / 2]])
    world = agent_to_world_xy(np.array([[[0.0, 2.0], [1.0, 0.0]]]), tf)
    np.testing.assert_allclose(world, [[[12.0, 5.0], [10.0, 4.0]]], atol=1e-12)
    np.testing.assert_allclose(agent_to_world_heading(np.array([math.pi / 2]), tf), [0.0], atol=1e-12)


@pytest.mark.unit
def test_waymo_true_box_overlap() -> None:
    s = 16
    pred = np.zeros((1, 1, 2, s, 2))
    pred[0, 0, 0, :, 0] = np.arange(s) * 2.0  # A drives along +x
    pred[0, 0, 1, :, 1] = 50.0  # B far away
    lw = np.array([[[4.0, 2.0], [4.0, 2.0]]])
    boxes = np.zeros((1, 3, s, 5))
    boxes[0, :, :, 3:] = [4.0, 2.0]
    boxes[0, 0, :, 0] = np.arange(s) * 2.0  # object 0 is A itself (its true box): skipped
    boxes[0, 1, :, :2] = [20.0, 0.0]  # object 1 parked where A passes at step 10
    boxes[0, 2, :, :2] = [4.0, 2.0]  # object 2 touches A's side at step 2 only
    valid = np.ones((1, 3, s), dtype=bool)
    own = np.array([[0, -1]])
    res = waymo_true_box_overlap_rate(pred, np.ones((1, 1)), lw, boxes, valid, own)
    # Step 8: A at x = 16, bumper to bumper with object 1 at x = 20 (touching only); step 9 overlaps.
    assert res.overlap[0] and res.first_overlap_step[0] == 9
    early = waymo_true_box_overlap_rate(pred, np.ones((1, 1)), lw, boxes, valid, own, last_step=8)
    assert not early.overlap[0]
    absent = waymo_true_box_overlap_rate(
        pred, np.ones((1, 1)), lw, boxes, valid, own, present_at_current=np.array([[True, False, True]])
    )
    assert not absent.overlap[0]

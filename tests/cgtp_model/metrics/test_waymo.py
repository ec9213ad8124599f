"""Waymo miss rate, trajectory buckets, AP and mAP on hand-built cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgtp_model.metrics import (
    BucketVersion,
    StepThresholds,
    TrajectoryType,
    WaymoGroundTruth,
    average_precision,
    classify_ground_truth,
    classify_trajectory_type,
    joint_trajectory_type,
    speed_scale,
    subsample_future_to_prediction_rate,
    waymo_displacement_metrics,
    waymo_mean_average_precision,
)
from cgtp_model.metrics.waymo import prediction_to_future_index

T_TRACK = 91  # 11 observed (current index 10) + 80 future
CURRENT = 10


def _gt(speeds_mps: tuple[float, float], n: int = 1) -> WaymoGroundTruth:
    """Both agents drive along +x (heading 0) at constant speed; B 20 m to the side of A."""
    t = (np.arange(T_TRACK) - CURRENT) * 0.1
    xy = np.zeros((n, 2, T_TRACK, 2))
    for i, v in enumerate(speeds_mps):
        xy[:, i, :, 0] = v * t
        xy[:, i, :, 1] = 20.0 * i
    return WaymoGroundTruth.build(
        xy,
        np.ones((n, 2, T_TRACK), bool),
        CURRENT,
        heading_rad=np.zeros((n, 2, T_TRACK)),
        speed_mps=np.broadcast_to(np.array(speeds_mps)[None, :, None], (n, 2, T_TRACK)),
    )


def _perfect_pred(gt: WaymoGroundTruth, k: int = 6) -> np.ndarray:
    idx = gt.track_index(np.arange(gt.num_prediction_steps))
    return np.repeat(gt.xy[:, None][:, :, :, idx], k, axis=1).copy()


@pytest.mark.unit
def test_speed_scale() -> None:
    np.testing.assert_allclose(speed_scale([0.0, 1.4, 6.2, 11.0, 30.0]), [0.5, 0.5, 0.75, 1.0, 1.0])


@pytest.mark.unit
def test_prediction_steps_are_every_fifth_future_step() -> None:
    np.testing.assert_array_equal(prediction_to_future_index(np.arange(16)), np.arange(4, 80, 5))
    fut = np.arange(80)[:, None] * np.ones(2)
    np.testing.assert_array_equal(subsample_future_to_prediction_rate(fut)[:, 0], np.arange(4, 80, 5))
    assert _gt((12.0, 12.0)).num_prediction_steps == 16


@pytest.mark.unit
def test_perfect_prediction_is_no_miss() -> None:
    gt = _gt((12.0, 12.0))
    res = waymo_displacement_metrics(_perfect_pred(gt), np.ones((1, 6)), gt)
    np.testing.assert_array_equal(res.miss, 0.0)
    np.testing.assert_allclose(res.min_ade_m, 0.0, atol=1e-12)
    assert res.miss_rate_mean == 0.0


@pytest.mark.unit
@pytest.mark.parametrize(
    ("speed_mps", "lateral_error_m", "missed"),
    [(12.0, 1.01, 1.0), (12.0, 0.99, 0.0), (0.0, 1.01, 1.0), (0.0, 0.49, 0.0), (0.0, 0.51, 1.0)],
    ids=["fast-1.01", "fast-0.99", "stationary-1.01", "stationary-0.49", "stationary-0.51"],
)
def test_lateral_error_at_3s(speed_mps: float, lateral_error_m: float, missed: float) -> None:
    gt = _gt((speed_mps, 12.0))
    pred = _perfect_pred(gt)
    pred[:, :, 0, 5, 1] += lateral_error_m  # A, prediction step 5 = 3 s, across its heading
    res = waymo_displacement_metrics(pred, np.ones((1, 6)), gt, steps=(StepThresholds(5, 1.0, 2.0),))
    assert res.miss[0, 0] == missed


@pytest.mark.unit
def test_errors_are_taken_in_the_ground_truth_heading_frame() -> None:
    # Truth heading +y: a 1.5 m error along x is lateral (miss at 3 s), along y longitudinal (no miss).
    gt0 = _gt((12.0, 12.0))
    xy = gt0.xy[..., ::-1].copy()  # drive along +y instead
    gt = WaymoGroundTruth.build(
        xy, gt0.valid, CURRENT, heading_rad=np.full((1, 2, T_TRACK), math.pi / 2), speed_mps=gt0.speed_mps
    )
    step = (StepThresholds(5, 1.0, 2.0),)
    lateral = _perfect_pred(gt)
    lateral[:, :, 0, 5, 0] += 1.5
    longitudinal = _perfect_pred(gt)
    longitudinal[:, :, 0, 5, 1] += 1.5
    assert waymo_displacement_metrics(lateral, np.ones((1, 6)), gt, steps=step).miss[0, 0] == 1.0
    assert waymo_displacement_metrics(longitudinal, np.ones((1, 6)), gt, steps=step).miss[0, 0] == 0.0


@pytest.mark.unit
def test_joint_miss_needs_one_pair_with_both_agents_inside() -> None:
    gt = _gt((12.0, 12.0))
    pred = _perfect_pred(gt, k=2)
    pred[:, 0, 0, 15, 1] += 3.5  # pair 0: A off at 8 s
    pred[:, 1, 1, 15, 1] += 3.5  # pair 1: B off at 8 s
    res = waymo_displacement_metrics(pred, np.ones((1, 2)), gt)
    np.testing.assert_array_equal(res.miss[0], [0.0, 0.0, 1.0])


@pytest.mark.unit
def test_only_six_best_scored_pairs_count() -> None:
    gt = _gt((12.0, 12.0))
    pred = _perfect_pred(gt, k=7)
    pred[:, :6, :, :, 1] += 10.0  # only pair 6 is right, and it has the lowest score
    scores = np.array([[0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.1]])
    assert waymo_displacement_metrics(pred, scores, gt).miss_rate_mean == 1.0
    assert waymo_displacement_metrics(pred, scores, gt, max_predictions=7).miss_rate_mean == 0.0


@pytest.mark.unit
def test_invalid_ground_truth_at_the_step_is_not_evaluated() -> None:
    gt0 = _gt((12.0, 12.0))
    valid = gt0.valid.copy()
    valid[0, 1, gt0.track_index(5)] = False
    gt = WaymoGroundTruth.build(gt0.xy, valid, CURRENT, heading_rad=gt0.heading_rad, speed_mps=gt0.speed_mps)
    res = waymo_displacement_metrics(_perfect_pred(gt), np.ones((1, 6)), gt)
    assert np.isnan(res.miss[0, 0]) and res.miss[0, 1] == 0.0


@pytest.mark.unit
def test_build_estimates_heading_and_speed() -> None:
    gt0 = _gt((12.0, 5.0))
    gt = WaymoGroundTruth.build(gt0.xy, gt0.valid, CURRENT)
    np.testing.assert_allclose(gt.speed_mps[0, :, CURRENT], [12.0, 5.0])
    np.testing.assert_allclose(gt.heading_rad[0, :, CURRENT:], 0.0, atol=1e-12)
    fixed = WaymoGroundTruth.build(gt0.xy, gt0.valid, CURRENT, current_speed_mps=np.array([[0.5, 0.5]]))
    np.testing.assert_allclose(fixed.speed_mps[0, :, CURRENT], [0.5, 0.5])


def _official_ap(conf: np.ndarray, tp: np.ndarray, total: int) -> float:
    """Reference: the official backward sweep over the PR curve (FP first among equal confidences)."""
    order = sorted(range(len(conf)), key=lambda i: (-conf[i], bool(tp[i])))
    cum, prs = 0, []
    for rank, i in enumerate(order):
        cum += int(tp[i])
        prs.append((cum / (rank + 1), cum / total))
    hp, hr = prs[-1]
    area = 0.0
    for p, r in reversed(prs):
        if p > hp:
            area += hp * (hr - r)
            hp, hr = p, r
    return area + hr * hp


@pytest.mark.unit
def test_average_precision_hand_computed() -> None:
    # P = 1, 1/2, 2/3, 2/4, 3/5 at R = .25, .25, .5, .5, .75 (4 positives, one never found).
    # Interpolated: 1 on (0, .25], 2/3 on (.25, .5], 3/5 on (.5, .75] -> AP = .25 + 1/6 + .15 = 17/30.
    conf = np.array([0.9, 0.8, 0.7, 0.6, 0.5])
    tp = np.array([True, False, True, False, True])
    assert average_precision(conf, tp, 4) == pytest.approx(17 / 30)
    # Equal confidences: the false positive comes first.
    assert average_precision(np.array([0.5, 0.5]), np.array([True, False]), 1) == pytest.approx(0.5)
    assert average_precision(np.array([]), np.array([], bool), 0) == 0.0


@pytest.mark.unit
def test_average_precision_matches_the_official_sweep() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        m = int(rng.integers(1, 30))
        conf = np.round(rng.uniform(size=m), 1)  # coarse, so ties happen
        tp = rng.uniform(size=m) < 0.4
        total = int(tp.sum()) + int(rng.integers(0, 3)) or 1
        assert average_precision(conf, tp, total) == pytest.approx(_official_ap(conf, tp, total))


def _classify(end_xy, end_heading, version, speed=10.0, start_heading=0.0):
    return TrajectoryType(
        int(
            classify_trajectory_type(
                np.zeros(2), start_heading, speed, np.asarray(end_xy, float), end_heading, speed, version
            )
        )
    )


REV = BucketVersion.REVISED_2024_03
ORIG = BucketVersion.ORIGINAL_2021


@pytest.mark.unit
@pytest.mark.parametrize("version", [ORIG, REV], ids=["2021", "2024"])
@pytest.mark.parametrize(
    ("end_xy", "end_heading", "speed", "expected"),
    [
        ((1.0, 0.0), 0.0, 0.5, TrajectoryType.STATIONARY),
        ((30.0, 0.0), 0.0, 10.0, TrajectoryType.STRAIGHT),
        ((30.0, -6.0), 0.0, 10.0, TrajectoryType.STRAIGHT_RIGHT),
        ((30.0, 6.0), 0.0, 10.0, TrajectoryType.STRAIGHT_LEFT),
        ((15.0, 15.0), math.pi / 2, 10.0, TrajectoryType.LEFT_TURN),
        ((15.0, -15.0), -math.pi / 2, 10.0, TrajectoryType.RIGHT_TURN),
        ((-6.0, 8.0), math.pi, 10.0, TrajectoryType.LEFT_U_TURN),
        ((-6.0, -8.0), -math.pi + 0.01, 10.0, TrajectoryType.RIGHT_U_TURN),
    ],
    ids=["stationary", "straight", "straight-right", "straight-left", "left", "right", "left-u", "right-u"],
)
def test_bucket_classification(end_xy, end_heading, speed, expected, version) -> None:
    assert _classify(end_xy, end_heading, version, speed) is expected


@pytest.mark.unit
def test_bucket_versions_differ_where_the_constants_changed() -> None:
    # Lateral 4 m: straight under the original 5 m limit, straight-left under the revised 2.5 m.
    assert _classify((30.0, 4.0), 0.0, ORIG) is TrajectoryType.STRAIGHT
    assert _classify((30.0, 4.0), 0.0, REV) is TrajectoryType.STRAIGHT_LEFT
    # Stationary: 4 m travelled at low speed is below the original 5 m but not the revised 3 m.
    assert _classify((4.0, 0.0), 0.0, ORIG, speed=1.0) is TrajectoryType.STATIONARY
    assert _classify((4.0, 0.0), 0.0, REV, speed=1.0) is TrajectoryType.STRAIGHT
    # U-turn: 2 m backwards is a u-turn for the revised 0 m limit, a plain left turn for the original -5 m.
    assert _classify((-2.0, 8.0), math.pi, ORIG) is TrajectoryType.LEFT_TURN
    assert _classify((-2.0, 8.0), math.pi, REV) is TrajectoryType.LEFT_U_TURN
    # Heading wrap: heading 3.0 -> -3.0 (0.28 rad of real change) is straight only when normalised.
    h0 = 3.0
    end = 30.0 * np.array([math.cos(h0), math.sin(h0)]) + np.array([-math.sin(h0), math.cos(h0)])
    assert _classify(end, -3.0, ORIG, start_heading=h0) is TrajectoryType.LEFT_TURN
    assert _classify(end, -3.0, REV, start_heading=h0) is TrajectoryType.STRAIGHT
    # Right turn: the original also requires the heading to turn right.
    assert _classify((10.0, -3.0), 1.0, ORIG) is TrajectoryType.LEFT_TURN
    assert _classify((10.0, -3.0), 1.0, REV) is TrajectoryType.RIGHT_TURN


@pytest.mark.unit
def test_joint_bucket_priority() -> None:
    t = TrajectoryType
    types = np.array(
        [
            [t.STRAIGHT, t.LEFT_TURN],
            [t.RIGHT_U_TURN, t.STATIONARY],
            [-1, t.STRAIGHT],
            [-1, -1],
            [t.LEFT_TURN, t.RIGHT_TURN],
        ]
    )
    np.testing.assert_array_equal(
        joint_trajectory_type(types), [t.LEFT_TURN, t.RIGHT_TURN, t.STRAIGHT, -1, t.LEFT_TURN]
    )
    assert joint_trajectory_type(types, bin_right_u_turn=False)[1] == t.RIGHT_U_TURN


@pytest.mark.unit
@pytest.mark.parametrize("version", [ORIG, REV], ids=["2021", "2024"])
def test_map_first_hit_only_and_version_is_reported(version: BucketVersion) -> None:
    # Two straight samples. Sample 0: hits at scores .9 and .8 (the second counts as a false positive).
    # Sample 1: a miss at .7, a hit at .6. PR: (1, .5), (.5, .5), (1/3, .5), (.5, 1) -> AP = .5 + .25 = .75.
    gt = _gt((12.0, 12.0), n=2)
    pred = _perfect_pred(gt, k=2)
    pred[1, 0, 0, :, 1] += 5.0
    scores = np.array([[0.9, 0.8], [0.7, 0.6]])
    res = waymo_mean_average_precision(pred, scores, gt, version, steps=(StepThresholds(15, 3.0, 6.0),))
    assert res.version is version
    np.testing.assert_array_equal(res.buckets, [TrajectoryType.STRAIGHT, TrajectoryType.STRAIGHT])
    assert res.ap[0, TrajectoryType.STRAIGHT] == pytest.approx(0.75)
    assert np.isnan(res.ap[0, TrajectoryType.LEFT_TURN])
    assert res.map == pytest.approx(0.75) and res.num_trajectories[0, TrajectoryType.STRAIGHT] == 2


@pytest.mark.unit
def test_map_refuses_a_missing_version() -> None:
    gt = _gt((12.0, 12.0))
    with pytest.raises(ValueError, match="BucketVersion"):
        waymo_mean_average_precision(_perfect_pred(gt), np.ones((1, 6)), gt, "waymo-2024-03")  # type: ignore[arg-type]


@pytest.mark.unit
def test_classify_ground_truth_from_store_like_positions() -> None:
    # Agent frames: heading +y at the current step. A: straight history, then a quarter-circle left turn
    # of radius 20 m. B: stands still. Headings and speeds are estimated from positions.
    xy = np.zeros((1, 2, T_TRACK, 2))
    xy[0, 0, : CURRENT + 1, 1] = (np.arange(CURRENT + 1) - CURRENT) * 1.0
    theta = np.linspace(0.0, math.pi / 2, T_TRACK - CURRENT)[1:]
    xy[0, 0, CURRENT + 1 :, 0] = -20.0 * (1.0 - np.cos(theta))
    xy[0, 0, CURRENT + 1 :, 1] = 20.0 * np.sin(theta)
    gt = WaymoGroundTruth.build(
        xy, np.ones((1, 2, T_TRACK), bool), CURRENT, current_heading_rad=np.full((1, 2), math.pi / 2)
    )
    for version in BucketVersion:
        types = classify_ground_truth(gt, version)
        np.testing.assert_array_equal(types[0], [TrajectoryType.LEFT_TURN, TrajectoryType.STATIONARY])

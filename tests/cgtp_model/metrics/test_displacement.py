"""Joint and marginal minADE / minFDE / MR on hand-built cases."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cgtp_model.metrics import (
    MetricInputError,
    joint_displacement_metrics,
    marginal_displacement_metrics,
)


def _straight_gt(n: int = 1, t: int = 30) -> np.ndarray:
    """(n, 2, t, 2): A drives along +y at 1 m/step, B along +x from (5, 0)."""
    steps = np.arange(1, t + 1, dtype=np.float64)
    gt = np.zeros((n, 2, t, 2))
    gt[:, 0, :, 1] = steps
    gt[:, 1, :, 0] = 5.0 + steps
    return gt


@pytest.mark.unit
def test_perfect_prediction_gives_zero_and_no_miss() -> None:
    gt = _straight_gt(n=3)
    pred = np.repeat(gt[:, None], 4, axis=1)
    res = joint_displacement_metrics(pred, gt)
    np.testing.assert_allclose(res.min_ade_m, 0.0)
    np.testing.assert_allclose(res.min_fde_m, 0.0)
    np.testing.assert_array_equal(res.miss, 0.0)
    assert res.mean_min_ade_m == 0.0 and res.mean_min_fde_m == 0.0 and res.miss_rate == 0.0
    assert res.num_evaluated == 3


@pytest.mark.unit
@pytest.mark.parametrize(
    ("final_error_m", "missed"), [(2.01, 1.0), (1.99, 0.0), (2.0, 0.0)], ids=["2.01", "1.99", "2.0"]
)
def test_final_error_on_one_agent_of_the_best_pair(final_error_m: float, missed: float) -> None:
    gt = _straight_gt()
    pred = np.repeat(gt[:, None], 2, axis=1).copy()
    pred[0, 0, 0, -1, 0] += final_error_m  # best pair: only A's final point is off, laterally
    pred[0, 1, :, :, 0] += 10.0  # the other pair is far off for both agents
    res = joint_displacement_metrics(pred, gt)
    assert res.miss[0] == missed
    assert res.best_fde_index[0] == 0
    assert res.min_fde_m[0] == pytest.approx(final_error_m / 2)  # mean over the two agents


@pytest.mark.unit
def test_miss_when_every_kappa_has_one_agent_off() -> None:
    gt = _straight_gt()
    pred = np.repeat(gt[:, None], 2, axis=1).copy()
    pred[0, 0, 0, -1, 0] += 2.5  # kappa 0: A off
    pred[0, 1, 1, -1, 0] += 2.5  # kappa 1: B off
    joint = joint_displacement_metrics(pred, gt)
    marginal = marginal_displacement_metrics(pred, gt)
    assert joint.miss[0] == 1.0
    np.testing.assert_array_equal(marginal.miss[0], [0.0, 0.0])  # each agent alone has a good kappa


@pytest.mark.unit
def test_min_ade_uses_the_same_kappa_for_both_agents() -> None:
    # One step, truth at the origin for both. kappa 0: A exact, B 4 m off (pair ADE 2.0);
    # kappa 1: A 3 m off, B exact (pair ADE 1.5). Joint minADE = 1.5 at kappa 1, while the per-agent
    # minima (0 and 0, from different kappas) would give 0.
    gt = np.zeros((1, 2, 1, 2))
    pred = np.zeros((1, 2, 2, 1, 2))
    pred[0, 0, 1, 0] = [4.0, 0.0]
    pred[0, 1, 0, 0] = [0.0, 3.0]
    joint = joint_displacement_metrics(pred, gt)
    marginal = marginal_displacement_metrics(pred, gt)
    assert joint.min_ade_m[0] == pytest.approx(1.5)
    assert joint.best_ade_index[0] == 1
    np.testing.assert_allclose(marginal.min_ade_m[0], [0.0, 0.0])
    assert marginal.pooled_min_ade_m == 0.0
    # The same holds for minFDE (one step: the final error is the error): the marginal form (mean of each
    # agent's own minimum over kappa) would give 0.
    assert joint.min_fde_m[0] == pytest.approx(1.5) and joint.mean_min_fde_m == pytest.approx(1.5)
    assert joint.best_fde_index[0] == 1
    np.testing.assert_allclose(marginal.min_fde_m[0], [0.0, 0.0])


@pytest.mark.unit
def test_invalid_steps_are_masked_and_final_step_is_last_valid() -> None:
    gt = np.zeros((1, 2, 3, 2))
    valid = np.ones((1, 2, 3), dtype=bool)
    valid[0, 1, 2] = False  # B's last step is missing
    pred = np.zeros((1, 1, 2, 3, 2))
    pred[0, 0, 1, 1] = [1.0, 0.0]  # B is 1 m off at step 1, its last valid step
    pred[0, 0, 1, 2] = [100.0, 0.0]  # ignored: invalid step
    res = joint_displacement_metrics(pred, gt, valid)
    assert res.min_fde_m[0] == pytest.approx(0.5)  # (0 + 1) / 2
    assert res.min_ade_m[0] == pytest.approx((0.0 + 0.5) / 2)  # A: 0; B: (0 + 1) / 2 valid steps


@pytest.mark.unit
def test_sample_without_valid_future_is_not_evaluated() -> None:
    gt = _straight_gt(n=2)
    valid = np.ones((2, 2, 30), dtype=bool)
    valid[1, 0] = False
    pred = np.repeat(gt[:, None], 1, axis=1)
    res = joint_displacement_metrics(pred, gt, valid)
    assert res.num_evaluated == 1
    assert np.isnan(res.min_ade_m[1]) and np.isnan(res.miss[1]) and res.best_ade_index[1] == -1
    assert res.mean_min_ade_m == 0.0


@pytest.mark.unit
def test_max_predictions_keeps_best_scored_pairs() -> None:
    gt = _straight_gt()
    pred = np.repeat(gt[:, None], 3, axis=1).copy()
    pred[0, 0] += 5.0
    pred[0, 1] += 5.0  # the exact pair (index 2) has the lowest score
    scores = np.array([[0.5, 0.4, 0.1]])
    assert joint_displacement_metrics(pred, gt, scores=scores).min_fde_m[0] == 0.0
    top2 = joint_displacement_metrics(pred, gt, scores=scores, max_predictions=2)
    assert top2.min_fde_m[0] > 5.0 and top2.miss[0] == 1.0


@pytest.mark.unit
@pytest.mark.parametrize(
    ("pred_shape", "gt_shape"),
    [((1, 2, 3, 30, 2), (1, 2, 30, 2)), ((1, 2, 2, 30, 2), (1, 2, 29, 2)), ((1, 2, 2, 30), (1, 2, 30, 2))],
    ids=["three-agents", "time-mismatch", "no-xy-axis"],
)
def test_bad_shapes_raise(pred_shape: tuple[int, ...], gt_shape: tuple[int, ...]) -> None:
    with pytest.raises(MetricInputError):
        joint_displacement_metrics(np.zeros(pred_shape), np.zeros(gt_shape))


@pytest.mark.unit
def test_nan_input_raises() -> None:
    gt = _straight_gt()
    pred = np.repeat(gt[:, None], 1, axis=1).copy()
    pred[0, 0, 0, 0, 0] = np.nan
    with pytest.raises(MetricInputError, match="NaN"):
        joint_displacement_metrics(pred, gt)


@pytest.mark.unit
def test_accepts_torch_tensors() -> None:
    torch = pytest.importorskip("torch")
    gt = _straight_gt()
    pred = np.repeat(gt[:, None], 2, axis=1).copy()
    pred[0, 0, 0, -1, 0] += 2.01
    pred[0, 1] += 10.0
    res = joint_displacement_metrics(torch.tensor(pred, requires_grad=True), torch.tensor(gt))
    assert res.miss[0] == 1.0


@pytest.mark.integration
def test_metrics_import_without_torch() -> None:
    code = "import sys; sys.modules['torch'] = None; import cgtp_model.metrics; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"

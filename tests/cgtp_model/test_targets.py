"""Known answers for the label-derived tensors and the joint pairs: positives, joint target, pair scores, L_joint."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from cgtp_model.config import LossConfig, ModelConfig
from cgtp_model.data import PairBatch, StoreDataset
from cgtp_model.losses import joint_loss
from cgtp_model.model import CGTPModel
from cgtp_model.modules.cgpnet import pair_log_scores
from cgtp_model.modules.frames import frame_transform
from cgtp_model.modules.targets import joint_target, nearest_candidates
from tests.cgtp_model.store_builder import TINY_DIMS


@pytest.mark.unit
def test_nearest_candidates_known_answer() -> None:
    goal_xy = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [3.0, 0.0], [0.0, 2.5], [1.1, 1.0], [-2.0, 0.0]]])
    valid = torch.tensor([[True, False, True, True, True, True]])
    point = torch.tensor([[1.0, 1.0]])  # on top of candidate 1, which is invalid
    # distances: 0 -> 1.414, 2 -> 2.236, 3 -> 1.803, 4 -> 0.1, 5 -> 3.162
    assert nearest_candidates(goal_xy, valid, point, 3).tolist() == [[4, 0, 3]]
    # Fewer valid candidates than asked: the invalid one comes last.
    few = torch.tensor([[False, False, True, False, True, False]])
    out = nearest_candidates(goal_xy, few, point, 3)
    assert out[0, :2].tolist() == [4, 2] and not bool(few[0, out[0, 2]])


def _brute_force_target(cand_a: np.ndarray, va: np.ndarray, cand_b: np.ndarray, vb: np.ndarray, end_a: np.ndarray,
                        end_b: np.ndarray) -> tuple[int, int]:
    best, arg = math.inf, (-1, -1)
    for q, k in itertools.product(range(cand_b.shape[0]), range(cand_b.shape[1])):
        if va[q] and vb[q, k]:
            d = np.linalg.norm(cand_a[q] - end_a) + np.linalg.norm(cand_b[q, k] - end_b)
            if d < best:
                best, arg = d, (q, k)
    return arg


@pytest.mark.unit
def test_joint_target_is_a_major_on_a_hand_built_3x3_case() -> None:
    cand_a = torch.tensor([[[0.0, 10.0], [0.0, 20.0], [0.0, 30.0]]])  # A's 3 goals
    end_a = torch.tensor([[0.0, 29.0]])  # nearest: A's goal q = 2
    cand_b = torch.zeros(1, 3, 3, 2)
    cand_b[0, :, :, 1] = torch.tensor([[5.0, 6.0, 7.0], [5.0, 6.5, 8.0], [12.0, 7.0, 9.0]])
    end_b = torch.tensor([[0.0, 12.0]])  # under q = 2, B's goal k = 0 matches exactly
    valid_a = torch.ones(1, 3, dtype=torch.bool)
    valid_b = torch.ones(1, 3, 3, dtype=torch.bool)
    target = joint_target(cand_a, valid_a, cand_b, valid_b, end_a, end_b)
    assert target.tolist() == [2 * 3 + 0]  # kappa = 3 q + k = 6; B-major would give 3 k + q = 2
    # An invalid pair never wins, even when it is exact.
    cand_b[0, 1, 1] = torch.tensor([0.0, 12.0])
    cand_a2 = cand_a.clone()
    cand_a2[0, 1] = end_a[0]
    valid_b[0, 1, 1] = False
    assert joint_target(cand_a2, valid_a, cand_b, valid_b, end_a, end_b).tolist() == [6]
    valid_b[0, 1, 1] = True
    assert joint_target(cand_a2, valid_a, cand_b, valid_b, end_a, end_b).tolist() == [1 * 3 + 1]


@pytest.mark.unit
def test_joint_target_and_scores_agree_on_a_non_square_case() -> None:
    rng = np.random.default_rng(3)
    q, s = 2, 3
    cand_a, cand_b = rng.normal(size=(4, q, 2)) * 5, rng.normal(size=(4, q, s, 2)) * 5
    end_a, end_b = rng.normal(size=(4, 2)) * 5, rng.normal(size=(4, 2)) * 5
    va, vb = np.ones((4, q), bool), rng.random((4, q, s)) < 0.8
    target = joint_target(*(torch.tensor(x) for x in (cand_a, va, cand_b, vb, end_a, end_b)))
    log_a, log_b = torch.tensor(rng.normal(size=(4, q))), torch.tensor(rng.normal(size=(4, q, s)))
    scores = pair_log_scores(log_a, log_b)
    for i in range(4):
        qi, ki = _brute_force_target(cand_a[i], va[i], cand_b[i], vb[i], end_a[i], end_b[i])
        assert int(target[i]) == qi * s + ki
        for qq, kk in itertools.product(range(q), range(s)):
            assert float(scores[i, qq * s + kk]) == pytest.approx(float(log_a[i, qq] + log_b[i, qq, kk]))


@pytest.mark.unit
def test_training_pairs_are_the_inference_pairs(tiny_store: Path) -> None:
    # _joint_scores must score the 25 pairs inference would form (same goals of A, same goals of B per
    # query), A-major, with the target at the pair nearest to both true endpoints.
    batch: PairBatch = next(iter(StoreDataset(tiny_store, batch_size=6, shuffle=False)))
    torch.manual_seed(0)
    model = CGTPModel(TINY_DIMS, ModelConfig(), LossConfig())
    out = model(batch)
    assert out.joint_log_score is not None and out.joint_target is not None
    a, b = batch.a, batch.b
    with torch.no_grad():
        enc_a, enc_b, _, _ = model.encode(batch)
        goals_a, goals_b = model.cgpnet(enc_a, enc_b, a.goal_xy, a.goal_valid, b.goal_xy, b.goal_valid,
                                        frame_transform(a.world_to_agent, b.world_to_agent))
    want = pair_log_scores(goals_a.log_prob[:, 0], goals_b.log_prob)
    assert torch.allclose(out.joint_log_score.detach(), want, atol=1e-5)
    for i in range(len(batch)):
        cand_a = a.goal_xy[i, goals_a.index[i, 0]].numpy()
        cand_b = b.goal_xy[i][goals_b.index[i]].numpy()  # (q, k, 2)
        qi, ki = _brute_force_target(cand_a, goals_a.valid[i, 0].numpy(), cand_b, goals_b.valid[i].numpy(),
                                     a.true_endpoint[i].numpy(), b.true_endpoint[i].numpy())
        assert int(out.joint_target[i]) == 5 * qi + ki


@pytest.mark.unit
def test_joint_loss_value() -> None:
    p = torch.tensor([[0.5, 0.2, 0.2, 0.1], [0.4, 0.3, 0.2, 0.1]], dtype=torch.float64)
    target = torch.tensor([1, 3])
    # BCE against one positive: -log p_t - sum_{j != t} log(1 - p_j)
    s0 = -math.log(0.2) - math.log(0.5) - math.log(0.8) - math.log(0.9)
    s1 = -math.log(0.1) - math.log(0.6) - math.log(0.7) - math.log(0.8)
    both = torch.ones(2, dtype=torch.bool)
    assert float(joint_loss(p.log(), target, both, "positives")) == pytest.approx((s0 + s1) / 2, rel=1e-9)
    assert float(joint_loss(p.log(), target, both, "candidates")) == pytest.approx((s0 + s1) / 8, rel=1e-9)
    first = torch.tensor([True, False])
    assert float(joint_loss(p.log(), target, first, "positives")) == pytest.approx(s0, rel=1e-9)

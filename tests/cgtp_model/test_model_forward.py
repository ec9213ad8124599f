"""The training pass and inference of the models on known answers: frames, positives, leakage, AMP dtypes."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cgtp_model.baselines.constant_velocity import ConstantVelocity
from cgtp_model.config import LossConfig, ModelConfig
from cgtp_model.data import AgentBatch, PairBatch, StoreDataset
from cgtp_model.losses import compute_losses, goal_loss
from cgtp_model.model import CGTPModel
from cgtp_model.modules.cgpnet import GoalHead
from cgtp_model.outputs import PairPrediction, TrainOutput
from cgtp_model.registry import build_model
from tests.cgtp_model.store_builder import TINY_DIMS

MODELS = ("cgtp", "tnt", "lstm-ed", "vectornet-nognn", "vectornet")


@pytest.fixture(scope="module")
def batch(tiny_store: Path) -> PairBatch:
    return next(iter(StoreDataset(tiny_store, batch_size=6, shuffle=False)))


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _with_frames(batch: PairBatch, w2a_a: list[float], w2a_b: list[float]) -> PairBatch:
    """The batch with A's and B's world_to_agent replaced (the same for every sample)."""
    n = len(batch)
    a = replace(batch.a, world_to_agent=torch.tensor([w2a_a] * n, dtype=torch.float64))
    b = replace(batch.b, world_to_agent=torch.tensor([w2a_b] * n, dtype=torch.float64))
    return replace(batch, a=a, b=b)


@pytest.mark.unit
def test_training_query_is_a_true_endpoint_moved_from_a_frame_into_b_frame(batch: PairBatch) -> None:
    # Frames rotated (0.7 vs -1.9 rad) and shifted (42 m) apart, so A->B and B->A differ clearly.
    w2a_a, w2a_b = [100.0, -50.0, 0.7], [130.0, -20.0, -1.9]
    moved = _with_frames(batch, w2a_a, w2a_b)
    torch.manual_seed(0)
    model = CGTPModel(TINY_DIMS, ModelConfig(), LossConfig(joint=False))
    seen: list[torch.Tensor] = []
    original = model.cgpnet.b_seg.query_term

    def record(query_xy: torch.Tensor) -> torch.Tensor:
        seen.append(query_xy.detach().clone())
        return original(query_xy)

    model.cgpnet.b_seg.query_term = record  # type: ignore[method-assign]
    model(moved)
    assert seen, "B's seg head received no query"
    # Independently: A's endpoint (A's frame) -> world -> B's frame, p_agent = R(angle) (p_world - o).
    end_a = moved.a.true_endpoint.double().numpy()
    world = end_a @ _rot(w2a_a[2]) + np.array(w2a_a[:2])  # p_world = R(-angle) p_agent + o
    expected = (world - np.array(w2a_b[:2])) @ _rot(w2a_b[2]).T
    assert seen[0].shape == (len(batch), 1, 2)
    np.testing.assert_allclose(seen[0][:, 0].double().numpy(), expected, atol=1e-3)


def _nearest(goal_xy: torch.Tensor, valid: torch.Tensor, point: torch.Tensor, count: int) -> list[list[int]]:
    """Reference: indices of the ``count`` nearest valid candidates, per sample, by numpy sorting."""
    out = []
    for i in range(goal_xy.shape[0]):
        d = np.linalg.norm(goal_xy[i].numpy() - point[i].numpy(), axis=-1)
        d[~valid[i].numpy()] = np.inf
        out.append(sorted(np.argsort(d, kind="stable")[:count].tolist()))
    return out


@pytest.mark.unit
def test_each_agent_positives_are_its_own_nearest_candidates(batch: PairBatch) -> None:
    torch.manual_seed(0)
    out = CGTPModel(TINY_DIMS, ModelConfig(), LossConfig())(batch)
    a, b = batch.a, batch.b
    want_a = _nearest(a.goal_xy, a.goal_valid, a.true_endpoint, 5)
    want_b = _nearest(b.goal_xy, b.goal_valid, b.true_endpoint, 5)
    assert want_a != want_b  # the case tells the agents apart
    assert [sorted(r) for r in out.a_positive_index.tolist()] == want_a
    assert [sorted(r) for r in out.b_positive_index.tolist()] == want_b


def _goal_loss_reference(log_prob: np.ndarray, positives: np.ndarray, offsets: np.ndarray, agent: AgentBatch) -> float:
    """L^g by the formula: sum of BCE over valid candidates / #positives, mean over samples, + offset MSE."""
    valid = agent.goal_valid.numpy()
    end = agent.true_endpoint.double().numpy()
    xy = agent.goal_xy.double().numpy()
    cls, sq = [], []
    for i in range(log_prob.shape[0]):
        p = np.exp(log_prob[i].astype(np.float64))
        target = np.zeros_like(p)
        target[positives[i]] = 1.0
        bce = -(target * np.log(p) + (1 - target) * np.log1p(-p))
        cls.append(bce[valid[i]].sum() / len(positives[i]))
        sq.extend(((offsets[i] - (end[i] - xy[i, positives[i]])) ** 2).mean(axis=-1).tolist())
    return float(np.mean(cls) + np.mean(sq))


@pytest.mark.unit
def test_goal_b_uses_b_positives_not_a_positives(batch: PairBatch) -> None:
    # A hand-built training output whose A positives are far from B's: the loss of B must use B's own.
    b = batch.b
    n, k = b.goal_xy.shape[:2]
    pos_b = torch.tensor(_nearest(b.goal_xy, b.goal_valid, b.true_endpoint, 5))
    pos_a = (pos_b + 17) % k
    logits = torch.zeros(n, k).scatter(1, pos_b, 4.0).masked_fill(~b.goal_valid, -1e9)
    lp_b = torch.log_softmax(logits, dim=-1)
    off_b = torch.full((n, 5, 2), 0.25)
    zeros = torch.zeros(n, 5, 2)
    traj = torch.zeros(n, TINY_DIMS.t_fut, 2)
    out = TrainOutput(a_log_prob=lp_b, a_positive_index=pos_a, a_positive_offset=zeros, b_log_prob=lp_b,
                      b_positive_index=pos_b, b_positive_offset=off_b, joint_log_score=None, joint_target=None,
                      traj_a=traj, traj_b=traj)
    config = LossConfig(joint=False)
    got = float(compute_losses(out, batch, config).goal_b)
    want = _goal_loss_reference(lp_b.numpy(), pos_b.numpy(), off_b.numpy(), b)
    assert got == pytest.approx(want, rel=1e-5)
    wrong = _goal_loss_reference(lp_b.numpy(), pos_a.numpy(), off_b.numpy(), b)
    assert abs(wrong - want) > 1.0  # the positives swap would show
    mask = torch.ones(n, dtype=torch.bool)
    assert float(goal_loss(lp_b, pos_b, off_b, b, mask, "positives")) == pytest.approx(want, rel=1e-5)


def _scramble_future(batch: PairBatch, seed: int) -> PairBatch:
    """Every label of the batch replaced by noise: futures, their masks, goal targets, offsets, has_future."""
    g = torch.Generator().manual_seed(seed)

    def agent(x: AgentBatch) -> AgentBatch:
        return replace(
            x,
            future_xy=torch.randn(x.future_xy.shape, generator=g) * 50.0,
            future_valid=torch.rand(x.future_valid.shape, generator=g) < 0.5,
            goal_target_index=torch.randint(0, x.goal_xy.shape[1], x.goal_target_index.shape, generator=g),
            goal_target_offset=torch.randn(x.goal_target_offset.shape, generator=g),
        )

    return replace(batch, a=agent(batch.a), b=agent(batch.b), has_future=~batch.has_future)


def _assert_identical(p: PairPrediction, q: PairPrediction) -> None:
    for f in fields(PairPrediction):
        assert torch.equal(getattr(p, f.name), getattr(q, f.name)), f.name


@pytest.mark.unit
@pytest.mark.parametrize("name", [*MODELS, "constant-velocity"])
def test_scrambling_every_future_field_leaves_predictions_bit_identical(name: str, batch: PairBatch) -> None:
    torch.manual_seed(0)
    if name == "constant-velocity":
        predictor = ConstantVelocity(TINY_DIMS.t_fut)
        ref = predictor.predict(batch)
        _assert_identical(ref, predictor.predict(_scramble_future(batch, 1)))
        return
    model = build_model(name, TINY_DIMS, ModelConfig(), LossConfig(joint=name == "cgtp")).eval()
    ref = model.predict(batch)
    for seed in (1, 2):
        _assert_identical(ref, model.predict(_scramble_future(batch, seed)))
    # ... while the labels do reach the training pass (the scramble is not a no-op).
    if name in ("cgtp", "tnt"):
        assert not torch.equal(model(batch).traj_a, model(_scramble_future(batch, 1)).traj_a)  # type: ignore[union-attr]


@pytest.mark.unit
def test_goal_logits_and_offsets_stay_float32_under_bf16_autocast(batch: PairBatch) -> None:
    torch.manual_seed(0)
    model = CGTPModel(TINY_DIMS, ModelConfig(), LossConfig())
    head: GoalHead = model.cgpnet.a_seg
    pre = torch.randn(4, 7, head.input.out_features)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits = head.finish(pre)
        offsets = model.cgpnet.a_reg.finish(pre)
        lp = model.cgpnet.log_prob(model.cgpnet.a_seg, model.encode(batch)[0], batch.a.goal_xy, batch.a.goal_valid)
    assert logits.dtype == torch.float32 and offsets.dtype == torch.float32 and lp.dtype == torch.float32
    # Finer than bf16: the values are not all representable with 8 bits of mantissa.
    assert not torch.equal(logits, logits.bfloat16().float())

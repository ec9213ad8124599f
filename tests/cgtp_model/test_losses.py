"""Loss terms: switches, masks, and a one-batch overfit."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from cgtp_model.baselines.tnt import TNTModel
from cgtp_model.config import LossConfig, ModelConfig
from cgtp_model.data import PairBatch, StoreDataset
from cgtp_model.losses import compute_losses, goal_loss
from cgtp_model.model import CGTPModel
from tests.cgtp_model.store_builder import TINY_DIMS


@pytest.fixture(scope="module")
def batch(tiny_store: Path) -> PairBatch:
    return next(iter(StoreDataset(tiny_store, batch_size=8, shuffle=False)))


@pytest.mark.unit
@pytest.mark.parametrize("term", ["goal_a", "goal_b", "joint", "traj"])
def test_each_term_can_be_switched_off(batch: PairBatch, term: str) -> None:
    torch.manual_seed(0)
    config = replace(LossConfig(), **{term: False})
    model = CGTPModel(TINY_DIMS, ModelConfig(), config)
    terms = compute_losses(model(batch), batch, config)
    assert float(getattr(terms, term).detach()) == 0.0
    others = [t for t in ("goal_a", "goal_b", "joint", "traj") if t != term]
    assert all(float(getattr(terms, t).detach()) > 0 for t in others)
    expected = sum(getattr(terms, t) for t in others)
    assert torch.allclose(terms.total, expected)


@pytest.mark.unit
def test_tnt_has_no_joint_term(batch: PairBatch) -> None:
    model = TNTModel(TINY_DIMS, ModelConfig(), LossConfig())
    out = model(batch)
    assert out.joint_log_score is None
    assert float(compute_losses(out, batch, LossConfig()).joint) == 0.0


@pytest.mark.unit
def test_unlabelled_samples_do_not_count(batch: PairBatch) -> None:
    torch.manual_seed(0)
    model = CGTPModel(TINY_DIMS, ModelConfig(), LossConfig())
    out = model(batch)
    full = compute_losses(out, batch, LossConfig())
    masked = PairBatch(batch.a, batch.b, batch.has_future.clone(), batch.is_junction, batch.sample_id)
    masked.has_future[4:] = False
    half = compute_losses(out, masked, LossConfig())
    assert not torch.allclose(full.traj, half.traj)
    first = PairBatch(batch.a, batch.b, batch.has_future.clone(), batch.is_junction, batch.sample_id)
    first.has_future[:] = False
    none = compute_losses(out, first, LossConfig())
    assert float(none.total.detach()) == 0.0


@pytest.mark.unit
def test_goal_loss_is_small_when_the_mass_is_on_the_positive(batch: PairBatch) -> None:
    a = batch.a
    k = a.goal_xy.shape[1]
    target = a.goal_target_index[:, None]
    logits = torch.full((8, k), -20.0).scatter(1, target, 20.0)
    lp = torch.log_softmax(logits, -1)
    offsets = a.goal_target_offset[:, None, :]
    good = goal_loss(lp, target, offsets, a, torch.ones(8, dtype=torch.bool), "positives")
    bad = goal_loss(torch.log_softmax(torch.zeros(8, k), -1), target, offsets + 1.0, a,
                    torch.ones(8, dtype=torch.bool), "positives")
    assert float(good) < 1e-4 < float(bad)


@pytest.mark.slow
def test_one_batch_overfit_drops_the_loss_tenfold(tiny_store: Path) -> None:
    # One sample and one positive per agent, so that every term can approach zero (with 5 positives the
    # BCE on a softmax has a floor of -log(1/5) per agent). With two samples the tiny store's identical
    # lanes leave A's goal head only the attention feature to tell them apart: the loss then sits on a
    # plateau whose exit step is an accident of float rounding (thread count, CPU), so it is not used.
    # One sample falls from ~40 to ~0.01 by step 100 at any thread count; 200 steps leave a wide margin.
    batch = next(iter(StoreDataset(tiny_store, batch_size=1, shuffle=False)))
    torch.manual_seed(0)
    config = LossConfig(num_positives=1)
    model = CGTPModel(TINY_DIMS, ModelConfig(), config)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(200):
        terms = compute_losses(model(batch), batch, config)
        opt.zero_grad()
        terms.total.backward()
        opt.step()
        losses.append(float(terms.total.detach()))
    tail = sum(losses[-10:]) / 10
    assert tail < losses[0] / 10, (losses[0], tail)

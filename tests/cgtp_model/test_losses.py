"""Loss terms: switches, masks, and a one-batch overfit."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from cgtp_data.errors import ConfigError
from cgtp_model.baselines.tnt import TNTModel
from cgtp_model.config import LossConfig, ModelConfig
from cgtp_model.data import AgentBatch, PairBatch, StoreDataset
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


def _hand_agent(batch: PairBatch) -> AgentBatch:
    """One sample, 4 candidates on the x axis (the last invalid), true endpoint at candidate 1 + (0.1, 0.2)."""
    one = batch.a
    return replace(
        one,
        goal_xy=torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 0.0]]]),
        goal_valid=torch.tensor([[True, True, True, False]]),
        goal_target_index=torch.tensor([1]),
        goal_target_offset=torch.tensor([[0.1, 0.2]]),
    )


@pytest.mark.unit
@pytest.mark.parametrize("normalisation", ["project", "paper"])
def test_goal_loss_known_answer(batch: PairBatch, normalisation: str) -> None:
    agent = _hand_agent(batch)
    log_p = torch.tensor([[0.3, 0.5, 0.2, 1e-12]]).log()
    positives = torch.tensor([[1, 0]])  # the two nearest to the endpoint (1.1, 0.2)
    predicted = torch.tensor([[[0.1, 0.0], [1.0, 0.0]]])  # offsets at candidates 1 and 0
    # targets: endpoint - candidate = (0.1, 0.2) and (1.1, 0.2); squared errors (0 + 0.04) / 2, (0.01 + 0.04) / 2
    mse = (0.04 / 2 + 0.05 / 2) / 2
    bce_sum = -math.log(0.5) - math.log(0.3) - math.log(1 - 0.2)  # the invalid candidate does not count
    expected = bce_sum / (2 if normalisation == "project" else 3) + mse  # 2 positives, or 3 valid candidates
    norm = "candidates" if LossConfig(normalisation=normalisation).paper_normalisation else "positives"
    got = goal_loss(log_p, positives, predicted, agent, torch.ones(1, dtype=torch.bool), norm)
    assert float(got) == pytest.approx(expected, rel=1e-5)


@pytest.mark.unit
def test_paper_normalisation_reaches_every_term(batch: PairBatch) -> None:
    # normalisation = "paper": L_joint^g averaged over the 25 pairs (1/25 of the project's sum) and the goal
    # BCE averaged over the valid candidates; the older spelling goal_bce_norm = "candidates" is the same.
    torch.manual_seed(0)
    project, paper = LossConfig(), LossConfig(normalisation="paper")
    assert LossConfig(goal_bce_norm="candidates").paper_normalisation and not project.paper_normalisation
    with torch.no_grad():  # values only (float() of a tensor that requires grad warns)
        out = CGTPModel(TINY_DIMS, ModelConfig(), project)(batch)
        terms_project = compute_losses(out, batch, project)
        terms_paper = compute_losses(out, batch, paper)
    assert out.joint_log_score is not None and out.joint_log_score.shape[1] == 25
    assert float(terms_paper.joint) == pytest.approx(float(terms_project.joint) / 25, rel=1e-6)
    mask = batch.labelled
    for agent, lp, pos, off, term in ((batch.a, out.a_log_prob, out.a_positive_index, out.a_positive_offset,
                                       terms_paper.goal_a),
                                      (batch.b, out.b_log_prob, out.b_positive_index, out.b_positive_offset,
                                       terms_paper.goal_b)):
        assert float(term) == pytest.approx(float(goal_loss(lp, pos, off, agent, mask, "candidates")), rel=1e-6)
    assert float(terms_paper.goal_a) < float(terms_project.goal_a)
    with pytest.raises(ConfigError, match="normalisation"):
        LossConfig(normalisation="papers").validate()

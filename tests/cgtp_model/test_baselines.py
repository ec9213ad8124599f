"""The regression baselines: LSTM-ED, VectorNet(noGNN), VectorNet (shapes, pairs, loss, overfit, CLI smoke)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from cgtp_model.baselines.regression import (
    MarginalRegressionModel,
    ModeRegressionOutput,
    cat_agents,
    regression_losses,
)
from cgtp_model.baselines.vectornet import VectorNetModel
from cgtp_model.baselines.vectornet_nognn import VectorNetNoGNNModel
from cgtp_model.cli import eval as eval_cli
from cgtp_model.cli import train as train_cli
from cgtp_model.config import LossConfig, ModelConfig, load_run_config
from cgtp_model.data import PairBatch, StoreDataset
from cgtp_model.losses import compute_losses
from cgtp_model.model import CGTPModel
from cgtp_model.registry import build_model
from tests.cgtp_model.store_builder import TINY_DIMS

BASELINES = ("lstm-ed", "vectornet-nognn", "vectornet")
LOSS = load_run_config(train_cli.default_config_path("lstm-ed")).loss


@pytest.fixture(scope="module")
def batch(tiny_store: Path) -> PairBatch:
    return next(iter(StoreDataset(tiny_store, batch_size=8, shuffle=False)))


def _model(name: str, top_k: int = 5, hidden: int = 128) -> MarginalRegressionModel:
    torch.manual_seed(0)
    model = build_model(name, TINY_DIMS, ModelConfig(top_k=top_k, gru_hidden=hidden, mlp_hidden=hidden), LOSS)
    assert isinstance(model, MarginalRegressionModel)
    return model


@pytest.mark.unit
@pytest.mark.parametrize("name", BASELINES)
def test_modes_and_pairs_have_the_right_shapes(name: str, batch: PairBatch) -> None:
    model = _model(name).eval()
    out = model(batch)
    b, m, t = len(batch), 5, TINY_DIMS.t_fut
    assert out.traj_a.shape == out.traj_b.shape == (b, m, t, 2)
    assert torch.allclose(out.log_prob_a.exp().sum(dim=1), torch.ones(b), atol=1e-5)
    pred = model.predict(batch)
    assert pred.traj_a.shape == pred.traj_b.shape == (b, m * m, t, 2)
    assert (pred.score[:, :-1] >= pred.score[:, 1:]).all()
    assert torch.allclose(pred.score.sum(dim=1), torch.ones(b), atol=1e-5)
    # Pair kappa = M a + b combines A's mode a with B's mode b, scored by the product of their probabilities.
    rows = torch.arange(b)[:, None]
    mode_a, mode_b = pred.pair_index // m, pred.pair_index % m
    assert torch.allclose(pred.traj_a, out.traj_a[rows, mode_a], atol=1e-5)  # predict runs under no_grad
    assert torch.allclose(pred.traj_b, out.traj_b[rows, mode_b], atol=1e-5)
    expected = (out.log_prob_a[rows, mode_a] + out.log_prob_b[rows, mode_b]).exp()
    assert torch.allclose(pred.score, expected, atol=1e-6)
    assert torch.equal(pred.goal_a, pred.traj_a[:, :, -1])


@pytest.mark.unit
def test_single_mode_gives_one_pair_of_score_one(batch: PairBatch) -> None:
    pred = _model("vectornet", top_k=1).eval().predict(batch)
    assert pred.traj_a.shape == (len(batch), 1, TINY_DIMS.t_fut, 2)
    assert torch.allclose(pred.score, torch.ones(len(batch), 1))


@pytest.mark.unit
def test_lstm_ed_sees_only_its_own_history(batch: PairBatch) -> None:
    model = _model("lstm-ed").eval()
    ref = model(batch)
    other = replace(batch, a=replace(batch.a, agent_vectors=torch.randn_like(batch.a.agent_vectors),
                                     lane_vectors=torch.randn_like(batch.a.lane_vectors)),
                    b=replace(batch.b, history_xy=batch.b.history_xy + 3.0))
    out = model(other)
    assert torch.equal(out.traj_a, ref.traj_a)  # map, other agents and B's history do not reach A
    assert not torch.allclose(out.traj_b, ref.traj_b)  # B's own history does


@pytest.mark.unit
def test_vectornet_variants_differ_only_by_the_global_graph(batch: PairBatch) -> None:
    config = ModelConfig(position_scale_m=5.0)  # not the default, so a scale that is not passed on shows
    torch.manual_seed(0)
    with_gnn = build_model("vectornet", TINY_DIMS, config, LOSS)
    torch.manual_seed(1)
    without = build_model("vectornet-nognn", TINY_DIMS, config, LOSS)
    assert isinstance(with_gnn, VectorNetModel) and isinstance(without, VectorNetNoGNNModel)
    params_gnn = {n: p.shape for n, p in with_gnn.named_parameters()}
    params_no = {n: p.shape for n, p in without.named_parameters()}
    assert any(".attention." in n for n in params_gnn)
    # Parameters: the noGNN ones are VectorNet's minus the attention, by name and by shape.
    assert params_no == {n: shape for n, shape in params_gnn.items() if ".attention." not in n}
    # Input scaling: the same as CGTP's GoINet for the same config, in both variants.
    cgtp = CGTPModel(TINY_DIMS, config, LossConfig())
    for model in (with_gnn, without):
        assert torch.equal(model.encoder.agent_scale, cgtp.goinet.agent_scale)
        assert torch.equal(model.encoder.lane_scale, cgtp.goinet.lane_scale)
    assert float(cgtp.goinet.lane_scale[0]) == pytest.approx(1 / 5.0)
    # Features: with VectorNet's weights, the noGNN feature is [VectorNet's local feature of the agent's own
    # polyline (the first half of s^X, before attention), max of VectorNet's local features over polylines].
    shared = {k: v for k, v in with_gnn.state_dict().items() if ".attention." not in k}
    without.load_state_dict(shared, strict=True)
    with_gnn.eval()
    without.eval()
    args = [cat_agents(batch, f) for f in ("agent_vectors", "agent_vectors_valid", "lane_vectors",
                                           "lane_vectors_valid")]
    with torch.no_grad():
        feat_gnn = with_gnn.agent_features(*args)
        feat_no = without.agent_features(*args)
        poly = with_gnn.encoder.polylines(*args)
    d = config.d_big_h
    assert torch.equal(feat_no[:, :d], feat_gnn[:, :d])
    pooled = poly.local.masked_fill(~poly.valid[..., None], -torch.inf).amax(dim=1)
    assert torch.equal(feat_no[:, d:], pooled)
    assert not torch.allclose(feat_no[:, d:], feat_gnn[:, d:])  # the attention half is what differs
    # The context still reaches the noGNN head, through the max-pool over polylines.
    ref = without(batch).traj_a
    moved = replace(batch, a=replace(batch.a, lane_vectors=batch.a.lane_vectors * 3.0))
    assert not torch.allclose(without(moved).traj_a, ref)


@pytest.mark.unit
def test_winner_takes_all_loss(batch: PairBatch) -> None:
    truth_a, truth_b = batch.a.future_xy, batch.b.future_xy
    # Mode 1 is exact for A, mode 0 is exact for B; the other mode is 1 m off along x.
    off = torch.tensor([1.0, 0.0])
    traj_a = torch.stack([truth_a + off, truth_a], dim=1)
    traj_b = torch.stack([truth_b, truth_b + off], dim=1)
    log_p = torch.log(torch.tensor([0.25, 0.75])).expand(len(batch), 2)
    out = ModeRegressionOutput(traj_a=traj_a, log_prob_a=log_p, traj_b=traj_b, log_prob_b=log_p)
    terms = regression_losses(out, batch, LOSS)
    assert float(terms.traj) == pytest.approx(0.0, abs=1e-10)
    assert float(terms.goal_a) == pytest.approx(-math.log(0.75))
    assert float(terms.goal_b) == pytest.approx(-math.log(0.25))
    assert float(terms.joint) == 0.0
    assert float(terms.total) == pytest.approx(-math.log(0.75) - math.log(0.25))
    # compute_losses dispatches a regression output to these terms.
    assert float(compute_losses(out, batch, LOSS).total) == pytest.approx(float(terms.total))
    # Only the winner is regressed: swapping A's modes' order moves the winner, not the value.
    swapped = ModeRegressionOutput(traj_a=traj_a.flip(1), log_prob_a=log_p, traj_b=traj_b, log_prob_b=log_p)
    assert float(regression_losses(swapped, batch, LOSS).goal_a) == pytest.approx(-math.log(0.25))
    no_traj = regression_losses(out, batch, LossConfig(traj=False, joint=False))
    assert float(no_traj.traj) == 0.0


@pytest.mark.integration
@pytest.mark.parametrize("name", BASELINES)
def test_one_batch_overfit(name: str, batch: PairBatch) -> None:
    model = _model(name, hidden=64).train()  # narrower than the paper's 128: the same property, faster
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        terms = compute_losses(model(batch), batch, LOSS)
        optimizer.zero_grad()
        terms.total.backward()
        optimizer.step()
        losses.append(float(terms.total.detach()))
    assert losses[-1] < 0.25 * losses[0], losses


@pytest.mark.integration
@pytest.mark.parametrize("name", BASELINES)
def test_cli_train_and_eval_smoke(name: str, tiny_store: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    rc = train_cli.main(["--shards", str(tiny_store), "--val-shards", str(tiny_store), "--model", name,
                         "--epochs", "1", "--batch-size", "8", "--limit-row-groups", "2", "--out", str(run),
                         "--no-progress"])
    assert rc == 0
    assert "samples/s" in capsys.readouterr().out
    config = json.loads((run / "config.json").read_text())["config"]
    assert config["model_name"] == name and config["loss"]["joint"] is False  # pipelines/train_<name>.toml
    header = (run / "metrics.csv").read_text().splitlines()[0]
    assert "val_minFDE" in header and "train_traj" in header
    rc = eval_cli.main(["--checkpoint", str(run / "checkpoints" / "last.pt"), "--shards", str(tiny_store),
                        "--k", "6", "--out", str(tmp_path / "eval"), "--no-progress", "--batch-size", "16"])
    assert rc == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["model"] == name and metrics["num_pairs"] == 6
    assert metrics["joint"]["minADE"] is not None and "waymo" not in metrics
    rc = eval_cli.main(["--checkpoint", str(run / "checkpoints" / "last.pt"), "--shards", str(tiny_store),
                        "--out", str(tmp_path / "eval25"), "--no-progress"])
    assert rc == 0
    assert json.loads((tmp_path / "eval25" / "metrics.json").read_text())["num_pairs"] == 25

"""Inference: NMS, world frames, the constant-velocity baseline, evaluate() outputs."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch

from cgtp_model.baselines.constant_velocity import ConstantVelocity
from cgtp_model.config import InferConfig, LossConfig, ModelConfig
from cgtp_model.data import StoreDataset
from cgtp_model.infer import evaluate, nms_pairs
from cgtp_model.model import CGTPModel
from cgtp_model.outputs import PairPrediction
from tests.cgtp_model.store_builder import TINY_DIMS


def _pred(ends_a: list[float], ends_b: list[float]) -> PairPrediction:
    m = len(ends_a)
    traj_a = torch.zeros(1, m, 3, 2)
    traj_b = torch.zeros(1, m, 3, 2)
    traj_a[0, :, -1, 1] = torch.tensor(ends_a)
    traj_b[0, :, -1, 1] = torch.tensor(ends_b)
    score = torch.linspace(1.0, 0.1, m)[None]
    return PairPrediction(goal_a=traj_a[:, :, -1], goal_b=traj_b[:, :, -1], traj_a=traj_a, traj_b=traj_b,
                          score=score, pair_index=torch.arange(m)[None], valid=torch.ones(1, m, dtype=torch.bool))


@pytest.mark.unit
def test_nms_skips_pairs_close_in_both_agents() -> None:
    # Pair 1 is within 2 m of pair 0 for both agents -> skipped; pair 2 differs for B only -> kept.
    pred = _pred([10.0, 10.5, 10.2, 30.0, 50.0], [5.0, 5.5, 20.0, 5.0, 5.0])
    kept = nms_pairs(pred, 3, 2.0)
    assert kept.pair_index.tolist() == [[0, 2, 3]]
    assert (kept.score[:, :-1] >= kept.score[:, 1:]).all()


@pytest.mark.unit
def test_nms_fills_with_skipped_pairs_when_too_few_survive() -> None:
    pred = _pred([10.0, 10.1, 10.2, 10.3], [5.0, 5.1, 5.2, 5.3])
    kept = nms_pairs(pred, 3, 2.0)
    assert kept.pair_index.tolist() == [[0, 1, 2]]


@pytest.mark.unit
def test_constant_velocity_extrapolates_the_history(tiny_store: Path) -> None:
    batch = next(iter(StoreDataset(tiny_store, batch_size=4, shuffle=False)))
    pred = ConstantVelocity(TINY_DIMS.t_fut).predict(batch)
    hist = batch.a.history_xy
    step = hist[:, -1] - hist[:, -2]
    expected_end = hist[:, -1] + TINY_DIMS.t_fut * step
    assert pred.traj_a.shape == (4, 1, TINY_DIMS.t_fut, 2)
    assert torch.allclose(pred.traj_a[:, 0, -1], expected_end, atol=1e-4)


@pytest.mark.integration
def test_evaluate_writes_predictions_and_metrics(tiny_store: Path, tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = CGTPModel(TINY_DIMS, ModelConfig(), LossConfig()).eval()
    summary = evaluate(model, tiny_store, InferConfig(num_pairs=6, batch_size=16), torch.device("cpu"), tmp_path,
                       progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["num_pairs"] == 6 and metrics["num_labelled"] == 48
    for key in ("minADE", "minFDE", "MR"):
        assert metrics["joint"][key] is not None
    assert metrics["argoverse_official"]["K"] == 6
    assert set(metrics["marginal"]) == {"A", "B"}
    assert metrics["OR"] is not None and metrics["CR"] is not None
    table = pq.read_table(tmp_path / "predictions.parquet")
    assert table.num_rows == 48
    row = table.slice(0, 1).to_pylist()[0]
    assert len(row["score"]) == 6 and len(row["traj_a_world"]) == 6
    assert summary.metrics["joint"] == metrics["joint"]
    # World and agent frames agree: the world trajectory moved back into A's frame is the agent-frame one.
    import numpy as np

    w2a = np.array(row["world_to_agent_a"])
    world = np.array(row["traj_a_world"])
    c, s = np.cos(w2a[2]), np.sin(w2a[2])
    back = (world - w2a[:2]) @ np.array([[c, -s], [s, c]]).T
    assert np.allclose(back, np.array(row["traj_a"]), atol=1e-3)


@pytest.mark.unit
def test_evaluate_reports_each_pair_type_combination(tmp_path: Path) -> None:
    from tests.cgtp_model.store_builder import build_store

    store = build_store(tmp_path / "mixed", 24, TINY_DIMS, rows_per_shard=16, rows_per_row_group=8,
                        type_b=lambda i: "pedestrian" if i % 4 == 0 else "vehicle")
    model = ConstantVelocity(TINY_DIMS.t_fut)
    summary = evaluate(model, store, InferConfig(num_pairs=6, batch_size=16), torch.device("cpu"), None,
                       progress=False)
    by_type = summary.metrics["by_pair_type"]
    assert sorted(by_type) == ["vehicle-pedestrian", "vehicle-vehicle"]
    assert by_type["vehicle-pedestrian"]["num_samples"] == 6 and by_type["vehicle-vehicle"]["num_samples"] == 18
    # The per-combination figures are those of the subsets: weighted, they give the whole store's.
    whole = summary.metrics["joint"]["minFDE"]
    parts = (6 * by_type["vehicle-pedestrian"]["joint"]["minFDE"] + 18 * by_type["vehicle-vehicle"]["joint"]["minFDE"])
    assert parts / 24 == pytest.approx(whole, rel=1e-6)

"""Metrics at K = 1, 6, 25 from one run: the same pairs as a run at that K."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cgtp_model.cli import eval as eval_cli
from cgtp_model.config import InferConfig, LossConfig, ModelConfig
from cgtp_model.infer import compute_metrics, metrics_by_k, run_inference, select_pairs
from cgtp_model.model import CGTPModel
from cgtp_model.train import TrainRequest, train
from tests.cgtp_model.store_builder import TINY_DIMS


@pytest.mark.integration
def test_selecting_6_and_1_of_25_pairs_equals_running_at_6_and_1(tiny_store: Path) -> None:
    torch.manual_seed(0)
    model = CGTPModel(TINY_DIMS, ModelConfig(), LossConfig()).eval()
    cpu = torch.device("cpu")
    full = run_inference(model, tiny_store, InferConfig(num_pairs=25), cpu, progress=False).arrays()
    by_k = metrics_by_k(full, 2.0)
    assert list(by_k) == ["1", "6", "25"]
    for k in (1, 6):
        ran = run_inference(model, tiny_store, InferConfig(num_pairs=k), cpu, progress=False).arrays()
        picked = select_pairs(full, k, 2.0)
        for key in ("pair_index", "valid"):
            np.testing.assert_array_equal(picked[key], ran[key], err_msg=f"K = {k}: {key}")
        for key in ("score", "traj_a", "traj_b", "traj_b_world"):  # float64 world frames: last-bit noise
            np.testing.assert_allclose(picked[key], ran[key], rtol=1e-12, atol=1e-9, err_msg=f"K = {k}: {key}")
        assert by_k[str(k)]["joint"] == pytest.approx(compute_metrics(ran)["joint"], rel=1e-9)
        assert by_k[str(k)]["num_pairs"] == k
    assert by_k["25"]["joint"] == compute_metrics(full)["joint"]
    # Fewer pairs can only lose: minFDE grows (or stays) from K = 25 to 6 to 1; OR and CR are the top pair's.
    fde = [by_k[k]["joint"]["minFDE"] for k in ("25", "6", "1")]
    assert fde[0] <= fde[1] <= fde[2]
    assert by_k["1"]["OR"] == by_k["25"]["OR"] and by_k["1"]["CR"] == by_k["25"]["CR"]


@pytest.mark.integration
def test_cli_eval_writes_metrics_at_k_1_6_25(tiny_store: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(TrainRequest(shards=tiny_store, out_dir=run, progress=False, max_steps=1, limit_units=1))
    rc = eval_cli.main(["--checkpoint", str(run / "checkpoints" / "last.pt"), "--shards", str(tiny_store),
                        "--out", str(tmp_path / "eval"), "--no-progress"])
    assert rc == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert sorted(metrics["by_k"], key=int) == ["1", "6", "25"]
    assert metrics["by_k"]["25"]["joint"] == metrics["joint"]
    rc = eval_cli.main(["--checkpoint", str(run / "checkpoints" / "last.pt"), "--shards", str(tiny_store),
                        "--k", "1", "--out", str(tmp_path / "eval1"), "--no-progress"])
    assert rc == 0
    one = json.loads((tmp_path / "eval1" / "metrics.json").read_text())
    assert one["num_pairs"] == 1 and one["joint"] == metrics["by_k"]["1"]["joint"]
    assert list(one["by_k"]) == ["1"]  # a run at K = 1 cannot say what 6 pairs would score
    # Constant velocity has one pair: every K of the table scores that pair.
    rc = eval_cli.main(["--model", "constant-velocity", "--shards", str(tiny_store), "--out", str(tmp_path / "cv"),
                        "--no-progress"])
    assert rc == 0
    cv = json.loads((tmp_path / "cv" / "metrics.json").read_text())["by_k"]
    assert sorted(cv, key=int) == ["1", "6", "25"] and cv["25"] == cv["1"] and cv["25"]["num_pairs"] == 1

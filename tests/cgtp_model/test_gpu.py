"""CUDA smoke test: one CGTP epoch with AMP on the GPU, then evaluation. Skipped without CUDA."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from cgtp_model.cli import eval as eval_cli
from cgtp_model.cli import train as train_cli

pytestmark = pytest.mark.gpu


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_train_and_eval_on_cuda_with_amp(tiny_store: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    rc = train_cli.main(["--shards", str(tiny_store), "--epochs", "1", "--batch-size", "8", "--out", str(run),
                         "--no-progress", "--device", "cuda", "--amp"])
    assert rc == 0
    rc = eval_cli.main(["--checkpoint", str(run / "checkpoints" / "last.pt"), "--shards", str(tiny_store),
                        "--out", str(tmp_path / "eval"), "--no-progress", "--device", "cuda"])
    assert rc == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["num_pairs"] == 25 and metrics["joint"]["minFDE"] >= 0.0

"""cgtp-eval on a hidden-intention store: the labels are joined by sample id and the figures reported."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cgtp_data.config import StoreConfig
from cgtp_data.store.manifest import SHARDS_DIR, new_manifest, write_manifest
from cgtp_data.store.schema import sample_schema
from cgtp_data.store.writer import ShardWriter
from cgtp_model.baselines.constant_velocity import ConstantVelocity
from cgtp_model.cli.eval import hidden_intention_lines
from cgtp_model.config import InferConfig
from cgtp_model.eval_intention import intention_metrics_from_predictions, read_intention_labels
from cgtp_model.infer import evaluate
from tests.cgtp_model.store_builder import TINY_DIMS, make_sample

# Mode 0 ahead of both agents (where a constant-velocity guess goes), mode 1 behind them.
ENDS = np.array([[[0.0, 20.0], [0.0, 20.0]], [[0.0, -20.0], [0.0, -20.0]]], dtype=np.float32)
# Sample i: None (no labels, a classic scene) or (B goes, P(B goes)).
LABELS = [(False, 0.3), (True, 0.6), None, (False, 0.2), (False, 0.9), None]


def _store(root: Path) -> Path:
    rng = np.random.default_rng(3)
    samples = []
    for i, label in enumerate(LABELS):
        s = make_sample(i, TINY_DIMS, rng)
        if label is not None:
            s = replace(s, latent_decision=label[0], decision_probability=label[1],
                        joint_mode="b-cuts-in" if label[0] else "b-keeps-lane", mode_endpoint_xy=ENDS)
        samples.append(s)
    config_hash = "hidden" + hashlib.sha256(b"hidden").hexdigest()[:8]
    manifest = new_manifest("synthetic", "train", config_hash, "test", {}, TINY_DIMS)
    schema = sample_schema(TINY_DIMS, config_hash)
    with ShardWriter(root, lambda seq: f"{SHARDS_DIR}/train-w0-{seq:05d}.parquet", schema,
                     StoreConfig(rows_per_shard=4, rows_per_row_group=2)) as writer:
        writer.write_samples(samples)
    manifest.shards.extend(writer.entries)
    manifest.complete = True
    manifest.source_count = len(samples)
    write_manifest(root, manifest)
    return root


@pytest.mark.integration
def test_evaluate_reports_the_hidden_intention_figures(tmp_path: Path) -> None:
    store = _store(tmp_path / "store")
    labels = read_intention_labels(store)
    assert len(labels.sample_id) == 4 and labels.latent_decision.tolist() == [False, True, False, False]
    summary = evaluate(ConstantVelocity(TINY_DIMS.t_fut), store, InferConfig(num_pairs=1, batch_size=4),
                       torch.device("cpu"), tmp_path / "eval", progress=False)
    got = summary.metrics["hidden_intention"]
    # constant velocity goes forward: both agents in mode 0 on every labelled sample
    assert got["num_samples"] == 4
    assert got["coherent_top_pair"] == 1.0
    assert got["mode_coverage"] == {"K=1": pytest.approx(3 / 4)}
    assert got["oracle"]["mode_coverage"]["K=1"] == pytest.approx((0.7 + 0.6 + 0.8 + 0.9) / 4)
    # the separation (40 m) is above 2 x 2 m everywhere: MR@1 >= mean(1 - max(p, 1 - p))
    assert got["oracle"]["MR@1_lower_bound"] == pytest.approx((0.3 + 0.4 + 0.2 + 0.1) / 4)
    # the same from the written predictions
    again = intention_metrics_from_predictions(summary.predictions_path, store)  # type: ignore[arg-type]
    assert again == got
    text = hidden_intention_lines(got)
    assert "mode coverage K=1 0.750; coherent top pair 1.000" in text and "MR@1 >= 0.250" in text


@pytest.mark.integration
def test_a_store_without_labels_has_no_hidden_intention_block(tiny_store: Path, tmp_path: Path) -> None:
    summary = evaluate(ConstantVelocity(TINY_DIMS.t_fut), tiny_store, InferConfig(num_pairs=1, batch_size=8),
                       torch.device("cpu"), None, progress=False)
    assert "hidden_intention" not in summary.metrics

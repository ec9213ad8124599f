"""Waymo evaluation in cgtp-eval: the 2 Hz forms on a Waymo-dims store (T_obs 11, T_fut 80)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from cgtp_data.store.manifest import read_manifest, write_manifest
from cgtp_data.store.schema import StoreDims
from cgtp_model.cli import eval as eval_cli
from cgtp_model.cli import train as train_cli
from cgtp_model.config import InferConfig
from cgtp_model.data import PairBatch
from cgtp_model.infer import compute_waymo_metrics, evaluate, run_inference
from cgtp_model.outputs import PairPrediction
from tests.cgtp_model.store_builder import build_store

WAYMO_TINY_DIMS = StoreDims(t_obs=11, t_fut=80, num_others=3, num_lanes=2, goals_per_lane=120, goal_spacing_m=1.0)
MAP_KEYS = ("mAP_buckets_waymo-2021", "mAP_buckets_waymo-2024-03")
CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def waymo_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """16 samples of the test builder with Waymo's time dims, marked ``dataset = "waymo"`` in the manifest."""
    root = build_store(tmp_path_factory.mktemp("waymo") / "tiny", 16, WAYMO_TINY_DIMS, rows_per_shard=16,
                       rows_per_row_group=8, seed=3)
    manifest = read_manifest(root)
    manifest.dataset = "waymo"
    write_manifest(root, manifest)
    return root


class Oracle:
    """Two pairs per sample: the true futures shifted by ``shift_m`` (score 0.6), then the truth (score 0.4).

    ``garbage_between``: the truth pair is replaced by far-off points except at the 2 Hz steps (4, 9, ..., 79).
    """

    def __init__(self, shift_m: tuple[float, float] = (5.0, 0.0), garbage_between: bool = False,
                 truth_shift_a_m: tuple[float, float] = (0.0, 0.0)) -> None:
        self.shift = torch.tensor(shift_m)
        self.garbage = garbage_between
        self.truth_shift_a = torch.tensor(truth_shift_a_m)

    def predict(self, batch: PairBatch) -> PairPrediction:
        n = len(batch)
        truth_a = batch.a.future_xy + self.truth_shift_a
        truth_b = batch.b.future_xy.clone()
        if self.garbage:
            off = torch.ones(truth_a.shape[1], dtype=torch.bool)
            off[4::5] = False
            truth_a[:, off] += 100.0
            truth_b[:, off] -= 100.0
        traj_a = torch.stack([batch.a.future_xy + self.shift, truth_a], dim=1)
        traj_b = torch.stack([batch.b.future_xy + self.shift, truth_b], dim=1)
        return PairPrediction(goal_a=traj_a[:, :, -1], goal_b=traj_b[:, :, -1], traj_a=traj_a, traj_b=traj_b,
                              score=torch.tensor([[0.6, 0.4]]).expand(n, 2),
                              pair_index=torch.arange(2).expand(n, 2), valid=torch.ones(n, 2, dtype=torch.bool))


@pytest.mark.integration
@pytest.mark.parametrize("garbage_between", [False, True], ids=["exact", "exact-at-2Hz-only"])
def test_waymo_forms_of_a_known_prediction(waymo_store: Path, garbage_between: bool) -> None:
    metrics = evaluate(Oracle(garbage_between=garbage_between), waymo_store, InferConfig(num_pairs=6, batch_size=8),
                       CPU, None, progress=False).metrics
    waymo = metrics["waymo"]
    assert waymo["prediction_hz"] == 2 and waymo["prediction_steps"] == 16 and waymo["current_index"] == 10
    assert waymo["K"] == 2 and waymo["num_evaluated"] == {"3s": 16, "5s": 16, "8s": 16}
    # The second pair is exact at 2 Hz: never a miss, zero error; what lies between the 2 Hz steps is not read.
    for key in ("MR", "minADE", "minFDE"):
        assert waymo[key] == {"3s": 0.0, "5s": 0.0, "8s": 0.0, "mean": 0.0}
    # Every sample: a false positive at score 0.6, then its hit at 0.4 -> AP = 0.5 in every bucket.
    for key in MAP_KEYS:
        assert waymo[key]["mean"] == pytest.approx(0.5)
        assert sum(waymo[key]["samples_per_bucket"].values()) == 16
    assert set(waymo["overlap_rate_waymo_true_boxes"]) == {"3s", "5s", "8s", "mean", "objects"}
    assert metrics["OR"] is not None  # the paper's OR is still reported, under its own name


@pytest.mark.integration
def test_waymo_miss_thresholds_scale_with_the_current_speed(waymo_store: Path) -> None:
    # A's truth pair is 1.5 m ahead along its heading: within 2.0 m at 3 s only when s(v) = 1 (v >= 11 m/s),
    # a miss when s(v) = 0.5 (v <= 1.4 m/s); always within 3.6 * 0.5 m at 5 s and 6.0 * 0.5 m at 8 s.
    acc = run_inference(Oracle(shift_m=(30.0, 0.0), truth_shift_a_m=(0.0, 1.5)), waymo_store,
                        InferConfig(num_pairs=6, batch_size=8), CPU, progress=False)
    arrays = acc.arrays()
    fast = compute_waymo_metrics({**arrays, "velocity": arrays["velocity"] * 0 + 12.0})
    slow = compute_waymo_metrics({**arrays, "velocity": arrays["velocity"] * 0 + 0.5})
    assert fast["MR"]["3s"] == 0.0 and slow["MR"]["3s"] == 1.0
    assert fast["MR"]["5s"] == slow["MR"]["5s"] == 0.0 and fast["MR"]["8s"] == slow["MR"]["8s"] == 0.0


@pytest.mark.unit
def test_default_pairs_depend_on_the_dataset() -> None:
    assert eval_cli.default_num_pairs("waymo") == 6
    assert eval_cli.default_num_pairs("argoverse") == eval_cli.default_num_pairs("synthetic") == 25


@pytest.mark.integration
def test_cli_eval_on_a_waymo_store_defaults_to_six_pairs(waymo_store: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    assert train_cli.main(["--shards", str(waymo_store), "--model", "vectornet", "--max-steps", "1",
                           "--batch-size", "8", "--out", str(run), "--no-progress"]) == 0
    assert eval_cli.main(["--checkpoint", str(run / "checkpoints" / "last.pt"), "--shards", str(waymo_store),
                          "--out", str(tmp_path / "eval"), "--no-progress"]) == 0
    assert "waymo (K = 6" in capsys.readouterr().out
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["num_pairs"] == 6
    waymo = metrics["waymo"]
    assert waymo["K"] == 6
    for key in ("MR", "minADE", "minFDE", *MAP_KEYS, "overlap_rate_waymo_true_boxes"):
        assert waymo[key]["mean"] is not None


@pytest.mark.unit
def test_short_futures_skip_the_waymo_forms(tiny_store: Path) -> None:
    arrays = run_inference(Oracle(), tiny_store, InferConfig(num_pairs=6), CPU, progress=False).arrays()
    waymo = compute_waymo_metrics(arrays)  # T_fut = 8: one 2 Hz step, none of 3 / 5 / 8 s
    assert "skipped" in waymo and "MR" not in waymo


@pytest.mark.slow
def test_real_waymo_sample_through_preprocess_and_eval(shared_data: Path, tmp_path: Path) -> None:
    from cgtp_data.cli import preprocess

    store = tmp_path / "store"
    # Every pair type: both real pairs have a pedestrian (the shipped config keeps vehicle pairs only).
    assert preprocess.main(["--dataset", "waymo", "--raw-dir", str(shared_data / "waymo"), "--split", "val",
                            "--pair-types", "all", "--out", str(store)]) in (0, 1)  # 1: the tf.Example file
    metrics = evaluate(Oracle(), store, InferConfig(num_pairs=6), CPU, None, progress=False).metrics
    waymo = metrics["waymo"]
    assert waymo["num_samples"] >= 1 and waymo["prediction_steps"] == 16
    # Exact futures are never a miss where the truth is valid (real tracks: invalid steps are not evaluated).
    for step in ("3s", "5s", "8s"):
        assert waymo["MR"][step] in (0.0, None) and waymo["minFDE"][step] in (0.0, None)
    assert waymo["MR"]["mean"] == 0.0

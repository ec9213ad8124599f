"""Inference over a store: predicted pairs, NMS, predictions Parquet and ``metrics.json``.

- :func:`nms_pairs`: TNT-style non-maximum suppression on pair endpoints. Pairs are visited in score
  order; a pair is skipped when *both* its A endpoint and its B endpoint lie within
  ``nms_threshold_m`` of those of a pair already taken (distances in each agent's own frame). If
  fewer than ``num_pairs`` survive, the best skipped pairs fill the remaining slots, in score order.
- :func:`evaluate`: runs a predictor (a trained :class:`~cgtp_model.model.CGTPModel` or the
  constant-velocity baseline) over a store and computes the metrics of SPEC section 5 with the
  functions of :mod:`cgtp_model.metrics` (joint minADE/minFDE/MR at 2 m, OR of the top pair, CR
  where lane ids allow, per-agent marginal metrics, official single-agent Argoverse forms at K = 6).
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Protocol

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from tqdm import tqdm

from cgtp_model import metrics as M
from cgtp_model.config import InferConfig
from cgtp_model.data import PairBatch, StoreDataset, make_loader
from cgtp_model.modules.frames import agent_to_world, frame_transform
from cgtp_model.outputs import PairPrediction

logger = logging.getLogger(__name__)

PREDICTIONS_FILE: Final = "predictions.parquet"
METRICS_FILE: Final = "metrics.json"


class Predictor(Protocol):
    def predict(self, batch: PairBatch) -> PairPrediction: ...


def nms_pairs(pred: PairPrediction, num_pairs: int, threshold_m: float) -> PairPrediction:
    """Keep ``num_pairs`` pairs of ``pred`` (sorted by score) by NMS on endpoints (module docstring)."""
    n, m = pred.score.shape
    if num_pairs >= m:
        return pred
    end_a, end_b = pred.traj_a[:, :, -1], pred.traj_b[:, :, -1]  # (B, M, 2)
    close = (torch.cdist(end_a, end_a) < threshold_m) & (torch.cdist(end_b, end_b) < threshold_m)
    taken = torch.zeros(n, m, dtype=torch.bool, device=pred.score.device)
    count = torch.zeros(n, dtype=torch.int64, device=pred.score.device)
    for j in range(m):  # over pair slots, vectorised over the batch
        suppressed = (close[:, j] & taken).any(dim=1)
        accept = ~suppressed & pred.valid[:, j] & (count < num_pairs)
        taken[:, j] = accept
        count += accept.to(torch.int64)
    # Rank: taken pairs first (score order), then the skipped ones (score order).
    slot = torch.arange(m, device=taken.device).expand(n, m)
    rank = torch.where(taken, slot, slot + m)
    order = rank.argsort(dim=1)[:, :num_pairs]

    def take(x: torch.Tensor) -> torch.Tensor:
        return torch.gather(x, 1, order.view(n, num_pairs, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:]))

    return PairPrediction(goal_a=take(pred.goal_a), goal_b=take(pred.goal_b), traj_a=take(pred.traj_a),
                          traj_b=take(pred.traj_b), score=take(pred.score), pair_index=take(pred.pair_index),
                          valid=take(pred.valid))


def predict_batch(predictor: Predictor, batch: PairBatch, config: InferConfig) -> PairPrediction:
    """The predictor's pairs for one batch, reduced to ``config.num_pairs`` by NMS where needed."""
    pred = predictor.predict(batch)
    return nms_pairs(pred, config.num_pairs, config.nms_threshold_m)


@dataclass
class PredictionAccumulator:
    """Numpy copies of the predictions and of what the metrics need, batch after batch."""

    goals_per_lane: int
    goal_spacing_m: float
    chunks: dict[str, list[np.ndarray]] = field(default_factory=dict)
    sample_ids: list[str] = field(default_factory=list)

    def _add(self, name: str, value: torch.Tensor | np.ndarray) -> None:
        arr = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value
        self.chunks.setdefault(name, []).append(arr)

    def add(self, batch: PairBatch, pred: PairPrediction) -> None:
        a, b = batch.a, batch.b
        self.sample_ids.extend(batch.sample_id)
        self._add("score", pred.score.float())
        self._add("pair_index", pred.pair_index)
        self._add("traj_a", pred.traj_a.float())
        self._add("traj_b", pred.traj_b.float())
        self._add("goal_a", pred.goal_a.float())
        self._add("goal_b", pred.goal_b.float())
        self._add("traj_a_world", agent_to_world(pred.traj_a, a.world_to_agent))
        self._add("traj_b_world", agent_to_world(pred.traj_b, b.world_to_agent))
        self._add("world_to_agent", torch.stack([a.world_to_agent, b.world_to_agent], dim=1))
        self._add("gt", torch.stack([a.future_xy, b.future_xy], dim=1))
        self._add("gt_valid", torch.stack([a.future_valid, b.future_valid], dim=1) & batch.has_future[:, None, None])
        self._add("labelled", batch.has_future)
        self._add("box", torch.stack([a.box_length_width, b.box_length_width], dim=1))
        # CR needs A's lanes: snap the top pair's endpoints (both in A's frame) per batch, keep the result.
        top = pred.score.argmax(dim=1)
        rows = torch.arange(len(batch), device=top.device)
        end_a = pred.traj_a[rows, top, -1]
        b_to_a = frame_transform(b.world_to_agent, a.world_to_agent)
        end_b_in_a = b_to_a.apply(pred.traj_b[rows, top, -1][:, None])[:, 0]
        has_ids = bool((a.goal_lane_segment_id >= 0).any())
        self._add("has_lane_ids", np.array([has_ids] * len(batch)))
        if has_ids:
            pos_a, pos_b = M.endpoint_lane_positions(end_a, end_b_in_a, a.goal_xy, a.goal_valid, a.goal_lane_segment_id,
                                                     goals_per_lane=self.goals_per_lane,
                                                     goal_spacing_m=self.goal_spacing_m)
            self._add("lane_a", pos_a.lane_segment_id)
            self._add("lane_b", pos_b.lane_segment_id)
            self._add("along_a", pos_a.along_lane_m)
            self._add("along_b", pos_b.along_lane_m)
        else:
            nan = np.full(len(batch), np.nan)
            minus = np.full(len(batch), -1, dtype=np.int64)
            for name, v in (("lane_a", minus), ("lane_b", minus), ("along_a", nan), ("along_b", nan)):
                self._add(name, v)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) for k, v in self.chunks.items()}


def _nan_to_none(x: float) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def compute_metrics(arrays: dict[str, np.ndarray], miss_threshold_m: float = 2.0) -> dict[str, Any]:
    """Metrics of SPEC section 5 over the labelled samples of ``arrays`` (see :class:`PredictionAccumulator`)."""
    lab = arrays["labelled"].astype(bool)
    out: dict[str, Any] = {"num_samples": int(lab.size), "num_labelled": int(lab.sum())}
    if not lab.any():
        return out
    pred = np.stack([arrays["traj_a"][lab], arrays["traj_b"][lab]], axis=2)  # (N, K, 2, T, 2) own frames
    gt, valid, score = arrays["gt"][lab], arrays["gt_valid"][lab], arrays["score"][lab].astype(np.float64)
    k, t = pred.shape[1], pred.shape[3]
    out["num_pairs"] = int(k)
    joint = M.joint_displacement_metrics(pred, gt, valid, miss_threshold_m=miss_threshold_m)
    out["joint"] = {"minADE": _nan_to_none(joint.mean_min_ade_m), "minFDE": _nan_to_none(joint.mean_min_fde_m),
                    "MR": _nan_to_none(joint.miss_rate), "miss_threshold_m": miss_threshold_m,
                    "num_evaluated": joint.num_evaluated}
    marg = M.marginal_displacement_metrics(pred, gt, valid, miss_threshold_m=miss_threshold_m)
    out["marginal"] = {
        agent: {"minADE": _nan_to_none(float(marg.mean_min_ade_m[i])),
                "minFDE": _nan_to_none(float(marg.mean_min_fde_m[i])),
                "MR": _nan_to_none(float(marg.miss_rate[i]))}
        for i, agent in enumerate(("A", "B"))
    }
    world = np.stack([arrays["traj_a_world"][lab], arrays["traj_b_world"][lab]], axis=2)
    w2a = arrays["world_to_agent"][lab]  # (N, 2, 3)
    start = w2a[:, :, :2]
    heading = math.pi / 2 - w2a[:, :, 2]
    overlap = M.pair_overlap_rate(world, score, arrays["box"][lab], start_xy=start, initial_heading_rad=heading)
    out["OR"] = _nan_to_none(overlap.overlap_rate)
    if arrays["has_lane_ids"][lab].any():
        cr = M.cut_in_rate(overlap.overlap, arrays["lane_a"][lab], arrays["lane_b"][lab], arrays["along_a"][lab],
                           arrays["along_b"][lab])
        out["CR"] = _nan_to_none(cr.cut_in_rate)
    else:
        out["CR"] = None
    guesses = min(M.argoverse.ARGOVERSE_MAX_GUESSES, k)
    prob = np.clip(score, 0.0, None)
    use_prob = bool((prob.sum(axis=1) > 0).all())
    res_a, res_b = M.argoverse_official_metrics_per_agent(
        pred, prob if use_prob else None, gt, valid, max_guesses=guesses, horizon_steps=t,
        miss_threshold_m=M.argoverse.ARGOVERSE_MISS_THRESHOLD_M)
    official: dict[str, Any] = {"K": guesses, "horizon_steps": t}
    for name, res in (("A", res_a), ("B", res_b)):
        entry = {"minADE": _nan_to_none(float(np.nanmean(res.min_ade_m))) if res.num_evaluated else None,
                 "minFDE": _nan_to_none(float(np.nanmean(res.min_fde_m))) if res.num_evaluated else None,
                 "MR": _nan_to_none(float(np.nanmean(res.miss))) if res.num_evaluated else None,
                 "num_evaluated": res.num_evaluated}
        if res.brier_min_fde_m is not None and res.num_evaluated:
            entry["brier_minFDE"] = _nan_to_none(float(np.nanmean(res.brier_min_fde_m)))
        official[name] = entry
    out["argoverse_official"] = official
    return out


def _fixed(values: np.ndarray, leaf: pa.DataType) -> pa.Array:
    arr: pa.Array = pa.array(np.ascontiguousarray(values).reshape(-1), type=leaf)
    for size in reversed(values.shape[1:]):
        arr = pa.FixedSizeListArray.from_arrays(arr, size)
    return arr


def write_predictions(path: Path, arrays: dict[str, np.ndarray], sample_ids: list[str]) -> None:
    """One row per sample: scores, kappa, goals and trajectories in agent and world frames (atomic write).

    Columns: ``sample_id``; ``score`` (M) float32; ``pair_index`` (M) int64 kappa; ``goal_a``/``goal_b``
    (M, 2) own frame; ``traj_a``/``traj_b`` (M, T, 2) float32 own frame; ``traj_a_world``/``traj_b_world``
    (M, T, 2) float64 world frame; ``world_to_agent_a``/``_b`` (3) float64. Metres.
    """
    cols = {
        "sample_id": pa.array(sample_ids, type=pa.string()),
        "score": _fixed(arrays["score"].astype(np.float32), pa.float32()),
        "pair_index": _fixed(arrays["pair_index"].astype(np.int64), pa.int64()),
        "goal_a": _fixed(arrays["goal_a"].astype(np.float32), pa.float32()),
        "goal_b": _fixed(arrays["goal_b"].astype(np.float32), pa.float32()),
        "traj_a": _fixed(arrays["traj_a"].astype(np.float32), pa.float32()),
        "traj_b": _fixed(arrays["traj_b"].astype(np.float32), pa.float32()),
        "traj_a_world": _fixed(arrays["traj_a_world"].astype(np.float64), pa.float64()),
        "traj_b_world": _fixed(arrays["traj_b_world"].astype(np.float64), pa.float64()),
        "world_to_agent_a": _fixed(arrays["world_to_agent"][:, 0].astype(np.float64), pa.float64()),
        "world_to_agent_b": _fixed(arrays["world_to_agent"][:, 1].astype(np.float64), pa.float64()),
    }
    table = pa.table(cols)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, compression="zstd")
    os.replace(tmp, path)


@dataclass(frozen=True)
class EvalSummary:
    metrics: dict[str, Any]
    predictions_path: Path | None
    metrics_path: Path | None
    samples_per_s: float


def run_inference(predictor: Predictor, store: Path | str, config: InferConfig, device: torch.device,
                  limit_units: int | None = None, progress: bool = True) -> PredictionAccumulator:
    """Predict every sample of ``store`` (store order) and accumulate arrays."""
    dataset = StoreDataset(store, batch_size=config.batch_size, shuffle=False, rank=0, world_size=1,
                           limit=limit_units)
    acc = PredictionAccumulator(dataset.dims.goals_per_lane, dataset.dims.goal_spacing_m)
    loader = make_loader(dataset)
    total = sum(u[2] for u in dataset.epoch_units())
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.amp)
    with torch.no_grad(), tqdm(total=total, desc="predict", unit="sample", disable=not progress) as bar:
        for batch in loader:
            batch = batch.to(device)
            with autocast:
                pred = predict_batch(predictor, batch, config)
            acc.add(batch, pred)
            bar.update(len(batch))
    return acc


def evaluate(predictor: Predictor, store: Path | str, config: InferConfig, device: torch.device,
             out_dir: Path | None, extra: dict[str, Any] | None = None, progress: bool = True) -> EvalSummary:
    """Predict a store, compute metrics, write ``predictions.parquet`` and ``metrics.json`` into ``out_dir``."""
    import time

    start = time.perf_counter()
    acc = run_inference(predictor, store, config, device, progress=progress)
    elapsed = time.perf_counter() - start
    arrays = acc.arrays()
    metrics = compute_metrics(arrays)
    metrics.update(extra or {})
    metrics["store"] = str(store)
    metrics["nms_threshold_m"] = config.nms_threshold_m
    pred_path = metrics_path = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        pred_path = out_dir / PREDICTIONS_FILE
        write_predictions(pred_path, arrays, acc.sample_ids)
        metrics_path = out_dir / METRICS_FILE
        tmp = metrics_path.with_name(metrics_path.name + ".tmp")
        tmp.write_text(json.dumps(metrics, indent=2, sort_keys=True))
        os.replace(tmp, metrics_path)
    n = len(acc.sample_ids)
    return EvalSummary(metrics, pred_path, metrics_path, n / elapsed if elapsed > 0 else float("nan"))

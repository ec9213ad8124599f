"""Joint (over the pair) and marginal (per agent) minADE, minFDE and miss rate; SPEC section 5.

Inputs, for N samples (pairs), K predicted pairs per sample and T future steps:

- ``pred_xy``: (N, K, 2, T, 2) float, metres. Axis 2 is the agent (0 = A, 1 = B). Each agent's
  trajectory must be in the same frame as that agent's ground truth (for example each in its own
  agent frame, as the store keeps them, or both in the world frame). Errors are distances, so they
  do not depend on which frame is used as long as prediction and truth share it.
- ``scores``: (N, K) float, any monotone score (joint probabilities or logits); only used to keep the
  ``max_predictions`` best pairs when asked.
- ``gt_xy``: (N, 2, T, 2) float, metres. ``gt_valid``: (N, 2, T) bool (default: all valid).

Conventions (decisions, see docs/metrics.md):

- Invalid future steps are masked out. The ADE of one agent is the mean error over its valid steps;
  the pair's ADE is the mean of the two agents' ADEs (Waymo's form; with every step valid it equals
  SPEC's ``1/(2T) sum_i sum_t``).
- The final step of an agent is its *last valid* future step (not necessarily T-1).
- A sample whose A or B has no valid future step cannot be evaluated: its per-sample values are NaN,
  its best indices -1, and it is left out of the means (``num_evaluated`` says how many counted).
- A miss is an error strictly greater than the threshold (2.0 m exactly is a hit), as the official
  Argoverse code does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from cgtp_model.metrics._arrays import (
    MetricInputError,
    NDArrayBool,
    NDArrayF64,
    NDArrayI64,
    as_bool,
    as_float,
    nanmean_or_nan,
    require_shape,
    top_k_by_score,
)

MISS_THRESHOLD_ARGOVERSE_M: Final = 2.0
"""Joint miss threshold for Argoverse and the synthetic scenes, metres (SPEC 5)."""


@dataclass(frozen=True)
class PairErrors:
    """Per-prediction, per-agent errors, the building block of every displacement metric.

    Attributes:
        ade_m: (N, K, 2) float64, metres; mean error over the agent's valid steps (NaN if none).
        fde_m: (N, K, 2) float64, metres; error at the agent's last valid step (NaN if none).
        agent_evaluable: (N, 2) bool, the agent has at least one valid future step.
        last_valid_step: (N, 2) int64, index of the last valid step, -1 if none.
    """

    ade_m: NDArrayF64
    fde_m: NDArrayF64
    agent_evaluable: NDArrayBool
    last_valid_step: NDArrayI64


def pair_errors(pred_xy: Any, gt_xy: Any, gt_valid: Any | None = None) -> PairErrors:
    """ADE and FDE of every predicted pair and agent. Shapes as in the module docstring."""
    pred = as_float(pred_xy, "pred_xy", ndim=5)
    if pred.shape[2] != 2 or pred.shape[4] != 2:
        raise MetricInputError(f"pred_xy: expected shape (N, K, 2, T, 2), got {pred.shape}")
    n, _, _, t, _ = pred.shape
    gt = as_float(gt_xy, "gt_xy", ndim=4)
    require_shape(gt, "gt_xy", (n, 2, t, 2))
    valid = np.ones((n, 2, t), dtype=bool) if gt_valid is None else as_bool(gt_valid, "gt_valid", ndim=3)
    require_shape(valid, "gt_valid", (n, 2, t))

    dist = np.linalg.norm(pred - gt[:, None], axis=-1)  # (N, K, 2, T)
    count = valid.sum(axis=-1)  # (N, 2)
    agent_evaluable = count > 0
    w = valid[:, None].astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = (dist * w).sum(axis=-1) / count[:, None]
    ade = np.where(agent_evaluable[:, None], ade, np.nan)

    last = np.where(agent_evaluable, t - 1 - np.argmax(valid[..., ::-1], axis=-1), -1).astype(np.int64)
    idx = np.clip(last, 0, None)[:, None, :, None]  # (N, 1, 2, 1)
    fde = np.take_along_axis(dist, np.broadcast_to(idx, (*dist.shape[:3], 1)), axis=-1)[..., 0]
    fde = np.where(agent_evaluable[:, None], fde, np.nan)
    return PairErrors(ade_m=ade, fde_m=fde, agent_evaluable=agent_evaluable, last_valid_step=last)


def _select_predictions(errors: PairErrors, scores: Any | None, max_predictions: int | None, k: int) -> NDArrayI64:
    """(N, K') indices of the predictions the metric may use."""
    n = errors.ade_m.shape[0]
    if max_predictions is None:
        return np.broadcast_to(np.arange(k, dtype=np.int64), (n, k))
    if scores is None:
        raise MetricInputError("scores: required when max_predictions is given (to keep the best-scored pairs)")
    s = as_float(scores, "scores", ndim=2)
    require_shape(s, "scores", (n, k))
    return top_k_by_score(s, max_predictions)


@dataclass(frozen=True)
class JointDisplacementResult:
    """Joint minADE / minFDE / MR over the pair.

    Attributes:
        min_ade_m: (N,) float64, metres; ``min_kappa mean_i ADE_i(kappa)``, NaN where not evaluable.
        min_fde_m: (N,) float64, metres; ``min_kappa mean_i FDE_i(kappa)``.
        miss: (N,) float64, 1.0 when every kappa has some agent whose final error exceeds the threshold,
            0.0 otherwise, NaN where not evaluable.
        best_ade_index / best_fde_index: (N,) int64 kappa (index into the input K) of the minimum, -1 if
            not evaluable; the first wins ties.
        evaluable: (N,) bool. num_evaluated: number of evaluable samples.
        mean_min_ade_m / mean_min_fde_m / miss_rate: means over the evaluable samples (NaN if none).
        miss_threshold_m: the threshold used, metres.
    """

    min_ade_m: NDArrayF64
    min_fde_m: NDArrayF64
    miss: NDArrayF64
    best_ade_index: NDArrayI64
    best_fde_index: NDArrayI64
    evaluable: NDArrayBool
    num_evaluated: int
    mean_min_ade_m: float
    mean_min_fde_m: float
    miss_rate: float
    miss_threshold_m: float


def joint_displacement_metrics(
    pred_xy: Any,
    gt_xy: Any,
    gt_valid: Any | None = None,
    scores: Any | None = None,
    max_predictions: int | None = None,
    miss_threshold_m: float = MISS_THRESHOLD_ARGOVERSE_M,
) -> JointDisplacementResult:
    """Joint minADE, minFDE and MR over the pair, the same kappa for both agents (SPEC 5).

    Args:
        pred_xy: (N, K, 2, T, 2) metres. gt_xy: (N, 2, T, 2) metres. gt_valid: (N, 2, T) bool or None.
        scores: (N, K), needed only with ``max_predictions``.
        max_predictions: keep only this many best-scored pairs (stable, first wins ties); None keeps all.
        miss_threshold_m: a pair is missed when, for every kappa, some agent's final error is above it.
    """
    errors = pair_errors(pred_xy, gt_xy, gt_valid)
    n, k = errors.ade_m.shape[:2]
    keep = _select_predictions(errors, scores, max_predictions, k)  # (N, K')
    ade = np.take_along_axis(errors.ade_m.mean(axis=-1), keep, axis=1)  # (N, K')
    fde_agents = np.take_along_axis(errors.fde_m, keep[..., None], axis=1)  # (N, K', 2)
    fde = fde_agents.mean(axis=-1)
    evaluable: NDArrayBool = np.asarray(errors.agent_evaluable.all(axis=-1), dtype=bool)

    safe_ade = np.where(evaluable[:, None], ade, np.inf)
    safe_fde = np.where(evaluable[:, None], fde, np.inf)
    ia = np.argmin(safe_ade, axis=1)
    ifd = np.argmin(safe_fde, axis=1)
    rows = np.arange(n)
    min_ade = np.where(evaluable, safe_ade[rows, ia], np.nan)
    min_fde = np.where(evaluable, safe_fde[rows, ifd], np.nan)
    worst_agent_fde = np.where(evaluable[:, None], fde_agents.max(axis=-1), np.inf)
    hit = np.any(worst_agent_fde <= miss_threshold_m, axis=1)
    miss = np.where(evaluable, (~hit).astype(np.float64), np.nan)
    return JointDisplacementResult(
        min_ade_m=min_ade,
        min_fde_m=min_fde,
        miss=miss,
        best_ade_index=np.where(evaluable, keep[rows, ia], -1).astype(np.int64),
        best_fde_index=np.where(evaluable, keep[rows, ifd], -1).astype(np.int64),
        evaluable=evaluable,
        num_evaluated=int(evaluable.sum()),
        mean_min_ade_m=nanmean_or_nan(min_ade),
        mean_min_fde_m=nanmean_or_nan(min_fde),
        miss_rate=nanmean_or_nan(miss),
        miss_threshold_m=float(miss_threshold_m),
    )


@dataclass(frozen=True)
class MarginalDisplacementResult:
    """Per-agent minADE / minFDE / MR, each agent minimised over kappa on its own.

    Attributes:
        min_ade_m / min_fde_m / miss: (N, 2) float64 (agent 0 = A, 1 = B), NaN where the agent has no
            valid future step. ``miss`` is 1.0 when the agent's final error exceeds the threshold for
            every kappa.
        evaluable: (N, 2) bool.
        mean_min_ade_m / mean_min_fde_m / miss_rate: (2,) float64, per-agent means over evaluable samples.
        pooled_min_ade_m / pooled_min_fde_m / pooled_miss_rate: means over every evaluable (sample, agent).
        miss_threshold_m: metres.
    """

    min_ade_m: NDArrayF64
    min_fde_m: NDArrayF64
    miss: NDArrayF64
    evaluable: NDArrayBool
    mean_min_ade_m: NDArrayF64
    mean_min_fde_m: NDArrayF64
    miss_rate: NDArrayF64
    pooled_min_ade_m: float
    pooled_min_fde_m: float
    pooled_miss_rate: float
    miss_threshold_m: float


def marginal_displacement_metrics(
    pred_xy: Any,
    gt_xy: Any,
    gt_valid: Any | None = None,
    scores: Any | None = None,
    max_predictions: int | None = None,
    miss_threshold_m: float = MISS_THRESHOLD_ARGOVERSE_M,
) -> MarginalDisplacementResult:
    """Marginal (per-agent) minADE, minFDE and MR over the same predicted pairs.

    Same inputs as :func:`joint_displacement_metrics`. Each agent takes its own best kappa, so these are
    lower bounds of the joint numbers.
    """
    errors = pair_errors(pred_xy, gt_xy, gt_valid)
    keep = _select_predictions(errors, scores, max_predictions, errors.ade_m.shape[1])
    ade = np.take_along_axis(errors.ade_m, keep[..., None], axis=1)  # (N, K', 2)
    fde = np.take_along_axis(errors.fde_m, keep[..., None], axis=1)
    ev = errors.agent_evaluable  # (N, 2)
    min_ade = np.where(ev, np.where(ev[:, None], ade, np.inf).min(axis=1), np.nan)
    min_fde = np.where(ev, np.where(ev[:, None], fde, np.inf).min(axis=1), np.nan)
    miss = np.where(ev, (min_fde > miss_threshold_m).astype(np.float64), np.nan)
    per_agent = [np.array([nanmean_or_nan(v[:, i]) for i in range(2)]) for v in (min_ade, min_fde, miss)]
    return MarginalDisplacementResult(
        min_ade_m=min_ade,
        min_fde_m=min_fde,
        miss=miss,
        evaluable=ev,
        mean_min_ade_m=per_agent[0],
        mean_min_fde_m=per_agent[1],
        miss_rate=per_agent[2],
        pooled_min_ade_m=nanmean_or_nan(min_ade),
        pooled_min_fde_m=nanmean_or_nan(min_fde),
        pooled_miss_rate=nanmean_or_nan(miss),
        miss_threshold_m=float(miss_threshold_m),
    )

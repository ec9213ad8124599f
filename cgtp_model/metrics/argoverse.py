"""The official single-agent Argoverse 1 forecasting metrics (argoverse-api ``eval_forecasting``).

Re-implemented from the rules the official evaluator follows (not copied), per sequence:

1. With probabilities: sort the forecasts by probability, descending and *stable*; keep the first
   ``max_guesses``; renormalise the kept probabilities to sum to 1. Without: keep the first
   ``max_guesses`` forecasts in the given order (no probability-based metrics then).
2. The min-FDE mode is the kept forecast with the smallest final displacement at ``horizon`` (the
   first one wins ties). minFDE is its FDE and **minADE is the ADE of that same mode** (not the
   minimum ADE over modes).
3. MR: 1 when minFDE > ``miss_threshold_m`` (strictly), else 0.
4. With p the renormalised probability of the min-FDE mode:
   ``p-minX = minX + min(-ln p, -ln 0.05)``, ``brier-minX = minX + (1 - p)^2``,
   ``p-MR = 1`` on a miss, else ``1 - p``.

The leaderboard setting is K = 6, horizon 30 (3 s at 10 Hz), miss threshold 2.0 m. The golden cases in
``shared/data/golden_metrics`` use a 1.0 m threshold.
"""

from __future__ import annotations

import math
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
)

LOW_PROB_THRESHOLD_FOR_METRICS: Final = 0.05
"""Probabilities below this are clipped in the p-minADE / p-minFDE penalty (official constant)."""
ARGOVERSE_MAX_GUESSES: Final = 6
ARGOVERSE_HORIZON_STEPS: Final = 30
ARGOVERSE_MISS_THRESHOLD_M: Final = 2.0


@dataclass(frozen=True)
class ArgoverseOfficialResult:
    """Per-sequence values and their means. Probability-based fields are None without probabilities.

    Attributes (per sequence, (N,) float64, metres or rates; NaN where the sequence is not evaluable):
        min_ade_m: ADE of the min-FDE mode. min_fde_m: its FDE. miss: 1.0 / 0.0.
        mode_index: (N,) int64, index (into the input K) of the min-FDE mode, -1 if not evaluable.
        mode_probability: renormalised probability of that mode.
        p_min_ade_m, p_min_fde_m, p_miss, brier_min_ade_m, brier_min_fde_m.
        evaluable: (N,) bool (ground truth valid over the whole horizon). num_evaluated: int.
        max_guesses, horizon_steps, miss_threshold_m: the setting used.
    """

    min_ade_m: NDArrayF64
    min_fde_m: NDArrayF64
    miss: NDArrayF64
    mode_index: NDArrayI64
    mode_probability: NDArrayF64 | None
    p_min_ade_m: NDArrayF64 | None
    p_min_fde_m: NDArrayF64 | None
    p_miss: NDArrayF64 | None
    brier_min_ade_m: NDArrayF64 | None
    brier_min_fde_m: NDArrayF64 | None
    evaluable: NDArrayBool
    num_evaluated: int
    max_guesses: int
    horizon_steps: int
    miss_threshold_m: float

    def means(self) -> dict[str, float]:
        """The official metric names (``minADE``, ``p-minFDE``, ...) mapped to their means."""
        out = {
            "minADE": nanmean_or_nan(self.min_ade_m),
            "minFDE": nanmean_or_nan(self.min_fde_m),
            "MR": nanmean_or_nan(self.miss),
        }
        optional = {
            "p-minADE": self.p_min_ade_m,
            "p-minFDE": self.p_min_fde_m,
            "p-MR": self.p_miss,
            "brier-minADE": self.brier_min_ade_m,
            "brier-minFDE": self.brier_min_fde_m,
        }
        for name, values in optional.items():
            if values is not None:
                out[name] = nanmean_or_nan(values)
        return out


def argoverse_official_metrics(
    forecasts_xy: Any,
    gt_xy: Any,
    probabilities: Any | None = None,
    max_guesses: int = ARGOVERSE_MAX_GUESSES,
    horizon_steps: int = ARGOVERSE_HORIZON_STEPS,
    miss_threshold_m: float = ARGOVERSE_MISS_THRESHOLD_M,
    gt_valid: Any | None = None,
) -> ArgoverseOfficialResult:
    """Official single-agent Argoverse 1 metrics for N sequences (see the module docstring for the rules).

    Args:
        forecasts_xy: (N, K, T, 2) float, metres, same frame as ``gt_xy``; T >= horizon_steps.
        gt_xy: (N, T_gt, 2) float, metres; T_gt >= horizon_steps.
        probabilities: (N, K) non-negative floats (need not sum to 1), or None.
        max_guesses: forecasts kept per sequence (K = 6 on the leaderboard).
        horizon_steps: steps scored (30 = 3 s at 10 Hz).
        miss_threshold_m: MR threshold, metres.
        gt_valid: (N, T_gt) bool or None. The official metric has no masks: a sequence whose ground truth
            is not valid over the whole horizon is not evaluable (NaN, left out of the means).
    """
    fc = as_float(forecasts_xy, "forecasts_xy", ndim=4, last=(2,))
    n, k, t, _ = fc.shape
    gt = as_float(gt_xy, "gt_xy", ndim=3, last=(2,))
    if gt.shape[0] != n:
        raise MetricInputError(f"gt_xy: expected {n} sequences like forecasts_xy, got shape {gt.shape}")
    if horizon_steps < 1 or t < horizon_steps or gt.shape[1] < horizon_steps:
        raise MetricInputError(
            f"horizon_steps={horizon_steps}: forecasts have {t} steps and ground truth {gt.shape[1]}; both need "
            "at least horizon_steps"
        )
    if max_guesses < 1:
        raise MetricInputError(f"max_guesses: must be at least 1, got {max_guesses}")
    if gt_valid is None:
        evaluable: NDArrayBool = np.ones(n, dtype=bool)
    else:
        valid = as_bool(gt_valid, "gt_valid", ndim=2)
        require_shape(valid, "gt_valid", gt.shape[:2])
        evaluable = np.asarray(valid[:, :horizon_steps].all(axis=1), dtype=bool)

    kept = min(max_guesses, k)
    rows = np.arange(n)
    probs: NDArrayF64 | None = None
    if probabilities is not None:
        p = as_float(probabilities, "probabilities", ndim=2)
        require_shape(p, "probabilities", (n, k))
        if np.any(p < 0):
            raise MetricInputError("probabilities: must be non-negative (apply a softmax to logits first)")
        order = np.argsort(-p, axis=1, kind="stable")[:, :kept]
        pruned = p[rows[:, None], order]
        total = pruned.sum(axis=1, keepdims=True)
        if np.any(total <= 0):
            raise MetricInputError("probabilities: the kept probabilities of a sequence sum to 0")
        probs = pruned / total
    else:
        order = np.broadcast_to(np.arange(kept), (n, kept))

    sel = fc[rows[:, None], order, :horizon_steps]  # (N, kept, H, 2)
    dist = np.linalg.norm(sel - gt[:, None, :horizon_steps], axis=-1)  # (N, kept, H)
    fde = dist[..., -1]
    mode = np.argmin(fde, axis=1)  # first minimum wins, as the official strict "<" scan
    min_fde = fde[rows, mode]
    min_ade = dist[rows, mode].mean(axis=-1)
    miss = (min_fde > miss_threshold_m).astype(np.float64)

    def masked(values: NDArrayF64) -> NDArrayF64:
        return np.where(evaluable, values, np.nan)

    result_probs: dict[str, NDArrayF64 | None] = dict.fromkeys(
        ("mode_probability", "p_min_ade_m", "p_min_fde_m", "p_miss", "brier_min_ade_m", "brier_min_fde_m")
    )
    if probs is not None:
        pm = probs[rows, mode]
        with np.errstate(divide="ignore"):
            penalty = np.minimum(-np.log(pm), -math.log(LOW_PROB_THRESHOLD_FOR_METRICS))
        brier = (1.0 - pm) ** 2
        result_probs = {
            "mode_probability": masked(pm),
            "p_min_ade_m": masked(min_ade + penalty),
            "p_min_fde_m": masked(min_fde + penalty),
            "p_miss": masked(np.where(miss > 0, 1.0, 1.0 - pm)),
            "brier_min_ade_m": masked(min_ade + brier),
            "brier_min_fde_m": masked(min_fde + brier),
        }
    return ArgoverseOfficialResult(
        min_ade_m=masked(min_ade),
        min_fde_m=masked(min_fde),
        miss=masked(miss),
        mode_index=np.where(evaluable, order[rows, mode], -1).astype(np.int64),
        evaluable=evaluable,
        num_evaluated=int(evaluable.sum()),
        max_guesses=max_guesses,
        horizon_steps=horizon_steps,
        miss_threshold_m=float(miss_threshold_m),
        **result_probs,
    )


def argoverse_official_metrics_per_agent(
    pred_xy: Any,
    scores: Any | None,
    gt_xy: Any,
    gt_valid: Any | None = None,
    max_guesses: int = ARGOVERSE_MAX_GUESSES,
    horizon_steps: int = ARGOVERSE_HORIZON_STEPS,
    miss_threshold_m: float = ARGOVERSE_MISS_THRESHOLD_M,
) -> tuple[ArgoverseOfficialResult, ArgoverseOfficialResult]:
    """The official single-agent forms applied to agent A and to agent B of predicted pairs.

    Each agent's forecasts are its trajectories in the K predicted pairs, ranked by the joint pair
    ``scores`` (N, K), which must be non-negative probabilities (renormalised after pruning, as the
    official code does); None ranks by the given order and skips the probability-based metrics.
    pred_xy: (N, K, 2, T, 2); gt_xy: (N, 2, T, 2); gt_valid: (N, 2, T) bool or None. Metres, each agent's
    prediction in the same frame as its ground truth.
    """
    pred = as_float(pred_xy, "pred_xy", ndim=5)
    gt = as_float(gt_xy, "gt_xy", ndim=4)
    if pred.shape[2] != 2 or gt.shape[1] != 2:
        raise MetricInputError(f"pred_xy / gt_xy: expected an agent axis of size 2, got {pred.shape} and {gt.shape}")
    valid = None if gt_valid is None else as_bool(gt_valid, "gt_valid", ndim=3)
    out = [
        argoverse_official_metrics(
            pred[:, :, i],
            gt[:, i],
            scores,
            max_guesses=max_guesses,
            horizon_steps=horizon_steps,
            miss_threshold_m=miss_threshold_m,
            gt_valid=None if valid is None else valid[:, i],
        )
        for i in range(2)
    ]
    return out[0], out[1]

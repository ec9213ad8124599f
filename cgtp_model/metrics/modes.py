"""Joint-mode metrics of the hidden-intention benchmark: mode coverage, coherent top pair, oracle.

Only ``cgtp-synth --kind hidden-*`` scenes can give these: each sample has two known joint modes,
the futures of the two branches of B's decision (mode 0: B does not go and A keeps going; mode 1:
B goes and A gives way), with their endpoints ``mode_endpoint_xy`` and the stated probability
``p = P(B goes)`` in the store (docs/synthetic.md).

Reading a predicted pair's modes (decision, docs/metrics.md): each agent's predicted **endpoint** is
given the mode whose endpoint of that agent is nearest (Euclidean, in that agent's frame; a tie goes
to mode 0). The generator keeps only scenes where A's and B's mode endpoints each lie at least 2 m
apart, so the nearest endpoint is a well-posed reading, and it needs no lane lookup. A pair is
**coherent** when its A and B modes agree; it **covers** the true joint mode when both agree with it.

- :func:`mode_coverage`: the fraction of samples whose true joint mode is covered by one of the K
  best-scored pairs.
- :func:`coherent_top_pair`: the fraction of samples whose best-scored pair is coherent.
- :func:`mode_oracle`: the best any predictor can do in expectation, from the known probabilities.
  The joint modes have probabilities ``(1 - p, p)`` and the two incoherent combinations 0, so

  - coverage@K <= mean over samples of the sum of the K largest joint-mode probabilities:
    ``max(p, 1 - p)`` for K = 1, and 1 for K >= 2;
  - coherent top pair <= 1, and 1 is reachable together with the coverage bound (put the most
    probable joint mode on top), so the oracle is 1.0;
  - joint MR@1 >= mean of ``1 - max(p, 1 - p)`` over the samples where one pair cannot hit both
    modes (A's or B's two mode endpoints more than twice the miss threshold apart), 0 elsewhere;
    MR@K >= 0 for K >= 2.

All inputs are numpy arrays (or torch tensors); shapes: N samples, K predicted pairs, M = 2 modes.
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
    as_float,
    as_numpy,
    require_shape,
    top_k_by_score,
)
from cgtp_model.metrics.displacement import MISS_THRESHOLD_ARGOVERSE_M

NUM_MODES: Final = 2


def _mode_endpoints(mode_endpoint_xy: Any, n: int | None = None) -> NDArrayF64:
    ends = as_float(mode_endpoint_xy, "mode_endpoint_xy", ndim=4, last=(NUM_MODES, 2))
    if ends.shape[1] != NUM_MODES:
        raise MetricInputError(f"mode_endpoint_xy: expected shape (N, {NUM_MODES}, 2, 2), got {ends.shape}")
    if n is not None:
        require_shape(ends, "mode_endpoint_xy", (n, NUM_MODES, 2, 2))
    return ends


def predicted_modes(pred_endpoint_xy: Any, mode_endpoint_xy: Any) -> NDArrayI64:
    """The mode each predicted endpoint implies: the nearest mode endpoint of that agent.

    Args:
        pred_endpoint_xy: (N, K, 2, 2) float, metres: sample, pair, agent (0 = A, 1 = B), xy; each agent
            in the frame of its ``mode_endpoint_xy`` (the store's: A in A's frame, B in B's).
        mode_endpoint_xy: (N, 2, 2, 2) float, metres: sample, mode (0 = B does not go, 1 = B goes),
            agent, xy.

    Returns:
        (N, K, 2) int64 mode index per pair and agent; a tie goes to mode 0.
    """
    pred = as_float(pred_endpoint_xy, "pred_endpoint_xy", ndim=4, last=(2, 2))
    ends = _mode_endpoints(mode_endpoint_xy, pred.shape[0])
    dist = np.linalg.norm(pred[:, :, None] - ends[:, None], axis=-1)  # (N, K, M, 2)
    return np.argmin(dist, axis=2).astype(np.int64)


@dataclass(frozen=True)
class ModeCoverageResult:
    """Mode coverage at K.

    Attributes:
        covered: (N,) bool, one of the K best-scored pairs has A's and B's modes equal to the true mode.
        k: the K used (at most the number of pairs). num_evaluated: N. coverage: mean of ``covered``
            (NaN when N = 0).
    """

    covered: NDArrayBool
    k: int
    num_evaluated: int
    coverage: float


def mode_coverage(pred_endpoint_xy: Any, scores: Any, mode_endpoint_xy: Any, true_mode: Any,
                  k: int) -> ModeCoverageResult:
    """Is the true joint mode among the ``k`` best-scored pairs? (module docstring)

    Args:
        pred_endpoint_xy: (N, K, 2, 2), scores: (N, K) any monotone score, mode_endpoint_xy: (N, 2, 2, 2)
            as in :func:`predicted_modes`; true_mode: (N,) int (0 or 1) or bool (``latent_decision``).
        k: pairs to consider (>= 1; more than K uses all K), best scores first, the first wins ties.
    """
    modes = predicted_modes(pred_endpoint_xy, mode_endpoint_xy)
    n, kk = modes.shape[:2]
    s = as_float(scores, "scores", ndim=2)
    require_shape(s, "scores", (n, kk))
    truth = _true_mode(true_mode, n)
    keep = top_k_by_score(s, k)  # (N, k')
    top = np.take_along_axis(modes, keep[..., None], axis=1)  # (N, k', 2)
    covered = ((top[..., 0] == truth[:, None]) & (top[..., 1] == truth[:, None])).any(axis=1)
    return ModeCoverageResult(covered=covered, k=int(keep.shape[1]), num_evaluated=n,
                              coverage=float(covered.mean()) if n else float("nan"))


def _true_mode(true_mode: Any, n: int) -> NDArrayI64:
    arr = as_numpy(true_mode)
    if arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.integer):
        truth = arr.astype(np.int64)
    else:
        raise MetricInputError(f"true_mode: expected bool or int modes, got dtype {arr.dtype}")
    require_shape(truth, "true_mode", (n,))
    if not np.isin(truth, (0, 1)).all():
        raise MetricInputError("true_mode: modes must be 0 (B does not go) or 1 (B goes)")
    return truth


@dataclass(frozen=True)
class CoherentTopPairResult:
    """Coherence of the best-scored pair.

    Attributes:
        coherent: (N,) bool, the top pair's A and B modes agree.
        top_mode: (N, 2) int64, the top pair's modes of A and B.
        num_evaluated: N. rate: mean of ``coherent`` (NaN when N = 0).
    """

    coherent: NDArrayBool
    top_mode: NDArrayI64
    num_evaluated: int
    rate: float


def coherent_top_pair(pred_endpoint_xy: Any, scores: Any, mode_endpoint_xy: Any) -> CoherentTopPairResult:
    """Do the best-scored pair's A and B modes agree? Inputs as in :func:`mode_coverage`."""
    modes = predicted_modes(pred_endpoint_xy, mode_endpoint_xy)
    n, kk = modes.shape[:2]
    s = as_float(scores, "scores", ndim=2)
    require_shape(s, "scores", (n, kk))
    top = modes[np.arange(n), top_k_by_score(s, 1)[:, 0]] if n else np.zeros((0, 2), dtype=np.int64)
    coherent = top[:, 0] == top[:, 1]
    return CoherentTopPairResult(coherent=coherent, top_mode=top, num_evaluated=n,
                                 rate=float(coherent.mean()) if n else float("nan"))


@dataclass(frozen=True)
class ModeOracle:
    """The best any predictor can do in expectation (module docstring).

    Attributes:
        coverage_at: {K: upper bound of mode coverage at K}.
        coherent_top_pair: upper bound of the coherent top-pair rate (1.0).
        miss_rate_at_1_lower_bound: lower bound of the joint MR of the top pair alone.
        separable: (N,) bool, one pair cannot hit both modes (some agent's mode endpoints are more
            than twice ``miss_threshold_m`` apart). num_evaluated: N.
    """

    coverage_at: dict[int, float]
    coherent_top_pair: float
    miss_rate_at_1_lower_bound: float
    separable: NDArrayBool
    num_evaluated: int
    miss_threshold_m: float


def mode_oracle(decision_probability: Any, ks: tuple[int, ...] = (1, 2), mode_endpoint_xy: Any | None = None,
                miss_threshold_m: float = MISS_THRESHOLD_ARGOVERSE_M) -> ModeOracle:
    """Bounds from the known probabilities ``p = P(B goes)`` (N,) of each sample.

    ``mode_endpoint_xy`` (N, 2, 2, 2) is needed for the MR bound (NaN without it).
    """
    p = as_float(decision_probability, "decision_probability", ndim=1)
    if ((p < 0) | (p > 1)).any():
        raise MetricInputError("decision_probability: probabilities must lie in [0, 1]")
    n = p.shape[0]
    joint = np.sort(np.stack([1.0 - p, p], axis=1), axis=1)[:, ::-1]  # (N, 2), largest first
    coverage = {}
    for k in ks:
        if k < 1:
            raise MetricInputError(f"ks: K must be at least 1, got {k}")
        coverage[int(k)] = float(joint[:, :k].sum(axis=1).mean()) if n else float("nan")
    if mode_endpoint_xy is None:
        separable = np.zeros(n, dtype=bool)
        mr = float("nan")
    else:
        ends = _mode_endpoints(mode_endpoint_xy, n)
        separation = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=-1)  # (N, 2)
        separable = (separation > 2.0 * miss_threshold_m).any(axis=1)
        mr = float(np.where(separable, 1.0 - joint[:, 0], 0.0).mean()) if n else float("nan")
    return ModeOracle(coverage_at=coverage, coherent_top_pair=1.0 if n else float("nan"),
                      miss_rate_at_1_lower_bound=mr, separable=separable, num_evaluated=n,
                      miss_threshold_m=miss_threshold_m)


def hidden_intention_metrics(pred_endpoint_xy: Any, scores: Any, mode_endpoint_xy: Any, latent_decision: Any,
                             decision_probability: Any, ks: tuple[int, ...] = (1, 2, 6),
                             miss_threshold_m: float = MISS_THRESHOLD_ARGOVERSE_M) -> dict[str, Any]:
    """Mode coverage at each K of ``ks``, coherent top pair, and the oracle line, as a JSON-ready dict.

    Inputs as in :func:`mode_coverage` and :func:`mode_oracle`, over the labelled samples only.
    ``{"num_samples", "mode_coverage": {"K=1": ...}, "coherent_top_pair", "oracle": {"mode_coverage":
    {...}, "coherent_top_pair", "MR@1_lower_bound"}, "joint_mode_frequency": {"b_goes": ...}}``.
    """
    p = as_float(decision_probability, "decision_probability", ndim=1)
    truth = _true_mode(latent_decision, p.shape[0])
    num_pairs = as_float(scores, "scores", ndim=2).shape[1]
    usable = tuple(sorted({min(k, num_pairs) for k in ks}))
    cover = {f"K={k}": mode_coverage(pred_endpoint_xy, scores, mode_endpoint_xy, truth, k).coverage for k in usable}
    coherent = coherent_top_pair(pred_endpoint_xy, scores, mode_endpoint_xy)
    oracle = mode_oracle(p, usable, mode_endpoint_xy, miss_threshold_m)
    return {
        "num_samples": int(truth.shape[0]),
        "mode_coverage": cover,
        "coherent_top_pair": coherent.rate,
        "oracle": {
            "mode_coverage": {f"K={k}": v for k, v in oracle.coverage_at.items()},
            "coherent_top_pair": oracle.coherent_top_pair,
            "MR@1_lower_bound": oracle.miss_rate_at_1_lower_bound,
            "miss_threshold_m": miss_threshold_m,
        },
        "joint_mode_frequency": {"b_goes": float(truth.mean()) if truth.size else float("nan"),
                                 "stated_probability_mean": float(p.mean()) if p.size else float("nan")},
    }

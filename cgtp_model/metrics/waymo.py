"""Waymo Open Motion forms of the joint metrics: speed-scaled miss rate, minADE/minFDE and mAP.

Re-implemented from the definitions of the official ``waymo_open_dataset/metrics/motion_metrics.cc``
and ``motion_metrics_utils.cc`` (see docs/metrics.md for the exact sources); nothing is copied.

Timing. The ground truth is a 10 Hz track that includes the history and the current step
(``current_index``; 10 for Waymo, i.e. 11 observed steps). Predictions are at 2 Hz without the
current step: prediction step ``p`` is track step ``current_index + 5 (p + 1)``, so an 80-step future
(track future indices 0..79) is read at future indices 4, 9, ..., 79
(:func:`subsample_future_to_prediction_rate`). Measurement steps 5, 9 and 15 are 3, 5 and 8 s.

Frames. Each agent's prediction must be in the same frame as its ground truth (its own agent frame, as
the store keeps them, or the world frame); headings are radians counter-clockwise from that frame's +x.
Errors are rotated into the ground truth's heading frame at the measurement step: longitudinal along
the heading, lateral across it.

Joint. A predicted pair is a true positive at a step when *both* agents are within their (speed-scaled)
lateral and longitudinal thresholds; a sample is a miss when no pair among the ``max_predictions``
best-scored ones is a true positive. Samples where an agent's ground truth is invalid at the step are
not evaluated at that step (NaN), as in the official code.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum, IntEnum, unique
from types import MappingProxyType
from typing import Any, Final

import numpy as np

from cgtp_model.metrics._arrays import (
    MetricInputError,
    NDArrayBool,
    NDArrayF64,
    NDArrayI64,
    as_bool,
    as_float,
    as_int,
    nanmean_or_nan,
    require_shape,
    top_k_by_score,
)
from cgtp_model.metrics.boxes import headings_from_motion

WAYMO_TRACK_HZ: Final = 10
WAYMO_PREDICTION_HZ: Final = 2
WAYMO_CURRENT_INDEX: Final = 10
WAYMO_MAX_PREDICTIONS: Final = 6

SPEED_LOWER_BOUND_MPS: Final = 1.4
SPEED_UPPER_BOUND_MPS: Final = 11.0
SPEED_SCALE_LOWER: Final = 0.5
SPEED_SCALE_UPPER: Final = 1.0


@dataclass(frozen=True)
class StepThresholds:
    """One measurement step of the Waymo config: prediction step index and miss thresholds (metres)."""

    measurement_step: int
    lateral_m: float
    longitudinal_m: float

    def seconds(self, prediction_hz: int = WAYMO_PREDICTION_HZ) -> float:
        """Time of this step after the current one, seconds."""
        return (self.measurement_step + 1) / prediction_hz


WAYMO_STEP_THRESHOLDS: Final = (
    StepThresholds(5, 1.0, 2.0),  # 3 s
    StepThresholds(9, 1.8, 3.6),  # 5 s
    StepThresholds(15, 3.0, 6.0),  # 8 s
)


def speed_scale(
    speed_mps: Any,
    lower_bound_mps: float = SPEED_LOWER_BOUND_MPS,
    upper_bound_mps: float = SPEED_UPPER_BOUND_MPS,
    scale_lower: float = SPEED_SCALE_LOWER,
    scale_upper: float = SPEED_SCALE_UPPER,
) -> NDArrayF64:
    """Threshold scale s(v): 0.5 below 1.4 m/s, 1.0 above 11 m/s, linear in between. (...) -> (...)."""
    v = as_float(speed_mps, "speed_mps")
    frac = np.clip((v - lower_bound_mps) / (upper_bound_mps - lower_bound_mps), 0.0, 1.0)
    return np.asarray(scale_lower + (scale_upper - scale_lower) * frac, dtype=np.float64)


def prediction_to_future_index(
    prediction_step: Any, track_hz: int = WAYMO_TRACK_HZ, prediction_hz: int = WAYMO_PREDICTION_HZ
) -> NDArrayI64:
    """Future index (0 = first step after the current one) read by a prediction step: ``r (p + 1) - 1``."""
    if track_hz % prediction_hz != 0:
        raise MetricInputError(f"track_hz={track_hz} must be a multiple of prediction_hz={prediction_hz}")
    ratio = track_hz // prediction_hz
    return np.asarray(ratio * (np.asarray(prediction_step, dtype=np.int64) + 1) - 1, dtype=np.int64)


def subsample_future_to_prediction_rate(
    future: Any, axis: int = -2, track_hz: int = WAYMO_TRACK_HZ, prediction_hz: int = WAYMO_PREDICTION_HZ
) -> np.ndarray:
    """Keep the future steps the 2 Hz predictions are scored at: indices 4, 9, ..., 79 of an 80-step future.

    ``future`` is any array whose ``axis`` is the 10 Hz future time axis (first step after the current
    one at index 0), for example (..., 80, 2) positions (``axis=-2``) or (..., 80) validity (``axis=-1``).
    """
    arr = np.asarray(future)
    t = arr.shape[axis]
    ratio = track_hz // prediction_hz
    idx = prediction_to_future_index(np.arange(t // ratio), track_hz, prediction_hz)
    return np.take(arr, idx, axis=axis)


# --------------------------------------------------------------------------- ground truth
def _fill_invalid(xy: NDArrayF64, valid: NDArrayBool) -> NDArrayF64:
    """Positions with invalid steps replaced by the last valid one (the first valid one before it)."""
    t = xy.shape[-2]
    steps = np.arange(t)
    prev = np.maximum.accumulate(np.where(valid, steps, -1), axis=-1)
    first = np.argmax(valid, axis=-1)[..., None]
    src = np.where(prev >= 0, prev, first)
    return np.take_along_axis(xy, src[..., None], axis=-2)


def _speed_from_positions(xy: NDArrayF64, valid: NDArrayBool, dt_s: float) -> NDArrayF64:
    """(..., T) speed, m/s, from each valid step to the previous valid one (the next one for the first)."""
    t = xy.shape[-2]
    steps = np.arange(t)
    prev = np.maximum.accumulate(np.where(valid, steps, -1), axis=-1)
    prev = np.concatenate([np.full_like(prev[..., :1], -1), prev[..., :-1]], axis=-1)  # strictly before
    nxt_rev = np.minimum.accumulate(np.where(valid, steps, t)[..., ::-1], axis=-1)[..., ::-1]
    nxt = np.concatenate([nxt_rev[..., 1:], np.full_like(nxt_rev[..., :1], t)], axis=-1)  # strictly after
    other = np.where(prev >= 0, prev, np.where(nxt < t, nxt, steps))
    p_other = np.take_along_axis(xy, np.broadcast_to(other[..., None], xy.shape), axis=-2)
    gap = np.abs(steps - other) * dt_s
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.linalg.norm(xy - p_other, axis=-1) / gap
    return np.where((gap > 0) & valid, v, 0.0)


@dataclass(frozen=True)
class WaymoGroundTruth:
    """Ground-truth tracks of the pair at the track rate, history and current step included.

    Attributes:
        xy: (N, 2, T_track, 2) float64, metres, each agent in the frame its predictions use.
        valid: (N, 2, T_track) bool.
        heading_rad: (N, 2, T_track) float64, radians (same frame).
        speed_mps: (N, 2, T_track) float64, m/s.
        current_index: index of the current step (10 for Waymo; T_obs - 1 for the store).
        track_hz, prediction_hz: sampling rates (10 and 2).
    """

    xy: NDArrayF64
    valid: NDArrayBool
    heading_rad: NDArrayF64
    speed_mps: NDArrayF64
    current_index: int
    track_hz: int = WAYMO_TRACK_HZ
    prediction_hz: int = WAYMO_PREDICTION_HZ

    @classmethod
    def build(
        cls,
        xy: Any,
        valid: Any,
        current_index: int,
        heading_rad: Any | None = None,
        speed_mps: Any | None = None,
        current_speed_mps: Any | None = None,
        current_heading_rad: Any | None = None,
        track_hz: int = WAYMO_TRACK_HZ,
        prediction_hz: int = WAYMO_PREDICTION_HZ,
    ) -> WaymoGroundTruth:
        """Validate the arrays and fill in what the dataset lacks.

        Missing headings are estimated from the positions (displacement direction, held while the agent
        barely moves, :func:`~cgtp_model.metrics.boxes.headings_from_motion`; invalid steps hold the last
        valid position); ``current_heading_rad`` (N, 2), e.g. pi/2 in the store's agent frames, seeds it.
        Missing speeds are the distance to the neighbouring valid step over the elapsed time;
        ``current_speed_mps`` (N, 2) (e.g. ``hypot`` of the store's ``velocity_xy``) overrides the
        current step, the one the threshold scale uses.
        """
        p = as_float(xy, "xy", ndim=4, last=(2,))
        n, a, t, _ = p.shape
        if a != 2:
            raise MetricInputError(f"xy: expected shape (N, 2, T_track, 2), got {p.shape}")
        if not 0 <= current_index < t - 1:
            raise MetricInputError(f"current_index={current_index}: must leave at least one future step in {t}")
        if track_hz % prediction_hz != 0:
            raise MetricInputError(f"track_hz={track_hz} must be a multiple of prediction_hz={prediction_hz}")
        v = as_bool(valid, "valid", ndim=3)
        require_shape(v, "valid", (n, 2, t))
        filled = _fill_invalid(p, v)
        if heading_rad is None:
            h = headings_from_motion(filled, initial_heading_rad=current_heading_rad)
            if current_heading_rad is not None:
                # From the current step on, restart from the known current heading.
                fut = headings_from_motion(
                    filled[:, :, current_index + 1 :], filled[:, :, current_index], current_heading_rad
                )
                h = np.concatenate(
                    [
                        h[:, :, :current_index],
                        np.broadcast_to(as_float(current_heading_rad, "current_heading_rad"), (n, 2))[..., None],
                        fut,
                    ],
                    axis=-1,
                )
        else:
            h = as_float(heading_rad, "heading_rad", ndim=3)
            require_shape(h, "heading_rad", (n, 2, t))
        if speed_mps is None:
            s = _speed_from_positions(filled, v, 1.0 / track_hz)
        else:
            s = as_float(speed_mps, "speed_mps", ndim=3).copy()
            require_shape(s, "speed_mps", (n, 2, t))
        if current_speed_mps is not None:
            cs = as_float(current_speed_mps, "current_speed_mps", ndim=2)
            require_shape(cs, "current_speed_mps", (n, 2))
            s = s.copy()
            s[:, :, current_index] = cs
        return cls(
            xy=p,
            valid=v,
            heading_rad=np.asarray(h, dtype=np.float64),
            speed_mps=s,
            current_index=current_index,
            track_hz=track_hz,
            prediction_hz=prediction_hz,
        )

    @property
    def num_prediction_steps(self) -> int:
        """S: prediction steps covering the future at the prediction rate (16 for an 80-step future)."""
        return (self.xy.shape[2] - 1 - self.current_index) * self.prediction_hz // self.track_hz

    def track_index(self, prediction_step: Any) -> NDArrayI64:
        """Track index of a prediction step: ``current_index + r (p + 1)``."""
        return self.current_index + 1 + prediction_to_future_index(prediction_step, self.track_hz, self.prediction_hz)


def _check_pred(pred_xy: Any, gt: WaymoGroundTruth) -> NDArrayF64:
    pred = as_float(pred_xy, "pred_xy", ndim=5)
    n = gt.xy.shape[0]
    s = gt.num_prediction_steps
    if pred.shape[0] != n or pred.shape[2] != 2 or pred.shape[3] != s or pred.shape[4] != 2:
        raise MetricInputError(f"pred_xy: expected (N={n}, K, 2, S={s}, 2) at {gt.prediction_hz} Hz, got {pred.shape}")
    return pred


def _sorted_predictions(pred: NDArrayF64, scores: Any, max_predictions: int | None) -> tuple[NDArrayF64, NDArrayF64]:
    """Predictions and scores re-ordered by score (descending, stable), cut to ``max_predictions``."""
    n, k = pred.shape[:2]
    sc = as_float(scores, "scores", ndim=2)
    require_shape(sc, "scores", (n, k))
    order = top_k_by_score(sc, max_predictions)
    rows = np.arange(n)[:, None]
    return pred[rows, order], sc[rows, order]


def true_positives(pred: NDArrayF64, gt: WaymoGroundTruth, thresholds: StepThresholds) -> NDArrayF64:
    """(N, K) float64: 1.0 when both agents of a pair are within the scaled thresholds at the step,
    0.0 when not, NaN when an agent's ground truth is invalid there.

    ``pred``: (N, K, 2, S, 2) metres at the prediction rate, each agent in its ground truth's frame.
    """
    p = thresholds.measurement_step
    if not 0 <= p < pred.shape[3]:
        raise MetricInputError(f"measurement_step={p}: predictions have {pred.shape[3]} steps")
    ti = int(gt.track_index(p))
    err = pred[:, :, :, p, :] - gt.xy[:, None, :, ti, :]  # (N, K, 2, 2)
    h = gt.heading_rad[:, None, :, ti]
    c, s = np.cos(h), np.sin(h)
    lon = c * err[..., 0] + s * err[..., 1]
    lat = -s * err[..., 0] + c * err[..., 1]
    scale = speed_scale(gt.speed_mps[:, :, gt.current_index])[:, None, :]  # (N, 1, 2)
    within = (np.abs(lat) <= thresholds.lateral_m * scale) & (np.abs(lon) <= thresholds.longitudinal_m * scale)
    tp = within.all(axis=-1).astype(np.float64)  # (N, K)
    defined = np.asarray(gt.valid[:, :, ti].all(axis=-1), dtype=bool)  # (N,)
    return np.where(defined[:, None], tp, np.nan)


# --------------------------------------------------------------------------- miss rate, minADE, minFDE
@dataclass(frozen=True)
class WaymoDisplacementResult:
    """Waymo joint minADE / minFDE / miss rate per measurement step.

    Attributes:
        steps: the measurement step configs used.
        miss: (N, n_steps) float64 1.0 / 0.0, NaN where not evaluated.
        min_ade_m / min_fde_m: (N, n_steps) float64, metres, NaN where not evaluated. ADE averages each
            agent over its valid steps up to the measurement step, then the two agents; FDE is at the
            measurement step itself (invalid there: not evaluated).
        miss_rate / min_ade_mean_m / min_fde_mean_m: (n_steps,) means over evaluated samples.
        miss_rate_mean / ...: the mean over the steps (the leaderboard's average).
        max_predictions: K used (6).
    """

    steps: tuple[StepThresholds, ...]
    miss: NDArrayF64
    min_ade_m: NDArrayF64
    min_fde_m: NDArrayF64
    miss_rate: NDArrayF64
    min_ade_mean_m: NDArrayF64
    min_fde_mean_m: NDArrayF64
    miss_rate_mean: float
    min_ade_mean_over_steps_m: float
    min_fde_mean_over_steps_m: float
    max_predictions: int | None


def waymo_displacement_metrics(
    pred_xy: Any,
    scores: Any,
    gt: WaymoGroundTruth,
    steps: Sequence[StepThresholds] = WAYMO_STEP_THRESHOLDS,
    max_predictions: int | None = WAYMO_MAX_PREDICTIONS,
) -> WaymoDisplacementResult:
    """Joint Waymo miss rate (lateral/longitudinal, speed-scaled), minADE and minFDE.

    Args:
        pred_xy: (N, K, 2, S, 2) float, metres, at the prediction rate (2 Hz, S = 16 for 8 s).
        scores: (N, K); the ``max_predictions`` best-scored pairs are used (K = 6 for Waymo).
        gt: the pair's ground truth, see :class:`WaymoGroundTruth`.
        steps: measurement steps and thresholds (3, 5, 8 s by default).
    """
    pred = _check_pred(pred_xy, gt)
    pred, _ = _sorted_predictions(pred, scores, max_predictions)
    n = pred.shape[0]
    miss = np.full((n, len(steps)), np.nan)
    ade = np.full((n, len(steps)), np.nan)
    fde = np.full((n, len(steps)), np.nan)
    all_idx = gt.track_index(np.arange(pred.shape[3]))  # (S,)
    gt_s = gt.xy[:, :, all_idx]  # (N, 2, S, 2)
    valid_s = gt.valid[:, :, all_idx]  # (N, 2, S)
    dist = np.linalg.norm(pred - gt_s[:, None], axis=-1)  # (N, K, 2, S)
    for j, cfg in enumerate(steps):
        tp = true_positives(pred, gt, cfg)
        defined = ~np.isnan(tp[:, 0]) if tp.shape[1] else np.zeros(n, dtype=bool)
        miss[:, j] = np.where(defined, 1.0 - np.where(defined[:, None], tp, 0.0).max(axis=1), np.nan)
        p = cfg.measurement_step
        w = valid_s[:, :, : p + 1]
        cnt = w.sum(axis=-1)  # (N, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            agent_ade = (dist[..., : p + 1] * w[:, None]).sum(axis=-1) / cnt[:, None]  # (N, K, 2)
        ok_ade = (cnt > 0).all(axis=-1)
        ade[:, j] = np.where(ok_ade, np.where(ok_ade[:, None], agent_ade.mean(axis=-1), np.inf).min(axis=1), np.nan)
        ok_fde = np.asarray(valid_s[:, :, p].all(axis=-1), dtype=bool)
        fde_pairs = dist[..., p].mean(axis=-1)  # (N, K)
        fde[:, j] = np.where(ok_fde, np.where(ok_fde[:, None], fde_pairs, np.inf).min(axis=1), np.nan)
    mr = np.array([nanmean_or_nan(miss[:, j]) for j in range(len(steps))])
    ma = np.array([nanmean_or_nan(ade[:, j]) for j in range(len(steps))])
    mf = np.array([nanmean_or_nan(fde[:, j]) for j in range(len(steps))])
    return WaymoDisplacementResult(
        steps=tuple(steps),
        miss=miss,
        min_ade_m=ade,
        min_fde_m=fde,
        miss_rate=mr,
        min_ade_mean_m=ma,
        min_fde_mean_m=mf,
        miss_rate_mean=nanmean_or_nan(mr),
        min_ade_mean_over_steps_m=nanmean_or_nan(ma),
        min_fde_mean_over_steps_m=nanmean_or_nan(mf),
        max_predictions=max_predictions,
    )


# --------------------------------------------------------------------------- trajectory buckets
@unique
class TrajectoryType(IntEnum):
    """Waymo trajectory buckets, with the official enum values (``motion_metrics_utils.h``)."""

    STATIONARY = 0
    STRAIGHT = 1
    STRAIGHT_LEFT = 2
    STRAIGHT_RIGHT = 3
    LEFT_U_TURN = 4
    LEFT_TURN = 5
    RIGHT_U_TURN = 6
    RIGHT_TURN = 7


NUM_TRAJECTORY_TYPES: Final = len(TrajectoryType)
UNCLASSIFIED: Final = -1

# Joint bucket of a pair: the agent type with the higher priority wins (official priority order).
_TYPE_PRIORITY: Final = {
    TrajectoryType.STATIONARY: 0,
    TrajectoryType.STRAIGHT: 1,
    TrajectoryType.STRAIGHT_RIGHT: 2,
    TrajectoryType.STRAIGHT_LEFT: 3,
    TrajectoryType.RIGHT_TURN: 4,
    TrajectoryType.LEFT_TURN: 5,
    TrajectoryType.LEFT_U_TURN: 6,
    TrajectoryType.RIGHT_U_TURN: 7,
}


@unique
class BucketVersion(Enum):
    """Which version of Waymo's trajectory classifier defines the mAP buckets."""

    ORIGINAL_2021 = "waymo-2021"
    """The original constants (the paper's era, WOMD v1.0-v1.2 tooling)."""
    REVISED_2024_03 = "waymo-2024-03"
    """The March 2024 revision of ``ClassifyTrack``."""


@dataclass(frozen=True)
class BucketConstants:
    """Constants and rule variants of one classifier version (units: m/s, m, rad).

    ``normalize_heading_diff``: the heading change is wrapped to [-pi, pi) (revised) or used raw
    (original). ``right_turn_needs_heading_change``: a right (u-)turn also requires the heading change
    to be below ``-max_abs_heading_diff_straight_rad`` (original) or only a rightward displacement
    (revised).
    """

    max_speed_stationary_mps: float
    max_displacement_stationary_m: float
    max_lateral_displacement_straight_m: float
    min_longitudinal_displacement_u_turn_m: float
    max_abs_heading_diff_straight_rad: float
    normalize_heading_diff: bool
    right_turn_needs_heading_change: bool


BUCKET_CONSTANTS: Final[Mapping[BucketVersion, BucketConstants]] = MappingProxyType(
    {
        BucketVersion.ORIGINAL_2021: BucketConstants(2.0, 5.0, 5.0, -5.0, np.pi / 6.0, False, True),
        BucketVersion.REVISED_2024_03: BucketConstants(2.0, 3.0, 2.5, 0.0, np.pi / 6.0, True, False),
    }
)


def classify_trajectory_type(
    start_xy: Any,
    start_heading_rad: Any,
    start_speed_mps: Any,
    end_xy: Any,
    end_heading_rad: Any,
    end_speed_mps: Any,
    version: BucketVersion,
) -> NDArrayI64:
    """Bucket of each trajectory from its current (start) state and its last valid (end) state.

    All arguments broadcast: xy (..., 2) metres, headings (...) radians, speeds (...) m/s, one frame.
    Returns (...) int64 :class:`TrajectoryType` values.
    """
    k = BUCKET_CONSTANTS[version]
    s0 = as_float(start_xy, "start_xy", last=(2,))
    s1 = as_float(end_xy, "end_xy", last=(2,))
    h0 = as_float(start_heading_rad, "start_heading_rad")
    h1 = as_float(end_heading_rad, "end_heading_rad")
    v = np.maximum(as_float(start_speed_mps, "start_speed_mps"), as_float(end_speed_mps, "end_speed_mps"))
    d = s1 - s0
    disp = np.hypot(d[..., 0], d[..., 1])
    dh = h1 - h0
    if k.normalize_heading_diff:
        dh = np.mod(dh + np.pi, 2.0 * np.pi) - np.pi
    c, s = np.cos(h0), np.sin(h0)
    dx = c * d[..., 0] + s * d[..., 1]  # longitudinal, along the start heading
    dy = -s * d[..., 0] + c * d[..., 1]  # lateral, positive to the left
    dx, dy, dh, v, disp = np.broadcast_arrays(dx, dy, dh, v, disp)

    out = np.full(dx.shape, int(TrajectoryType.LEFT_TURN), dtype=np.int64)
    left_u = dx < k.min_longitudinal_displacement_u_turn_m
    out = np.where(left_u, int(TrajectoryType.LEFT_U_TURN), out)
    right = dy < 0
    if k.right_turn_needs_heading_change:
        right = right & (dh < -k.max_abs_heading_diff_straight_rad)
    right_kind = np.where(left_u, int(TrajectoryType.RIGHT_U_TURN), int(TrajectoryType.RIGHT_TURN))
    out = np.where(right, right_kind, out)
    straight_like = np.abs(dh) < k.max_abs_heading_diff_straight_rad
    straight_kind = np.where(
        np.abs(dy) < k.max_lateral_displacement_straight_m,
        int(TrajectoryType.STRAIGHT),
        np.where(dy < 0, int(TrajectoryType.STRAIGHT_RIGHT), int(TrajectoryType.STRAIGHT_LEFT)),
    )
    out = np.where(straight_like, straight_kind, out)
    stationary = (v < k.max_speed_stationary_mps) & (disp < k.max_displacement_stationary_m)
    out = np.where(stationary, int(TrajectoryType.STATIONARY), out)
    return np.asarray(out, dtype=np.int64)


def classify_ground_truth(gt: WaymoGroundTruth, version: BucketVersion) -> NDArrayI64:
    """(N, 2) bucket of each agent from the current step to its last valid future step; -1 when the
    current step is invalid or no future step is valid."""
    n = gt.xy.shape[0]
    c = gt.current_index
    fut_valid = gt.valid[:, :, c + 1 :]
    has_future = fut_valid.any(axis=-1)
    t_fut = fut_valid.shape[-1]
    last = c + 1 + (t_fut - 1 - np.argmax(fut_valid[..., ::-1], axis=-1))  # (N, 2)
    rows = np.arange(n)[:, None]
    agents = np.arange(2)[None, :]
    types = classify_trajectory_type(
        gt.xy[:, :, c],
        gt.heading_rad[:, :, c],
        gt.speed_mps[:, :, c],
        gt.xy[rows, agents, last],
        gt.heading_rad[rows, agents, last],
        gt.speed_mps[rows, agents, last],
        version,
    )
    ok = has_future & gt.valid[:, :, c]
    return np.where(ok, types, UNCLASSIFIED).astype(np.int64)


def joint_trajectory_type(types: Any, bin_right_u_turn: bool = True) -> NDArrayI64:
    """(N,) bucket of a pair from (N, 2) per-agent buckets: the higher-priority type wins (official order
    stationary < straight < straight-right < straight-left < right turn < left turn < left u-turn < right
    u-turn); -1 if neither agent is classified. ``bin_right_u_turn`` puts right u-turns with right turns,
    as the official mAP does (right u-turns do not exist in right-hand traffic)."""
    t = as_int(types, "types", ndim=2)
    if t.shape[1] != 2:
        raise MetricInputError(f"types: expected shape (N, 2), got {t.shape}")
    prio = np.full(NUM_TRAJECTORY_TYPES + 1, -1, dtype=np.int64)  # last slot: unclassified
    for tt, p in _TYPE_PRIORITY.items():
        prio[int(tt)] = p
    idx = np.where(t >= 0, t, NUM_TRAJECTORY_TYPES)
    winner = np.take_along_axis(t, np.argmax(prio[idx], axis=1)[:, None], axis=1)[:, 0]
    out = np.where((t >= 0).any(axis=1), winner, UNCLASSIFIED)
    if bin_right_u_turn:
        out = np.where(out == int(TrajectoryType.RIGHT_U_TURN), int(TrajectoryType.RIGHT_TURN), out)
    return np.asarray(out, dtype=np.int64)


# --------------------------------------------------------------------------- average precision
def average_precision(confidence: Any, true_positive: Any, num_positives: int) -> float:
    """Area under the interpolated precision-recall curve (PASCAL VOC, all points; Waymo's mAP form).

    Samples are sorted by confidence, descending; among equal confidences false positives come first.
    Precision and recall are cumulative (recall = TP / ``num_positives``); the interpolated precision at
    a point is the best precision at that or any higher recall, and AP sums it over the recall steps.

    Args:
        confidence: (M,) float. true_positive: (M,) bool. num_positives: ground-truth count (> 0 if M > 0).
    Returns:
        AP in [0, 1]; 0.0 for M = 0.
    """
    conf = as_float(confidence, "confidence", ndim=1)
    tp = as_bool(true_positive, "true_positive", ndim=1)
    require_shape(tp, "true_positive", conf.shape)
    if conf.size == 0:
        return 0.0
    if num_positives <= 0:
        raise MetricInputError(f"num_positives: must be positive when there are samples, got {num_positives}")
    order = np.lexsort((tp, -conf))  # primary: confidence descending; secondary: FP (False) first
    hits = tp[order].astype(np.float64)
    cum = np.cumsum(hits)
    precision = cum / np.arange(1, conf.size + 1)
    recall = cum / num_positives
    interp = np.maximum.accumulate(precision[::-1])[::-1]
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float(np.sum(steps * interp))


@dataclass(frozen=True)
class WaymoMapResult:
    """Waymo mAP over trajectory buckets, per measurement step.

    Attributes:
        version: the bucket-classifier version used (always report it with the number).
        bin_right_u_turn: whether right u-turns were merged into right turns (official: True).
        steps: measurement step configs.
        buckets: (N,) int64 joint bucket of each sample (-1: unclassified, not scored).
        ap: (n_steps, 8) float64 AP per bucket, NaN for buckets without samples.
        num_trajectories: (n_steps, 8) int64 samples that produced a measurement per bucket.
        map_per_step: (n_steps,) mean AP over non-empty buckets (0.0 if every bucket is empty).
        map: mean of ``map_per_step`` (the leaderboard's average over 3, 5, 8 s).
    """

    version: BucketVersion
    bin_right_u_turn: bool
    steps: tuple[StepThresholds, ...]
    buckets: NDArrayI64
    ap: NDArrayF64
    num_trajectories: NDArrayI64
    map_per_step: NDArrayF64
    map: float


def waymo_mean_average_precision(
    pred_xy: Any,
    scores: Any,
    gt: WaymoGroundTruth,
    version: BucketVersion,
    steps: Sequence[StepThresholds] = WAYMO_STEP_THRESHOLDS,
    max_predictions: int | None = WAYMO_MAX_PREDICTIONS,
    bin_right_u_turn: bool = True,
) -> WaymoMapResult:
    """Joint mAP: each sample in its ground-truth bucket, predictions by score, first hit only counts.

    For each sample the ``max_predictions`` best-scored pairs, in score order, each add a (score, TP)
    sample to the sample's bucket, where TP is true only for the first pair that is a hit (both agents
    within the scaled thresholds); later hits count as false positives. Pairs whose ground truth is
    invalid at the step add nothing. ``scores`` are compared across samples, so they must be on one
    scale (probabilities). ``version`` picks the bucket classifier; there is no default on purpose.

    Args:
        pred_xy: (N, K, 2, S, 2) float, metres, prediction rate. scores: (N, K).
        gt: :class:`WaymoGroundTruth`. steps: measurement steps.
    """
    if not isinstance(version, BucketVersion):
        raise MetricInputError(f"version: expected a BucketVersion, got {version!r}")
    pred = _check_pred(pred_xy, gt)
    pred, sc = _sorted_predictions(pred, scores, max_predictions)
    buckets = joint_trajectory_type(classify_ground_truth(gt, version), bin_right_u_turn)
    ap = np.full((len(steps), NUM_TRAJECTORY_TYPES), np.nan)
    counts = np.zeros((len(steps), NUM_TRAJECTORY_TYPES), dtype=np.int64)
    map_per_step = np.zeros(len(steps))
    for j, cfg in enumerate(steps):
        tp = true_positives(pred, gt, cfg)  # (N, K'), NaN rows where undefined
        defined = ~np.isnan(tp)
        hit = np.nan_to_num(tp, nan=0.0) > 0
        first_hit = hit & (np.cumsum(hit, axis=1) == 1)
        values = []
        for b in range(NUM_TRAJECTORY_TYPES):
            in_b = (buckets == b)[:, None] & defined
            counts[j, b] = int(in_b.any(axis=1).sum())
            if counts[j, b] == 0:
                continue
            ap[j, b] = average_precision(sc[in_b], first_hit[in_b], counts[j, b])
            values.append(ap[j, b])
        map_per_step[j] = float(np.mean(values)) if values else 0.0
    return WaymoMapResult(
        version=version,
        bin_right_u_turn=bin_right_u_turn,
        steps=tuple(steps),
        buckets=buckets,
        ap=ap,
        num_trajectories=counts,
        map_per_step=map_per_step,
        map=float(np.mean(map_per_step)) if len(steps) else float("nan"),
    )

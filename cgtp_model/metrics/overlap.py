"""Overlap metrics: the paper's pair overlap rate (OR) and Waymo's official overlap against true boxes.

Both need A and B in **one common frame** (the world frame, or A's frame): the store keeps each agent
in its own frame, so move B (or both) first, for example with :func:`agent_to_world_xy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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
)
from cgtp_model.metrics.boxes import (
    MIN_STEP_FOR_HEADING_M,
    TOUCH_TOLERANCE_M,
    boxes_overlap,
    headings_from_motion,
    waymo_prediction_headings,
)


def agent_to_world_xy(xy_agent: Any, world_to_agent: Any) -> NDArrayF64:
    """Points from per-sample agent frames to the world frame (the project's fixed frame convention).

    ``p_agent = R(angle) @ (p_world - o)``, so ``p_world = R(-angle) @ p_agent + o``.

    Args:
        xy_agent: (N, ..., 2) float, metres, agent frame of each sample.
        world_to_agent: (N, 3) float: origin x, origin y (world, metres), angle (radians).

    Returns:
        (N, ..., 2) float64, metres, world frame.
    """
    pts = as_float(xy_agent, "xy_agent", last=(2,))
    tf = as_float(world_to_agent, "world_to_agent", ndim=2, last=(3,))
    if pts.ndim < 2 or pts.shape[0] != tf.shape[0]:
        raise MetricInputError(f"xy_agent: expected (N, ..., 2) with N = {tf.shape[0]}, got {pts.shape}")
    shape = (tf.shape[0],) + (1,) * (pts.ndim - 2)
    c = np.cos(tf[:, 2]).reshape(shape)
    s = np.sin(tf[:, 2]).reshape(shape)
    x, y = pts[..., 0], pts[..., 1]
    # R(-a) = [[c, s], [-s, c]]
    wx = c * x + s * y + tf[:, 0].reshape(shape)
    wy = -s * x + c * y + tf[:, 1].reshape(shape)
    return np.stack([wx, wy], axis=-1)


def agent_to_world_heading(heading_agent_rad: Any, world_to_agent: Any) -> NDArrayF64:
    """Headings (N, ...) radians from per-sample agent frames to the world frame: ``h_world = h_agent - angle``."""
    h = as_float(heading_agent_rad, "heading_agent_rad")
    tf = as_float(world_to_agent, "world_to_agent", ndim=2, last=(3,))
    if h.ndim < 1 or h.shape[0] != tf.shape[0]:
        raise MetricInputError(f"heading_agent_rad: expected (N, ...) with N = {tf.shape[0]}, got {h.shape}")
    out = h - tf[:, 2].reshape((tf.shape[0],) + (1,) * (h.ndim - 1))
    return np.asarray(np.arctan2(np.sin(out), np.cos(out)), dtype=np.float64)


@dataclass(frozen=True)
class OverlapResult:
    """Per-sample overlap flags of the highest-scored predicted pair, and their rate.

    Attributes:
        overlap: (N,) bool. top_index: (N,) int64, kappa of the highest-scored pair (first wins ties).
        first_overlap_step: (N,) int64, first step index with an overlap, -1 if none.
        overlap_rate: mean of ``overlap`` (NaN for N = 0).
    """

    overlap: NDArrayBool
    top_index: NDArrayI64
    first_overlap_step: NDArrayI64
    overlap_rate: float


def _top_pair(pred: NDArrayF64, scores: Any) -> tuple[NDArrayF64, NDArrayI64]:
    n, k = pred.shape[:2]
    s = as_float(scores, "scores", ndim=2)
    require_shape(s, "scores", (n, k))
    top = np.argmax(s, axis=1).astype(np.int64)
    return pred[np.arange(n), top], top


def _first_true(flags: NDArrayBool) -> NDArrayI64:
    return np.where(flags.any(axis=-1), np.argmax(flags, axis=-1), -1).astype(np.int64)


def pair_overlap_rate(
    pred_xy: Any,
    scores: Any,
    box_length_width: Any,
    start_xy: Any | None = None,
    initial_heading_rad: Any | None = None,
    pred_heading_rad: Any | None = None,
    min_step_m: float = MIN_STEP_FOR_HEADING_M,
    touch_tolerance_m: float = TOUCH_TOLERANCE_M,
) -> OverlapResult:
    """The paper's OR: does the highest-scored pair's A box overlap its B box at any future step?

    Boxes are centred on the predicted positions, sized by the agents' length and width, and oriented by
    the predicted motion (:func:`~cgtp_model.metrics.boxes.headings_from_motion`: displacement direction,
    held while an agent moves less than ``min_step_m`` per step). Overlap means strictly positive
    intersection area; boxes that only touch do not overlap.

    Args:
        pred_xy: (N, K, 2, T, 2) float, metres, A and B in one common frame.
        scores: (N, K) float; the pair with the highest score is tested.
        box_length_width: (N, 2, 2) float, metres: (length, width) of A and of B.
        start_xy: (N, 2, 2) current positions of A and B (common frame), used for the step-0 heading; or None.
        initial_heading_rad: (N, 2) current headings (common frame), used until an agent first moves; or None.
        pred_heading_rad: (N, K, 2, T) predicted headings, radians, common frame; when given they replace
            the motion-derived headings.
        min_step_m, touch_tolerance_m: metres.
    """
    pred = as_float(pred_xy, "pred_xy", ndim=5)
    if pred.shape[2] != 2 or pred.shape[4] != 2:
        raise MetricInputError(f"pred_xy: expected shape (N, K, 2, T, 2), got {pred.shape}")
    n, k, _, t, _ = pred.shape
    top_xy, top = _top_pair(pred, scores)  # (N, 2, T, 2)
    lw = as_float(box_length_width, "box_length_width", ndim=3)
    require_shape(lw, "box_length_width", (n, 2, 2))
    if pred_heading_rad is not None:
        heads_all = as_float(pred_heading_rad, "pred_heading_rad", ndim=4)
        require_shape(heads_all, "pred_heading_rad", (n, k, 2, t))
        heads = heads_all[np.arange(n), top]
    else:
        if start_xy is not None:
            require_shape(as_float(start_xy, "start_xy"), "start_xy", (n, 2, 2))
        if initial_heading_rad is not None:
            require_shape(as_float(initial_heading_rad, "initial_heading_rad"), "initial_heading_rad", (n, 2))
        heads = headings_from_motion(top_xy, start_xy, initial_heading_rad, min_step_m)  # (N, 2, T)
    flags = boxes_overlap(
        top_xy[:, 0],
        heads[:, 0],
        lw[:, 0, None, :],
        top_xy[:, 1],
        heads[:, 1],
        lw[:, 1, None, :],
        touch_tolerance_m,
    )  # (N, T)
    overlap = np.asarray(flags.any(axis=-1), dtype=bool)
    return OverlapResult(
        overlap=overlap,
        top_index=top,
        first_overlap_step=_first_true(flags),
        overlap_rate=nanmean_or_nan(overlap.astype(np.float64)),
    )


def waymo_true_box_overlap_rate(
    pred_xy: Any,
    scores: Any,
    box_length_width: Any,
    scene_boxes: Any,
    scene_valid: Any,
    self_index: Any,
    present_at_current: Any | None = None,
    last_step: int | None = None,
    touch_tolerance_m: float = TOUCH_TOLERANCE_M,
) -> OverlapResult:
    """Waymo's official overlap rate: the top-scored pair against the other agents' *true* boxes.

    Not the paper's OR. For the highest-scored predicted pair, each agent's predicted box (Waymo headings,
    :func:`~cgtp_model.metrics.boxes.waymo_prediction_headings`; its current length and width, i.e.
    ``use_current_box_dimensions``) is tested, at every prediction step up to ``last_step``, against the
    ground-truth box of every other scene object valid at that step and present at the current step. The
    object itself is skipped; the other agent of the pair is *not* skipped (its true box counts, as in the
    official code). Strictly positive intersection area, as the official ``ComputeIntersectionArea > 0``.

    Args:
        pred_xy: (N, K, 2, S, 2) float, metres, common frame, at the prediction rate (2 Hz for Waymo).
        scores: (N, K) float.
        box_length_width: (N, 2, 2) float, metres, A's and B's (length, width).
        scene_boxes: (N, M, S, 5) float, true boxes aligned with the prediction steps:
            x, y (metres, common frame), heading (radians), length, width (metres).
        scene_valid: (N, M, S) bool.
        self_index: (N, 2) int, index in M of A and of B (-1 when absent from ``scene_boxes``).
        present_at_current: (N, M) bool, objects valid at the current step; None: all.
        last_step: last prediction step tested (inclusive; 15 = 8 s at 2 Hz); None: the last one.
    """
    pred = as_float(pred_xy, "pred_xy", ndim=5)
    if pred.shape[2] != 2 or pred.shape[4] != 2:
        raise MetricInputError(f"pred_xy: expected shape (N, K, 2, S, 2), got {pred.shape}")
    n, _, _, s, _ = pred.shape
    top_xy, top = _top_pair(pred, scores)
    lw = as_float(box_length_width, "box_length_width", ndim=3)
    require_shape(lw, "box_length_width", (n, 2, 2))
    boxes = as_float(scene_boxes, "scene_boxes", ndim=4, last=(5,))
    m = boxes.shape[1]
    require_shape(boxes, "scene_boxes", (n, m, s, 5))
    valid = as_bool(scene_valid, "scene_valid", ndim=3)
    require_shape(valid, "scene_valid", (n, m, s))
    own = as_int(self_index, "self_index", ndim=2)
    require_shape(own, "self_index", (n, 2))
    if np.any(own >= m) or np.any(own < -1):
        raise MetricInputError(f"self_index: values must be in [-1, {m - 1}]")
    if present_at_current is not None:
        present = as_bool(present_at_current, "present_at_current", ndim=2)
        require_shape(present, "present_at_current", (n, m))
        valid = valid & present[:, :, None]
    stop = s - 1 if last_step is None else int(last_step)
    if not 0 <= stop < s:
        raise MetricInputError(f"last_step: must be in [0, {s - 1}], got {last_step}")

    heads = waymo_prediction_headings(top_xy)  # (N, 2, S), from the full trajectory
    steps = slice(0, stop + 1)
    flags = boxes_overlap(
        top_xy[:, :, None, steps],  # (N, 2, 1, S', 2)
        heads[:, :, None, steps],
        lw[:, :, None, None, :],
        boxes[:, None, :, steps, :2],  # (N, 1, M, S', 2)
        boxes[:, None, :, steps, 2],
        boxes[:, None, :, steps, 3:5],
        touch_tolerance_m,
    )  # (N, 2, M, S')
    not_self = np.arange(m)[None, None, :] != own[:, :, None]  # (N, 2, M)
    flags = flags & valid[:, None, :, steps] & not_self[..., None]
    per_step = flags.any(axis=(1, 2))  # (N, S')
    overlap = np.asarray(per_step.any(axis=-1), dtype=bool)
    return OverlapResult(
        overlap=overlap,
        top_index=top,
        first_overlap_step=_first_true(per_step),
        overlap_rate=nanmean_or_nan(overlap.astype(np.float64)),
    )

"""Oriented boxes: headings from motion, corners, and an exact, vectorised overlap test.

Headings are radians, counter-clockwise from the +x axis of whatever frame the positions are in (in an
agent frame of the store the agent starts with heading pi/2, along +y). A box is its centre (x, y),
heading, length (along the heading) and width, in metres.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from cgtp_model.metrics._arrays import MetricInputError, NDArrayBool, NDArrayF64, as_float

MIN_STEP_FOR_HEADING_M: Final = 0.05
"""Displacements shorter than this (metres per step; 0.5 m/s at 10 Hz) keep the previous heading."""
TOUCH_TOLERANCE_M: Final = 1e-9
"""Penetration depths at or below this (metres) count as touching, i.e. no overlap (absorbs rounding)."""


def headings_from_motion(
    xy: Any,
    start_xy: Any | None = None,
    initial_heading_rad: Any | None = None,
    min_step_m: float = MIN_STEP_FOR_HEADING_M,
) -> NDArrayF64:
    """Heading at every step from the displacement direction, holding it while the agent barely moves.

    The heading at step t is the direction of ``xy[t] - xy[t-1]``; at t = 0 the previous point is
    ``start_xy`` (the current position) when given. A displacement shorter than ``min_step_m`` keeps
    the previous heading. Before the first long-enough displacement the heading is
    ``initial_heading_rad`` when given, else the first later moving direction; an agent that never
    moves and has no initial heading gets 0.0.

    Args:
        xy: (..., T, 2) float, metres.
        start_xy: (..., 2) float, metres, the position just before step 0, or None.
        initial_heading_rad: (...) float, radians, or None.
        min_step_m: metres.

    Returns:
        (..., T) float64 headings, radians in (-pi, pi].
    """
    pts = as_float(xy, "xy", last=(2,))
    if pts.ndim < 2:
        raise MetricInputError(f"xy: expected shape (..., T, 2), got {pts.shape}")
    if start_xy is not None:
        start = np.broadcast_to(as_float(start_xy, "start_xy", last=(2,)), (*pts.shape[:-2], 2))
        prev = np.concatenate([start[..., None, :], pts[..., :-1, :]], axis=-2)
        disp = pts - prev
    else:
        disp = np.concatenate([np.zeros_like(pts[..., :1, :]), np.diff(pts, axis=-2)], axis=-2)
    t = pts.shape[-2]
    moving = np.hypot(disp[..., 0], disp[..., 1]) >= min_step_m
    raw = np.arctan2(disp[..., 1], disp[..., 0])
    steps = np.arange(t)
    last_moving = np.maximum.accumulate(np.where(moving, steps, -1), axis=-1)  # (..., T)
    held = np.take_along_axis(raw, np.clip(last_moving, 0, None), axis=-1)
    any_moving = moving.any(axis=-1)
    first_moving = np.argmax(moving, axis=-1)
    first_heading = np.where(any_moving, np.take_along_axis(raw, first_moving[..., None], axis=-1)[..., 0], 0.0)
    if initial_heading_rad is not None:
        fallback = np.broadcast_to(as_float(initial_heading_rad, "initial_heading_rad"), first_heading.shape)
    else:
        fallback = first_heading
    out = np.where(last_moving >= 0, held, fallback[..., None])
    return np.asarray(out, dtype=np.float64)


def waymo_prediction_headings(xy: Any) -> NDArrayF64:
    """Headings of a predicted trajectory as Waymo's overlap metric computes them.

    Step 0 uses the direction to step 1, the last step the direction from the previous one, and every
    other step the circular mean of the incoming and outgoing directions (``atan2`` of the summed sines
    and cosines, the current official code). No hold: a standing prediction gets ``atan2(0, 0) = 0``.

    Args: xy: (..., T, 2) float, metres, T >= 2. Returns: (..., T) float64, radians.
    """
    pts = as_float(xy, "xy", last=(2,))
    if pts.ndim < 2 or pts.shape[-2] < 2:
        raise MetricInputError(f"xy: expected shape (..., T, 2) with T >= 2, got {pts.shape}")
    d = np.diff(pts, axis=-2)
    ang = np.arctan2(d[..., 1], d[..., 0])  # (..., T-1)
    inner = np.arctan2(np.sin(ang[..., 1:]) + np.sin(ang[..., :-1]), np.cos(ang[..., 1:]) + np.cos(ang[..., :-1]))
    return np.concatenate([ang[..., :1], inner, ang[..., -1:]], axis=-1)


def box_corners(center_xy: Any, heading_rad: Any, length_m: Any, width_m: Any) -> NDArrayF64:
    """(..., 4, 2) box corners, counter-clockwise: front-left, rear-left, rear-right, front-right.

    Arguments broadcast: center_xy (..., 2) metres, heading_rad (...), length_m (...), width_m (...).
    """
    c = as_float(center_xy, "center_xy", last=(2,))
    h = as_float(heading_rad, "heading_rad")
    half_l = 0.5 * as_float(length_m, "length_m")
    half_w = 0.5 * as_float(width_m, "width_m")
    u = np.stack([np.cos(h), np.sin(h)], axis=-1)  # along the heading
    v = np.stack([-np.sin(h), np.cos(h)], axis=-1)  # to the left
    hl = half_l[..., None]
    hw = half_w[..., None]
    corners = [hl * u + hw * v, -hl * u + hw * v, -hl * u - hw * v, hl * u - hw * v]
    return np.stack(np.broadcast_arrays(*corners), axis=-2) + c[..., None, :]


def boxes_overlap(
    center_a: Any,
    heading_a: Any,
    length_width_a: Any,
    center_b: Any,
    heading_b: Any,
    length_width_b: Any,
    touch_tolerance_m: float = TOUCH_TOLERANCE_M,
) -> NDArrayBool:
    """Whether oriented boxes A and B intersect with strictly positive area (touching is not overlap).

    Separating-axis test on the four edge normals: two convex polygons have interiors that intersect
    (positive intersection area) exactly when, on every edge normal, their projections overlap by more
    than zero. "More than zero" is ``> touch_tolerance_m`` to absorb floating-point rounding of boxes
    that touch exactly. Vectorised; all arguments broadcast against each other.

    Args:
        center_a, center_b: (..., 2) metres. heading_a, heading_b: (...) radians.
        length_width_a, length_width_b: (..., 2) metres (length along the heading, width across).
        touch_tolerance_m: metres.

    Returns:
        (...) bool.
    """
    ca = as_float(center_a, "center_a", last=(2,))
    cb = as_float(center_b, "center_b", last=(2,))
    ha = as_float(heading_a, "heading_a")
    hb = as_float(heading_b, "heading_b")
    lwa = as_float(length_width_a, "length_width_a", last=(2,))
    lwb = as_float(length_width_b, "length_width_b", last=(2,))
    if np.any(lwa < 0) or np.any(lwb < 0):
        raise MetricInputError("length_width: box sizes must be non-negative")
    ua = np.stack([np.cos(ha), np.sin(ha)], axis=-1)
    va = np.stack([-np.sin(ha), np.cos(ha)], axis=-1)
    ub = np.stack([np.cos(hb), np.sin(hb)], axis=-1)
    vb = np.stack([-np.sin(hb), np.cos(hb)], axis=-1)
    d = cb - ca
    separated_or_touching = []
    for axis in (ua, va, ub, vb):
        reach_a = 0.5 * lwa[..., 0] * np.abs(np.sum(ua * axis, -1)) + 0.5 * lwa[..., 1] * np.abs(np.sum(va * axis, -1))
        reach_b = 0.5 * lwb[..., 0] * np.abs(np.sum(ub * axis, -1)) + 0.5 * lwb[..., 1] * np.abs(np.sum(vb * axis, -1))
        depth = reach_a + reach_b - np.abs(np.sum(d * axis, -1))
        separated_or_touching.append(depth <= touch_tolerance_m)
    return np.asarray(~np.logical_or.reduce(np.broadcast_arrays(*separated_or_touching)), dtype=bool)

"""From ground truth to what a sensor logs: box overlaps, visibility, tracking noise, the CSV.

The CSV is the Argoverse 1 sequence format: header ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME``,
rows sorted by timestamp then track id, A as ``AGENT``, B as ``AV`` (the ego vehicle, whose
sensors observe the others), background as ``OTHERS``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Final

import numpy as np

from cgtp_data.types import NDArrayBool, NDArrayF64

CSV_HEADER: Final = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n"
AV_TRACK_ID: Final = "00000000-0000-0000-0000-000000000000"
TRACK_ID_PREFIX: Final = "00000000-0000-0000-0000-0000000"
BASE_TIMESTAMP_S: Final = 315_970_000.0


def boxes_overlap(xy: NDArrayF64, heading: NDArrayF64, length: NDArrayF64, width: NDArrayF64) -> NDArrayBool:
    """Which pairs of boxes overlap at some step (separating-axis test).

    Args:
        xy: (N, T, 2) world metres. heading: (N, T) radians. length, width: (N,) metres.

    Returns:
        (N, N) bool, symmetric, False on the diagonal.
    """
    n = xy.shape[0]
    out = np.zeros((n, n), dtype=bool)
    iu, ju = np.triu_indices(n, 1)
    reach = 0.5 * np.hypot(length, width)
    dist = np.sqrt(((xy[iu] - xy[ju]) ** 2).sum(-1)).min(axis=1)
    keep = dist < reach[iu] + reach[ju]
    if not keep.any():
        return out
    iu, ju = iu[keep], ju[keep]
    d = xy[ju] - xy[iu]  # (P, T, 2)
    hi, hj = heading[iu], heading[ju]
    axes = [np.stack([np.cos(h), np.sin(h)], -1) for h in (hi, hj)]
    axes += [np.stack([-np.sin(h), np.cos(h)], -1) for h in (hi, hj)]
    ui, uj, vi, vj = axes[0], axes[1], axes[2], axes[3]
    li, wi = 0.5 * length[iu][:, None], 0.5 * width[iu][:, None]
    lj, wj = 0.5 * length[ju][:, None], 0.5 * width[ju][:, None]
    separated = np.zeros(d.shape[:2], dtype=bool)
    for ax in (ui, vi, uj, vj):
        proj_i = li * np.abs((ui * ax).sum(-1)) + wi * np.abs((vi * ax).sum(-1))
        proj_j = lj * np.abs((uj * ax).sum(-1)) + wj * np.abs((vj * ax).sum(-1))
        separated |= np.abs((d * ax).sum(-1)) >= proj_i + proj_j
    hit = (~separated).any(axis=1)
    out[iu[hit], ju[hit]] = True
    out[ju[hit], iu[hit]] = True
    return out


def _ar1_matrix(t: int, rho: float = 0.9) -> NDArrayF64:
    """(T, T) lower-triangular ``rho ** (k - j)``: applies an AR(1) filter along time as one product."""
    k = np.arange(t)
    return np.tril(rho ** np.maximum(k[:, None] - k[None, :], 0).astype(np.float64))


def observe(
    xy: NDArrayF64, rng: np.random.Generator, av: int, always: tuple[int, ...]
) -> tuple[NDArrayF64, NDArrayBool]:
    """Tracking noise and detections.

    Each track gets white noise plus a slowly drifting bias (AR(1)); the AV's own pose is precise.
    Others are seen within a range of the AV (so tracks enter and leave) and drop out now and then
    (a two-state Markov chain, short gaps). Tracks in ``always`` are seen at every step.

    Args:
        xy: (N, T, 2) ground truth, world metres.
        av: index of the ego vehicle. always: indices that must be complete.

    Returns:
        (N, T, 2) observed positions and (N, T) bool detections.
    """
    n, t, _ = xy.shape
    sigma = rng.uniform(0.02, 0.06, size=(n, 1, 1))
    bias_sigma = rng.uniform(0.01, 0.03, size=(n, 1, 1))
    sigma[av] = 0.008
    bias_sigma[av] = 0.004
    white = rng.normal(size=(n, t, 2)) * sigma
    drive = rng.normal(size=(n, t, 2)) * bias_sigma
    drive[:, 0] *= 2.0  # start near the stationary spread
    bias = np.matmul(_ar1_matrix(t), drive)  # (T, T) @ (N, T, 2): bias_k = 0.9 bias_{k-1} + drive_k
    noisy = xy + white + bias
    sensor_range = float(rng.uniform(55.0, 90.0))
    visible = np.sqrt(((xy - xy[av][None]) ** 2).sum(-1)) < sensor_range
    drop_start = rng.random((n, t)) < 0.015
    recover = rng.random((n, t)) < 0.45
    dropped = np.zeros(n, dtype=bool)
    detected = np.zeros((n, t), dtype=bool)
    for k in range(t):
        dropped = np.where(dropped, ~recover[:, k], drop_start[:, k])
        detected[:, k] = visible[:, k] & ~dropped
    for i in always:
        detected[i] = True
    return noisy, detected


def track_ids(n: int, rng: np.random.Generator, av: int) -> list[str]:
    """Argoverse-style ids: the AV all zeros, the others distinct random 5-digit numbers."""
    numbers = rng.choice(np.arange(10000, 100000), size=n, replace=False)
    ids = [f"{TRACK_ID_PREFIX}{int(x):05d}" for x in numbers]
    ids[av] = AV_TRACK_ID
    return ids


def timestamps(num_steps: int, rng: np.random.Generator) -> NDArrayF64:
    """(T,) seconds: 10 Hz with a few milliseconds of jitter, from an Argoverse-like epoch."""
    base = BASE_TIMESTAMP_S + float(rng.uniform(0.0, 2.0e6))
    return base + 0.1 * np.arange(num_steps) + rng.uniform(-0.002, 0.002, num_steps)


def csv_text(
    ts: NDArrayF64, ids: list[str], types: list[str], xy: NDArrayF64, detected: NDArrayBool, city: str
) -> str:
    """The CSV document. Rows sorted by timestamp, then track id; coordinates to 0.1 mm."""
    order = sorted(range(len(ids)), key=lambda i: ids[i])
    prefix = [f",{ids[i]},{types[i]}," for i in order]
    suffix = f",{city}\n"
    lines = [CSV_HEADER]
    xs = xy[order, :, 0].tolist()
    ys = xy[order, :, 1].tolist()
    det = detected[order].tolist()
    for k, t in enumerate(ts.tolist()):
        stamp = f"{t:.7f}"
        for j in range(len(order)):
            if det[j][k]:
                lines.append(f"{stamp}{prefix[j]}{xs[j][k]:.4f},{ys[j][k]:.4f}{suffix}")
    return "".join(lines)


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path.tmp`` and rename it over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
    os.replace(tmp, path)

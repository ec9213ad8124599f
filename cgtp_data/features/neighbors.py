"""The O surrounding agents of an agent (SPEC section 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgtp_data.scene import ObjectType, Scene
from cgtp_data.types import NDArrayBool, NDArrayF32, NDArrayF64, NDArrayI64


@dataclass(frozen=True, eq=False)
class SceneArrays:
    """All tracks of a scene stacked once, shared by both agents of the pair.

    Attributes:
        xy: (N, T_obs, 2) float64, world frame, metres (observed part only).
        valid: (N, T_obs) bool.
        type_code: (N,) float32 ``ObjectType.code``.
        non_vehicle: (N,) bool.
        num_observed: (N,) int64 observed points.
        last_xy: (N, 2) float64, each track's last observed position (zeros if none).
        track_ids: the N ids.
    """

    xy: NDArrayF64
    valid: NDArrayBool
    type_code: NDArrayF32
    non_vehicle: NDArrayBool
    num_observed: NDArrayI64
    last_xy: NDArrayF64
    track_ids: tuple[str, ...]

    @classmethod
    def of(cls, scene: Scene) -> SceneArrays:
        t_obs = scene.t_obs
        xy = np.stack([t.xy[:t_obs] for t in scene.tracks])
        valid = np.stack([t.valid[:t_obs] for t in scene.tracks])
        last_idx = t_obs - 1 - np.argmax(valid[:, ::-1], axis=1)
        return cls(
            xy=xy,
            valid=valid,
            type_code=np.array([t.object_type.code for t in scene.tracks], dtype=np.float32),
            non_vehicle=np.array([t.object_type is not ObjectType.VEHICLE for t in scene.tracks], dtype=bool),
            num_observed=valid.sum(axis=1),
            last_xy=xy[np.arange(len(xy)), last_idx],
            track_ids=tuple(t.track_id for t in scene.tracks),
        )


def select_surrounding(arrays: SceneArrays, ego: int, partner: int, num_others: int, min_points: int) -> list[int]:
    """Track indices of the ``num_others`` agents around ``ego``, partner first.

    The partner (the other agent of the pair) is always included. The rest are the nearest
    other tracks with at least ``min_points`` observed points, by distance at their last
    observed position (the current step for most), vehicles before other types, ties broken by
    track id. Fewer candidates than ``num_others``: a shorter list (the caller pads and masks).

    Returns:
        list of indices into ``scene.tracks``, length <= num_others, ``[partner, ...]``.
    """
    ego_xy = arrays.xy[ego, -1]
    eligible = arrays.num_observed >= min_points
    eligible[[ego, partner]] = False
    cand = np.flatnonzero(eligible)
    if cand.size == 0:
        return [partner]
    d = arrays.last_xy[cand] - ego_xy
    dist = np.sqrt((d * d).sum(axis=1))
    ids = np.array([arrays.track_ids[k] for k in cand])
    order = np.lexsort((ids, dist, arrays.non_vehicle[cand]))
    return [partner] + cand[order[: num_others - 1]].tolist()

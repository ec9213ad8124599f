"""The O surrounding agents of an agent (SPEC section 2)."""

from __future__ import annotations

import numpy as np

from cgtp_data.scene import ObjectType, Scene


def select_surrounding(scene: Scene, ego: int, partner: int, num_others: int, min_points: int) -> list[int]:
    """Track indices of the ``num_others`` agents around ``ego``, partner first.

    The partner (the other agent of the pair) is always included. The rest are the nearest
    other tracks with at least ``min_points`` observed points, by distance at their last
    observed position (the current step for most), vehicles before other types, ties broken by
    track id. Fewer candidates than ``num_others``: a shorter list (the caller pads and masks).

    Returns:
        list of indices into ``scene.tracks``, length <= num_others, ``[partner, ...]``.
    """
    t_obs = scene.t_obs
    ego_xy = scene.tracks[ego].xy[t_obs - 1]
    keys: list[tuple[int, float, str, int]] = []
    for k, track in enumerate(scene.tracks):
        if k in (ego, partner):
            continue
        obs_valid = track.valid[:t_obs]
        idx = np.flatnonzero(obs_valid)
        if idx.size < min_points:
            continue
        last = track.xy[idx[-1]]
        dist = float(np.hypot(last[0] - ego_xy[0], last[1] - ego_xy[1]))
        keys.append((0 if track.object_type is ObjectType.VEHICLE else 1, dist, track.track_id, k))
    keys.sort()
    return [partner] + [k for *_, k in keys[: num_others - 1]]

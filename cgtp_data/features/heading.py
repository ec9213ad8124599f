"""Heading of an agent at its current (last observed) step.

Order of sources, first that applies wins (SPEC section 2, with the dataset heading added):
1. the displacement from the most recent earlier valid step at least
   ``heading_min_displacement_m`` behind the current position (the last displacement for a
   moving agent, a longer window for a slow one);
2. the dataset's own heading at the current step (Argoverse 2, Waymo), for an agent that
   barely moved;
3. the direction of the nearest lane within the last search radius;
4. world +y (pi/2): nothing tells; the sample still gets made.
"""

from __future__ import annotations

import math
from enum import Enum, unique

import numpy as np

from cgtp_data.config import FeatureConfig
from cgtp_data.maps.lane_graph import LaneGraph
from cgtp_data.scene import Track


@unique
class HeadingSource(Enum):
    DISPLACEMENT = "displacement"
    DATASET = "dataset"
    LANE = "lane"
    DEFAULT = "default"


def estimate_heading(
    track: Track, t_cur: int, cfg: FeatureConfig, lane_graph: LaneGraph | None
) -> tuple[float, HeadingSource]:
    """Heading (radians, world frame, counter-clockwise from +x) at step ``t_cur``.

    ``track.valid[t_cur]`` must be True (checked by the caller).
    """
    cur = track.xy[t_cur]
    earlier = np.flatnonzero(track.valid[:t_cur])[::-1]
    if earlier.size:
        d = cur - track.xy[earlier]
        dist2 = (d * d).sum(axis=1)
        far = np.flatnonzero(dist2 >= cfg.heading_min_displacement_m**2)
        if far.size:
            dx, dy = d[far[0]]
            return math.atan2(dy, dx), HeadingSource.DISPLACEMENT
    if track.heading_rad is not None and np.isfinite(track.heading_rad[t_cur]):
        return float(track.heading_rad[t_cur]), HeadingSource.DATASET
    if lane_graph is not None:
        near = lane_graph.lanes_near(cur, cfg.lane_search_radii_m[-1])
        if near:
            return near[0].direction_rad, HeadingSource.LANE
    return math.pi / 2.0, HeadingSource.DEFAULT

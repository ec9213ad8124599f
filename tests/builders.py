"""Builders of tiny scenes and maps with known answers, for tests of every stage."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cgtp_data.maps.lane_graph import LaneGraph, LaneSegment
from cgtp_data.scene import DatasetName, ObjectType, Scene, Track


def polyline(start: tuple[float, float], end: tuple[float, float], n: int = 10) -> np.ndarray:
    """(n, 2) float64 points from start to end, evenly spaced."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(start, dtype=np.float64) * (1 - t) + np.asarray(end, dtype=np.float64) * t


def arc(center: tuple[float, float], radius: float, a0: float, a1: float, n: int = 10) -> np.ndarray:
    """(n, 2) points on a circular arc from angle a0 to a1 (radians)."""
    a = np.linspace(a0, a1, n)
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], axis=1)


def straight_road(length_m: float = 300.0, segment_m: float = 25.0, lanes: int = 1, width_m: float = 3.5) -> LaneGraph:
    """Lanes along +x from x=0, ``lanes`` side by side (lane k at y = k * width), chained by successors.

    Lane ids: ``1000 * (k + 1) + i`` for the i-th segment of lane k.
    """
    n_seg = int(round(length_m / segment_m))
    segs = []
    for k in range(lanes):
        y = k * width_m
        for i in range(n_seg):
            lid = 1000 * (k + 1) + i
            segs.append(
                LaneSegment(
                    lane_id=lid,
                    centerline=polyline((i * segment_m, y), ((i + 1) * segment_m, y)),
                    successors=(lid + 1,) if i + 1 < n_seg else (),
                    predecessors=(lid - 1,) if i > 0 else (),
                    left_neighbor=(lid + 1000) if k + 1 < lanes else None,
                    right_neighbor=(lid - 1000) if k > 0 else None,
                )
            )
    return LaneGraph(segs, "straight")


def fork_road() -> LaneGraph:
    """A 30 m lane along +x (id 1), forking at x=30 into a straight branch (2, 3) and a left branch (4, 5).

    The straight branch goes to x=150 (y=0); the left branch bends away to +y and continues.
    """
    segs = [
        LaneSegment(1, polyline((0.0, 0.0), (30.0, 0.0)), successors=(2, 4)),
        LaneSegment(2, polyline((30.0, 0.0), (90.0, 0.0)), successors=(3,), predecessors=(1,)),
        LaneSegment(3, polyline((90.0, 0.0), (150.0, 0.0)), predecessors=(2,)),
        LaneSegment(4, arc((30.0, 20.0), 20.0, -math.pi / 2, 0.0, 12), successors=(5,), predecessors=(1,)),
        LaneSegment(5, polyline((50.0, 20.0), (50.0, 120.0)), predecessors=(4,)),
    ]
    return LaneGraph(segs, "fork")


def dead_end_road(length_m: float = 40.0) -> LaneGraph:
    """A single lane along +x from 0 to ``length_m`` with no successor."""
    return LaneGraph([LaneSegment(7, polyline((0.0, 0.0), (length_m, 0.0)))], "dead-end")


def constant_velocity_track(
    track_id: str,
    start_xy: tuple[float, float],
    velocity_xy: tuple[float, float],
    num_steps: int = 50,
    dt: float = 0.1,
    valid: Sequence[bool] | None = None,
    object_type: ObjectType = ObjectType.VEHICLE,
) -> Track:
    """A track moving at constant velocity (world frame, m, m/s)."""
    t = np.arange(num_steps)[:, None] * dt
    xy = np.asarray(start_xy, dtype=np.float64) + t * np.asarray(velocity_xy, dtype=np.float64)
    mask = np.ones(num_steps, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    xy[~mask] = 0.0
    return Track(track_id=track_id, object_type=object_type, xy=xy, valid=mask)


def make_scene(
    tracks: Sequence[Track],
    graph: LaneGraph | None,
    agent_a: int = 0,
    agent_b: int = 1,
    t_obs: int = 20,
    has_future: bool = True,
    scene_id: str = "test-scene",
) -> Scene:
    """A synthetic-dataset scene over the tracks' time grid at 10 Hz."""
    n = tracks[0].xy.shape[0]
    return Scene(
        dataset=DatasetName.SYNTHETIC,
        split="train" if has_future else "test",
        scene_id=scene_id,
        city="TEST",
        source_file=f"{scene_id}.csv",
        timestamps_s=np.arange(n, dtype=np.float64) * 0.1,
        t_obs=t_obs,
        tracks=tuple(tracks),
        agent_a=agent_a,
        agent_b=agent_b,
        has_future=has_future,
        lane_graph=graph,
    )

"""Hand-built Waymo ``Scenario`` protos for known-answer tests (world frame, metres, 10 Hz)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cgtp_data.datasets.base import AdapterOptions, SceneSource
from cgtp_data.datasets.waymo import proto
from cgtp_data.datasets.waymo.adapter import scenario_to_scene
from cgtp_data.scene import Scene

NUM_STEPS = 91
CURRENT = 10
VEHICLE, PEDESTRIAN, CYCLIST = 1, 2, 3


def track_states(xy: np.ndarray, box: tuple[float, float] = (4.5, 2.0)) -> list[dict[str, float]]:
    """ObjectState fields for an (S, 2) path: heading from the displacement, velocity at 10 Hz."""
    d = np.diff(xy, axis=0, prepend=xy[:1] - (xy[1:2] - xy[:1]))
    out = []
    for (x, y), (dx, dy) in zip(xy.tolist(), d.tolist(), strict=True):
        out.append({"center_x": x, "center_y": y, "center_z": 0.0, "length": box[0], "width": box[1],
                    "height": 1.5, "heading": math.atan2(dy, dx), "velocity_x": dx * 10.0,
                    "velocity_y": dy * 10.0, "valid": True})
    return out


def piecewise_path(start: tuple[float, float], heading_rad: float, speeds: Sequence[float]) -> np.ndarray:
    """(len(speeds), 2) straight path: step k moves ``speeds[k] * 0.1`` m (step 0 is ``start``)."""
    direction = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    s = np.concatenate([[0.0], np.cumsum(np.asarray(speeds[1:], dtype=np.float64) * 0.1)])
    return np.asarray(start) + s[:, None] * direction


@dataclass
class LaneSpec:
    """One ``LaneCenter`` map feature."""

    lane_id: int
    points: Sequence[tuple[float, float]]
    entry: Sequence[int] = ()
    exit: Sequence[int] = ()
    lane_type: int = 2  # TYPE_SURFACE_STREET
    left: Sequence[int] = ()
    right: Sequence[int] = ()
    interpolating: bool = False


@dataclass
class ScenarioSpec:
    tracks: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # (id, object_type, (91, 2) xy)
    lanes: list[LaneSpec] = field(default_factory=list)
    objects_of_interest: Sequence[int] = ()
    tracks_to_predict: Sequence[int] = ()
    sdc: int = 0
    scenario_id: str = "handmade"


def build_scenario(spec: ScenarioSpec) -> Any:
    scenario = proto.Scenario(scenario_id=spec.scenario_id, current_time_index=CURRENT, sdc_track_index=spec.sdc)
    scenario.timestamps_seconds.extend((np.arange(NUM_STEPS) * 0.1).tolist())
    for track_id, object_type, xy in spec.tracks:
        track = scenario.tracks.add(id=track_id, object_type=object_type)
        box = (4.5, 2.0) if object_type == VEHICLE else (0.6, 0.6)
        for fields in track_states(xy, box):
            track.states.add(**fields)
    for lane in spec.lanes:
        feature = scenario.map_features.add(id=lane.lane_id)
        feature.lane.type = lane.lane_type
        feature.lane.interpolating = lane.interpolating
        for x, y in lane.points:
            feature.lane.polyline.add(x=x, y=y, z=0.0)
        feature.lane.entry_lanes.extend(lane.entry)
        feature.lane.exit_lanes.extend(lane.exit)
        for n in lane.left:
            feature.lane.left_neighbors.add(feature_id=n)
        for n in lane.right:
            feature.lane.right_neighbors.add(feature_id=n)
    scenario.objects_of_interest.extend(spec.objects_of_interest)
    for index in spec.tracks_to_predict:
        scenario.tracks_to_predict.add(track_index=index)
    return scenario


def load(spec: ScenarioSpec | bytes, split: str = "val", relation_oracle: bool = False, use_map: bool = True) -> Scene:
    """The adapter's scene of a hand-built scenario (or of its serialized bytes), read like a real record."""
    data = spec if isinstance(spec, bytes) else bytes(build_scenario(spec).SerializeToString())
    options = AdapterOptions(raw_dir=None, map_dir=None, use_map=use_map, split=split, t_obs=11, t_fut=80,  # type: ignore[arg-type]
                             relation_oracle=relation_oracle)
    source = SceneSource(path=None, relative="handmade.tfrecord")  # type: ignore[arg-type]
    return scenario_to_scene(proto.ScenarioLite.FromString(data), options, source, "handmade.tfrecord", data)

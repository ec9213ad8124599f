"""Small fakes for the store and pipeline tests: a toy adapter over tiny text files, with a toy map.

Each source is ``<raw_dir>/<scene_id>.scene`` holding one word and a seed, e.g. ``ok 17``. ``ok``
makes a valid three-lane highway scene (A in the middle lane, B on its right, a few neighbours with
dropped detections), ``ped`` the same with B a pedestrian; the other words raise the error an
adapter or the features would raise for that defect, so the pipeline's error handling is tested
without the real adapters.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from cgtp_data.config import FeatureConfig, PreprocessConfig, StoreConfig
from cgtp_data.datasets.base import AdapterOptions, DatasetAdapter, SceneSource
from cgtp_data.errors import FeatureError, MapFormatError, MissingMapError, RawDataError, SceneError
from cgtp_data.maps.lane_graph import LaneGraph, LaneSegment
from cgtp_data.scene import DatasetName, ObjectType, Scene, Track

LANE_WIDTH_M = 3.5
LANE_LENGTH_M = 60.0
NUM_LANE_PIECES = 12
SMALL_FEATURES = FeatureConfig(t_obs=6, t_fut=8, num_others=3, num_lanes=2, goals_per_lane=20)
"""Tiny shapes, so writer tests stay fast."""

FAILURES = {
    "raw": (RawDataError, "missing column X"),
    "scene": (SceneError, "no AV track"),
    "map": (MissingMapError, "no map for city XYZ"),
    "mapfmt": (MapFormatError, "truncated map XML"),
    "features": (FeatureError, "non-finite features"),
    "bug": (ZeroDivisionError, "an unexpected bug"),
}


def toy_lane_graph() -> LaneGraph:
    """Three parallel eastbound lanes, each cut into pieces linked by successors."""
    lanes = []
    for k in range(3):
        y = (k - 1) * LANE_WIDTH_M
        for i in range(NUM_LANE_PIECES):
            lane_id = 1000 * (k + 1) + i
            x0 = -100.0 + i * LANE_LENGTH_M
            xs = np.linspace(x0, x0 + LANE_LENGTH_M, 7)
            succ = (lane_id + 1,) if i + 1 < NUM_LANE_PIECES else ()
            pred = (lane_id - 1,) if i > 0 else ()
            lanes.append(LaneSegment(lane_id, np.stack([xs, np.full_like(xs, y)], axis=1), succ, pred))
    return LaneGraph(lanes, "toy")


def make_scene(scene_id: str, seed: int, source_file: str, t_obs: int, t_fut: int, split: str = "train",
               lane_graph: LaneGraph | None = None, type_b: ObjectType = ObjectType.VEHICLE) -> Scene:
    """A valid, deterministic scene from a seed (world frame, metres); B (track 1) is of ``type_b``."""
    rng = np.random.default_rng(seed)
    num_steps = t_obs + t_fut
    t = np.arange(num_steps) * 0.1
    tracks = []
    for k in range(2 + int(rng.integers(1, 6))):
        lane = 0 if k == 0 else (-1 if k == 1 else int(rng.integers(-1, 2)))
        speed = float(rng.uniform(5.0, 15.0))
        x0 = float(rng.uniform(-30.0, 30.0)) if k >= 2 else (0.0 if k == 0 else -6.0)
        xy = np.stack([x0 + speed * t, np.full_like(t, lane * LANE_WIDTH_M) + rng.normal(0, 0.05, num_steps)], 1)
        valid = np.ones(num_steps, dtype=bool)
        if k >= 2:
            valid[rng.random(num_steps) < 0.2] = False  # dropped detections
        xy[~valid] = 0.0
        kind = "AGENT" if k == 0 else ("AV" if k == 1 else "OTHERS")
        tracks.append(Track(f"t{k:02d}", type_b if k == 1 else ObjectType.VEHICLE, xy, valid, dataset_type=kind))
    return Scene(
        dataset=DatasetName.SYNTHETIC,
        split=split,
        scene_id=scene_id,
        city="TOY",
        source_file=source_file,
        timestamps_s=t,
        t_obs=t_obs,
        tracks=tuple(tracks),
        agent_a=0,
        agent_b=1,
        has_future=split != "test",
        lane_graph=lane_graph,
        interaction="cut-in" if seed % 2 else "yield",
        is_junction=bool(seed % 3 == 0),
    )


class FakeAdapter(DatasetAdapter):
    """Reads ``*.scene`` files (see the module docstring); the toy map is built once per instance."""

    dataset = DatasetName.SYNTHETIC

    def __init__(self, options: AdapterOptions) -> None:
        super().__init__(options)
        self._graph: LaneGraph | None = None
        self.maps_built = 0

    def list_sources(self) -> list[SceneSource]:
        root = self.options.raw_dir
        return [SceneSource(p.resolve(), p.relative_to(root).as_posix()) for p in sorted(root.glob("*.scene"))]

    def _map(self) -> LaneGraph:
        if self._graph is None:
            self._graph = toy_lane_graph()
            self.maps_built += 1
        return self._graph

    def load_scene(self, source: SceneSource) -> Scene:
        text = source.path.read_text().split()
        if not text:
            raise RawDataError(f"{source.relative}: empty file")
        word, seed = text[0], int(text[1]) if len(text) > 1 else 0
        if word in FAILURES:
            cls, message = FAILURES[word]
            raise cls(f"{source.relative}: {message}")
        if word == "slow":
            import time

            time.sleep(float(os.environ.get("CGTP_FAKE_SLEEP_S", "0.02")))
        graph = self._map() if self.options.use_map else None
        type_b = ObjectType.PEDESTRIAN if word == "ped" else ObjectType.VEHICLE
        return make_scene(source.path.stem, seed, source.relative, self.options.t_obs, self.options.t_fut,
                          self.options.split, graph, type_b)


def write_sources(raw_dir: Path, n: int, bad: dict[int, str] | None = None, word: str = "ok") -> list[Path]:
    """``n`` source files ``s00000.scene`` ..., seed = index; ``bad`` maps an index to a failure word."""
    raw_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        path = raw_dir / f"s{i:05d}.scene"
        path.write_text(f"{(bad or {}).get(i, word)} {i}\n")
        paths.append(path)
    return paths


def small_config(rows_per_shard: int = 16, rows_per_row_group: int = 8, **features: object) -> PreprocessConfig:
    """A synthetic-dataset config with the tiny shapes of :data:`SMALL_FEATURES`."""
    feats = dataclasses.replace(SMALL_FEATURES, **features)  # type: ignore[arg-type]
    return PreprocessConfig(dataset="synthetic", split="train", features=feats,
                            store=StoreConfig(rows_per_shard=rows_per_shard, rows_per_row_group=rows_per_row_group))


# ----------------------------------------------------------------------------- Argoverse 1 files
AV1_HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"
AV1_T0_S = 315969629.0


def av1_rows(seed: int, city: str = "PIT", num_steps: int = 50) -> list[list[str]]:
    """Rows of a valid Argoverse 1 sequence CSV on a straight road along +x near (1000, 2000)."""
    rng = np.random.default_rng(seed)
    rows = []
    tracks = [("00000000-0000-0000-0000-0000000000a0", "AGENT", 0.0, 10.0),
              ("00000000-0000-0000-0000-0000000000b0", "AV", 3.5, 9.0)]
    for k in range(int(rng.integers(1, 5))):
        tracks.append((f"00000000-0000-0000-0000-{k:012d}", "OTHERS", float(rng.choice([0.0, 3.5])),
                       float(rng.uniform(4, 14))))
    for k, (tid, kind, y, speed) in enumerate(tracks):
        x0 = 1000.0 - 5.0 * k
        for t in range(num_steps):
            if kind == "OTHERS" and rng.random() < 0.15:
                continue  # dropped detection
            x = x0 + speed * 0.1 * t + rng.normal(0, 0.02)
            rows.append([f"{AV1_T0_S + 0.1 * t:.6f}", tid, kind, f"{x:.4f}", f"{2000.0 + y:.4f}", city])
    return rows


def write_av1_csv(path: Path, rows: list[list[str]], header: str = AV1_HEADER) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([header, *(",".join(r) for r in rows)]) + "\n")
    return path


def write_av1_map(map_dir: Path, city: str = "PIT", city_id: str = "10314") -> Path:
    """A tiny Argoverse 1 vector map: two parallel lanes along +x (y = 2000, 2003.5), 10 linked pieces each."""
    map_dir.mkdir(parents=True, exist_ok=True)
    nodes, ways = [], []
    node_id = 0
    for lane in range(2):
        for piece in range(10):
            lane_id = 9000000 + lane * 100 + piece
            refs = []
            for j in range(5):
                nodes.append(f'<node id="{node_id}" x="{900.0 + piece * 40.0 + j * 10.0}" '
                             f'y="{2000.0 + 3.5 * lane}"/>')
                refs.append(f'<nd ref="{node_id}"/>')
                node_id += 1
            tags = ['<tag k="has_traffic_control" v="False"/>', '<tag k="turn_direction" v="NONE"/>',
                    '<tag k="is_intersection" v="False"/>', '<tag k="l_neighbor_id" v="None"/>',
                    '<tag k="r_neighbor_id" v="None"/>']
            if piece:
                tags.append(f'<tag k="predecessor" v="{lane_id - 1}"/>')
            if piece < 9:
                tags.append(f'<tag k="successor" v="{lane_id + 1}"/>')
            ways.append(f'<way lane_id="{lane_id}">' + "".join(refs + tags) + "</way>")
    path = map_dir / f"pruned_argoverse_{city}_{city_id}_vector_map.xml"
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<ArgoverseVectorMap>\n' + "\n".join(nodes + ways)
                    + "\n</ArgoverseVectorMap>\n")
    return path

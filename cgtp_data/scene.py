"""The common scene model every dataset adapter produces and the features consume.

World coordinates are the dataset's own map frame, in metres, float64 (city-scale coordinates
lose centimetres in float32). Time runs over a fixed grid of ``T = t_obs + t_fut`` steps; a
track absent at a step has ``valid[t] == False`` and its coordinates there are meaningless
(zeros by convention), never interpolated.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, unique
from typing import Final

import numpy as np

from cgtp_data.maps.lane_graph import LaneGraph
from cgtp_data.types import NDArrayBool, NDArrayF64

DEFAULT_VEHICLE_BOX_LENGTH_WIDTH_M: Final = (4.5, 2.0)
"""Box used when a dataset gives no size (Argoverse 1, Argoverse 2); flagged in the store."""

DEFAULT_BOX_BY_TYPE_M: Final = {
    "vehicle": (4.5, 2.0),
    "pedestrian": (0.6, 0.6),
    "cyclist": (1.8, 0.7),
    "other": (1.0, 1.0),
}


@unique
class DatasetName(Enum):
    """Datasets the project reads; the registry of adapters is keyed by this enum."""

    ARGOVERSE = "argoverse"
    ARGOVERSE2 = "argoverse2"
    WAYMO = "waymo"
    SYNTHETIC = "synthetic"


@unique
class ObjectType(Enum):
    """Closed set of agent types, shared by all datasets.

    ``code`` is the integer written into agent vectors (feature ``object_type``).
    """

    VEHICLE = "vehicle"
    PEDESTRIAN = "pedestrian"
    CYCLIST = "cyclist"
    OTHER = "other"

    @property
    def code(self) -> int:
        # By value: an Enum member hashes in Python, its str value in C (called for every track of a scene).
        return _OBJECT_TYPE_CODES_BY_VALUE[self._value_]

    @property
    def default_box_length_width_m(self) -> tuple[float, float]:
        return DEFAULT_BOX_BY_TYPE_M[self.value]


_OBJECT_TYPE_CODES: Final = {
    ObjectType.VEHICLE: 1,
    ObjectType.PEDESTRIAN: 2,
    ObjectType.CYCLIST: 3,
    ObjectType.OTHER: 4,
}
_OBJECT_TYPE_CODES_BY_VALUE: Final = {t.value: code for t, code in _OBJECT_TYPE_CODES.items()}


@dataclass(frozen=True, eq=False)
class Track:
    """One agent over the scene's time grid.

    Attributes:
        track_id: dataset track id, as a string.
        object_type: agent type.
        xy: (T, 2) float64, metres, world frame; zeros where ``valid`` is False.
        valid: (T,) bool, observation present at that step.
        heading_rad: optional (T,) float64, radians, world frame (counter-clockwise from +x).
        velocity_xy: optional (T, 2) float64, m/s, world frame.
        box_length_width_m: (length, width) in metres, or None when the dataset has none.
        dataset_type: the dataset's own type label (e.g. ``AGENT``, ``OTHERS``, ``TYPE_VEHICLE``).
    """

    track_id: str
    object_type: ObjectType
    xy: NDArrayF64
    valid: NDArrayBool
    heading_rad: NDArrayF64 | None = None
    velocity_xy: NDArrayF64 | None = None
    box_length_width_m: tuple[float, float] | None = None
    dataset_type: str = ""


@dataclass(frozen=True, eq=False)
class IntentionLabels:
    """The hidden-intention labels of a synthetic scene (``cgtp-synth --kind hidden-*``, docs/synthetic.md).

    Attributes:
        latent_decision: B's decision, True when B goes (cuts in, merges ahead, takes the zone first).
        decision_probability: P(B goes) as the scene's design states it, in (0, 1).
        joint_mode: the label of the scene's joint mode (``b-cuts-in``, ``b-keeps-lane``, ...).
        mode_endpoints_xy: (2, 2, 2) float64, world metres: axis 0 the mode (0 = B does not go,
            1 = B goes), axis 1 the agent (0 = A, 1 = B), the endpoint of each branch's future.
    """

    latent_decision: bool
    decision_probability: float
    joint_mode: str
    mode_endpoints_xy: NDArrayF64


@dataclass(frozen=True, eq=False)
class Scene:
    """One scene with its chosen interacting pair (A, B).

    Attributes:
        dataset: which dataset it came from.
        split: ``train``, ``val`` or ``test``.
        scene_id: dataset scene / sequence / scenario id.
        city: city or map id (selects the map).
        source_file: path of the raw file, relative to the raw dir.
        timestamps_s: (T,) float64, seconds.
        t_obs: number of observed steps; step ``t_obs - 1`` is the current step.
        tracks: all tracks of the scene.
        agent_a: index into ``tracks`` of A, the query / influencer agent.
        agent_b: index into ``tracks`` of B, predicted conditioned on A.
        has_future: labels present (False for a test split).
        lane_graph: the map, or None for a scene without one (virtual-lane fallback).
        interaction: synthetic interaction kind (``cut-in``...) or None.
        is_junction: synthetic junction flag or None.
        relation: Waymo relation label (``pass``, ``yield``, ``none``) or None.
        intention: hidden-intention labels of a synthetic scene with labels, else None.
    """

    dataset: DatasetName
    split: str
    scene_id: str
    city: str
    source_file: str
    timestamps_s: NDArrayF64
    t_obs: int
    tracks: tuple[Track, ...]
    agent_a: int
    agent_b: int
    has_future: bool
    lane_graph: LaneGraph | None = None
    interaction: str | None = None
    is_junction: bool | None = None
    relation: str | None = None
    extra: dict[str, str] = field(default_factory=dict)
    intention: IntentionLabels | None = None

    @property
    def num_steps(self) -> int:
        return int(self.timestamps_s.shape[0])

    @property
    def t_fut(self) -> int:
        return self.num_steps - self.t_obs

    @property
    def track_a(self) -> Track:
        return self.tracks[self.agent_a]

    @property
    def track_b(self) -> Track:
        return self.tracks[self.agent_b]

    @property
    def sample_id(self) -> str:
        """Unique, stable id of the pair sample: ``dataset/scene/trackA/trackB``."""
        return f"{self.dataset.value}/{self.scene_id}/{self.track_a.track_id}/{self.track_b.track_id}"


def empty_xy(num_steps: int) -> NDArrayF64:
    """(T, 2) float64 zeros: the placeholder for a track's absent steps."""
    return np.zeros((num_steps, 2), dtype=np.float64)

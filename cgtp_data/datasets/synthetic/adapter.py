"""Synthetic interactive scenes written by ``cgtp-synth``: Argoverse 1 files plus a sidecar table.

Layout (see :mod:`cgtp_data.datasets.synthetic.sidecar`)::

    <raw_dir>/data/<scene_id>.csv                            Argoverse 1 sequence CSVs (city SYN)
    <raw_dir>/map/pruned_argoverse_SYN_10001_vector_map.xml  the vector map (default map dir)
    <raw_dir>/synthetic_scenes.parquet                       interaction, junction flag, A/B boxes

CSV and XML are read exactly as Argoverse 1 (:class:`ArgoverseAdapter`). The sidecar is read once
per adapter instance and gives the scene's ``interaction``, ``is_junction`` and the box sizes of A
(the ``AGENT``, the lane keeper) and B (the ``AV``, the agent that cuts in / yields / merges), and
for the hidden-intention kinds the labels :class:`~cgtp_data.scene.IntentionLabels`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from cgtp_data.datasets.argoverse.adapter import ArgoverseAdapter
from cgtp_data.datasets.argoverse.csv_reader import read_sequence_csv
from cgtp_data.datasets.argoverse.map_xml import KNOWN_MAP_IDS
from cgtp_data.datasets.base import AdapterOptions, SceneSource
from cgtp_data.datasets.synthetic.sidecar import (
    DATA_DIR,
    HIDDEN_SIDECAR_FIELDS,
    MAP_DIR,
    SIDECAR_NAME,
    SIDECAR_SCHEMA,
    SYNTH_CITY,
)
from cgtp_data.errors import RawDataError, SceneError
from cgtp_data.scene import DatasetName, IntentionLabels, Scene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SidecarRow:
    """The sidecar facts of one synthetic scene (boxes: metres)."""

    interaction: str
    is_junction: bool
    near_miss: bool
    agent_box_length_width_m: tuple[float, float]
    av_box_length_width_m: tuple[float, float]
    seed: int
    intention: IntentionLabels | None = None


class SyntheticAdapter(ArgoverseAdapter):
    """``cgtp-synth`` output to scenes: Argoverse 1 reading plus the sidecar's labels and boxes."""

    dataset: ClassVar[DatasetName] = DatasetName.SYNTHETIC
    known_map_ids: ClassVar[Mapping[str, str]] = {**KNOWN_MAP_IDS, SYNTH_CITY: "10001"}

    def __init__(self, options: AdapterOptions) -> None:
        super().__init__(options)
        self._sidecar: dict[str, SidecarRow] | None = None

    @property
    def data_dir(self) -> Path:
        """``<raw_dir>/data``."""
        return self.options.raw_dir / DATA_DIR

    @property
    def map_dir(self) -> Path:
        """``--map-dir``, else ``<raw_dir>/map``."""
        return self.options.map_dir if self.options.map_dir is not None else self.options.raw_dir / MAP_DIR

    @property
    def sidecar_path(self) -> Path:
        return self.options.raw_dir / SIDECAR_NAME

    def load_scene(self, source: SceneSource) -> Scene:
        """Read one synthetic scene; its sidecar row gives interaction, junction flag and A/B boxes.

        Raises:
            RawDataError: bad CSV, or a missing / malformed sidecar table.
            SceneError: the scene has no sidecar row, or the reasons of :class:`ArgoverseAdapter`.
            MissingMapError, MapFormatError: as for Argoverse 1.
        """
        seq = read_sequence_csv(source.path)
        scene_id = source.path.stem
        row = self.sidecar().get(scene_id)
        if row is None:
            raise SceneError(
                f"{source.path}: scene {scene_id!r} has no row in {self.sidecar_path}; the sidecar and the"
                " CSVs come from different cgtp-synth runs?"
            )
        scene = self._scene_from_sequence(
            seq,
            source,
            boxes={seq.agent_index: row.agent_box_length_width_m, seq.av_index: row.av_box_length_width_m},
            interaction=row.interaction,
            is_junction=row.is_junction,
            extra={"near_miss": str(row.near_miss).lower(), "seed": str(row.seed)},
        )
        # the hidden-intention labels are labels: a test split (no future) does not get them
        if row.intention is not None and scene.has_future:
            scene = replace(scene, intention=row.intention)
        return scene

    def sidecar(self) -> dict[str, SidecarRow]:
        """scene id -> sidecar row, read on first use and kept."""
        if self._sidecar is None:
            self._sidecar = read_sidecar(self.sidecar_path)
        return self._sidecar


def read_sidecar(path: Path) -> dict[str, SidecarRow]:
    """Read ``synthetic_scenes.parquet`` (schema :data:`SIDECAR_SCHEMA`).

    The hidden-intention columns (:data:`HIDDEN_SIDECAR_FIELDS`) are optional and nullable: a scene
    has labels when ``latent_decision`` is set, and then needs its probability, joint mode and mode
    endpoints too.

    Raises:
        RawDataError: missing or unreadable file, missing columns, nulls, duplicate scene ids,
            non-positive or non-finite box sizes, incomplete or out-of-range hidden-intention labels.
            The message names the file.
    """
    try:
        table = pq.read_table(path)
    except FileNotFoundError as exc:
        raise RawDataError(f"{path}: synthetic sidecar table not found (cgtp-synth writes it next to data/)") from exc
    except (OSError, pa.ArrowException) as exc:
        raise RawDataError(f"{path}: cannot read the synthetic sidecar table: {exc}") from exc
    required = [name for name in SIDECAR_SCHEMA.names if name not in HIDDEN_SIDECAR_FIELDS]
    missing = [name for name in required if name not in table.column_names]
    if missing:
        raise RawDataError(f"{path}: sidecar table lacks column(s) {missing}; expected {SIDECAR_SCHEMA.names}")
    for name in HIDDEN_SIDECAR_FIELDS:  # an older sidecar: no hidden-intention scenes
        if name not in table.column_names:
            table = table.append_column(SIDECAR_SCHEMA.field(name), pa.nulls(table.num_rows,
                                                                             SIDECAR_SCHEMA.field(name).type))
    table = table.select(SIDECAR_SCHEMA.names)
    for name in required:
        if table.column(name).null_count:
            raise RawDataError(f"{path}: sidecar column {name!r} has null values")
    try:
        table = table.cast(SIDECAR_SCHEMA)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
        raise RawDataError(f"{path}: sidecar table does not match its schema: {exc}") from exc
    cols = table.to_pydict()
    out: dict[str, SidecarRow] = {}
    for k, scene_id in enumerate(cols["scene_id"]):
        if scene_id in out:
            raise RawDataError(f"{path}: scene id {scene_id!r} appears more than once")
        boxes = (
            (cols["agent_length_m"][k], cols["agent_width_m"][k]),
            (cols["av_length_m"][k], cols["av_width_m"][k]),
        )
        if not all(math.isfinite(v) and v > 0 for box in boxes for v in box):
            raise RawDataError(f"{path}: scene {scene_id!r} has a non-positive or non-finite box size {boxes}")
        out[scene_id] = SidecarRow(
            interaction=cols["interaction"][k],
            is_junction=bool(cols["is_junction"][k]),
            near_miss=bool(cols["near_miss"][k]),
            agent_box_length_width_m=boxes[0],
            av_box_length_width_m=boxes[1],
            seed=int(cols["seed"][k]),
            intention=_intention(path, scene_id, cols, k),
        )
    log.info("%s: %d scenes", path, len(out))
    return out


def _intention(path: Path, scene_id: str, cols: dict[str, list[object]], k: int) -> IntentionLabels | None:
    """The hidden-intention labels of sidecar row ``k``, None for a scene of a classic kind."""
    decision = cols["latent_decision"][k]
    if decision is None:
        return None
    probability, mode, ends = cols["decision_probability"][k], cols["joint_mode"][k], cols["mode_endpoints_xy"][k]
    if probability is None or mode is None or ends is None:
        raise RawDataError(f"{path}: scene {scene_id!r} has a latent decision but no decision_probability, "
                           "joint_mode or mode_endpoints_xy")
    p = float(probability)  # type: ignore[arg-type]
    if not 0.0 < p < 1.0:
        raise RawDataError(f"{path}: scene {scene_id!r} has decision_probability {p}, outside (0, 1)")
    xy = np.asarray(ends, dtype=np.float64)
    if xy.shape != (2, 2, 2) or not np.isfinite(xy).all():
        raise RawDataError(f"{path}: scene {scene_id!r} has mode_endpoints_xy of shape {xy.shape} or non-finite "
                           "values; expected (2 modes, 2 agents, 2) finite metres")
    xy.flags.writeable = False
    return IntentionLabels(latent_decision=bool(decision), decision_probability=p, joint_mode=str(mode),
                           mode_endpoints_xy=xy)

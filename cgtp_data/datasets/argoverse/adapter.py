"""Argoverse 1 Motion Forecasting: one sequence CSV (+ the city's vector map) to one ``Scene``.

Layout (the public release)::

    <raw_dir>/**/<sequence_id>.csv                     e.g. train/data/1.csv (point --raw-dir at one split)
    <map_dir>/pruned_argoverse_<CITY>_<ID>_vector_map.xml    PIT_10314, MIA_10316

The pair is A = the ``AGENT`` track, B = the ``AV`` track. Argoverse 1 has no object types beyond
these roles, so every track is a vehicle (``dataset_type`` keeps ``AGENT``/``AV``/``OTHERS``), and no
box sizes (``None``: the features use the flagged default box). Time windows (see
:func:`fit_time_window`): train/val files must have exactly ``t_obs + t_fut`` timestamps; a test
file has ``t_obs`` (up to ``t_obs + t_fut``) and is padded to the full grid with invalid steps.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import ClassVar

import numpy as np

from cgtp_data.datasets.argoverse.csv_reader import (
    TYPE_AGENT,
    TYPE_AV,
    Av1Sequence,
    read_sequence_csv,
)
from cgtp_data.datasets.argoverse.map_xml import KNOWN_MAP_IDS, find_city_map, load_vector_map
from cgtp_data.datasets.base import AdapterOptions, DatasetAdapter, SceneSource
from cgtp_data.errors import CgtpError, ConfigError, RawDataError, SceneError
from cgtp_data.maps.lane_graph import LaneGraph
from cgtp_data.scene import DatasetName, ObjectType, Scene, Track
from cgtp_data.types import NDArrayBool, NDArrayF64

log = logging.getLogger(__name__)

TEST_SPLIT = "test"


def _csv_files(top: str, rel_top: str) -> list[tuple[str, bool]]:
    """(path relative to the raw root, is a symlink) of every entry named ``*.csv`` under ``top``, recursively.

    What ``Path.rglob("*.csv")`` lists (any entry whose name matches, folders entered unless they are symlinks),
    from ``os.scandir`` on strings: a tenth of the CPU and none of the per-file ``Path`` objects (205,942 files:
    12.9 CPU-s and 192 MiB with ``rglob`` and ``relative_to``). ``rel_top`` is ``top`` relative to the root
    (``"."`` for the root itself).
    """
    out: list[tuple[str, bool]] = []
    pending = [(top, "" if rel_top == "." else rel_top + "/")]
    while pending:
        folder, prefix = pending.pop()
        with os.scandir(folder) as entries:
            for entry in entries:
                name = entry.name
                try:
                    is_link = entry.is_symlink()
                    if not is_link and entry.is_dir():
                        pending.append((entry.path, prefix + name + "/"))
                except OSError:
                    is_link = False
                if name.endswith(".csv"):
                    out.append((prefix + name, is_link))
    return out


class ArgoverseAdapter(DatasetAdapter):
    """Argoverse 1 sequence CSVs to scenes; the map of each city is parsed once per instance."""

    dataset: ClassVar[DatasetName] = DatasetName.ARGOVERSE
    known_map_ids: ClassVar[Mapping[str, str]] = KNOWN_MAP_IDS

    def __init__(self, options: AdapterOptions) -> None:
        super().__init__(options)
        self._maps: dict[str, LaneGraph] = {}
        self._map_errors: dict[str, CgtpError] = {}
        self._map_warnings: dict[str, int] = {}

    # ----------------------------------------------------------------------------- layout
    @property
    def data_dir(self) -> Path:
        """Folder searched (recursively) for sequence CSVs."""
        return self.options.raw_dir

    @property
    def map_dir(self) -> Path:
        """Folder holding the vector maps: ``--map-dir``, else ``raw_dir`` itself."""
        return self.options.map_dir if self.options.map_dir is not None else self.options.raw_dir

    def list_sources(self) -> list[SceneSource]:
        """Every ``*.csv`` under :attr:`data_dir` (recursive), sorted by path relative to ``raw_dir``.

        Raises:
            RawDataError: the folder does not exist.
            ConfigError: two CSVs share a sequence id (several splits under one ``--raw-dir``).
        """
        root = self.options.raw_dir
        data_dir = self.data_dir
        if not data_dir.is_dir():
            raise RawDataError(f"{data_dir}: no such folder of Argoverse 1 sequence CSVs (check --raw-dir)")
        found = sorted(_csv_files(str(data_dir), data_dir.relative_to(root).as_posix()))
        seen: dict[str, str] = {}
        for rel, _ in found:
            stem = os.path.splitext(rel.rsplit("/", 1)[-1])[0]
            if stem in seen:
                raise ConfigError(
                    f"{root / rel} and {root / seen[stem]} have the same sequence id {stem!r}:"
                    " point --raw-dir at one split (e.g. train/) so that scene ids are unique"
                )
            seen[stem] = rel
        if not found:
            log.warning("no *.csv files under %s", data_dir)
        # Symlinked folders are not entered, so below the resolved root only a file itself can be a link.
        real_root = root.resolve()
        return [SceneSource(path=(root / rel).resolve() if link else real_root / rel, relative=rel)
                for rel, link in found]

    # ----------------------------------------------------------------------------- scenes
    def load_scene(self, source: SceneSource) -> Scene:
        """Read one sequence CSV into a scene with A = AGENT and B = AV.

        Raises:
            RawDataError: malformed CSV (see :func:`read_sequence_csv`) or more timestamps than the window.
            SceneError: no AGENT/AV, too few timestamps, A or B with too short a history.
            MissingMapError, MapFormatError: ``use_map`` and the city's map is absent or bad.
        """
        seq = read_sequence_csv(source.path)
        return self._scene_from_sequence(seq, source)

    def _scene_from_sequence(
        self,
        seq: Av1Sequence,
        source: SceneSource,
        boxes: Mapping[int, tuple[float, float]] | None = None,
        interaction: str | None = None,
        is_junction: bool | None = None,
        extra: dict[str, str] | None = None,
    ) -> Scene:
        """Build the scene; ``boxes`` maps track index to (length, width) metres, others get None."""
        opts = self.options
        timestamps, xy, valid = fit_time_window(seq, opts.t_obs, opts.t_fut, opts.split)
        check_pair_history(seq, valid, opts.t_obs, opts.min_history_points)
        boxes = boxes or {}
        tracks = tuple(
            Track(
                track_id=track_id,
                object_type=ObjectType.VEHICLE,
                xy=xy[i],
                valid=valid[i],
                box_length_width_m=boxes.get(i),
                dataset_type=seq.object_types[i],
            )
            for i, track_id in enumerate(seq.track_ids)
        )
        lane_graph = self.city_map(seq.city) if opts.use_map else None
        return Scene(
            dataset=self.dataset,
            split=opts.split,
            scene_id=source.path.stem,
            city=seq.city,
            source_file=source.relative,
            timestamps_s=timestamps,
            t_obs=opts.t_obs,
            tracks=tracks,
            agent_a=seq.agent_index,
            agent_b=seq.av_index,
            has_future=opts.split != TEST_SPLIT,
            lane_graph=lane_graph,
            interaction=interaction,
            is_junction=is_junction,
            extra=extra or {},
        )

    # ----------------------------------------------------------------------------- maps
    def map_warnings(self) -> dict[str, int]:
        """Degenerate lanes skipped per city map file read so far (see :func:`read_vector_map`)."""
        return dict(self._map_warnings)

    def city_map(self, city: str) -> LaneGraph:
        """The lane graph of ``city``, parsed on first use and kept (a failure is kept too); parsed maps are
        also cached on disk across workers and runs (:func:`load_vector_map`).

        Raises:
            MissingMapError: no ``pruned_argoverse_<CITY>_*_vector_map.xml`` in :attr:`map_dir`.
            MapFormatError: the file is corrupt, truncated or hostile.
        """
        graph = self._maps.get(city)
        if graph is not None:
            return graph
        error = self._map_errors.get(city)
        if error is not None:  # do not re-parse a broken map for every scene of the city
            raise type(error)(str(error))
        try:
            path = find_city_map(self.map_dir, city, self.known_map_ids)
            parsed = load_vector_map(path)
        except CgtpError as exc:
            self._map_errors[city] = exc
            raise
        if parsed.notes:
            self._map_warnings[str(path)] = len(parsed.notes)
        self._maps[city] = parsed.graph
        return parsed.graph


def fit_time_window(seq: Av1Sequence, t_obs: int, t_fut: int, split: str) -> tuple[NDArrayF64, NDArrayF64, NDArrayBool]:
    """Put a sequence on the scene grid of ``t_obs + t_fut`` steps.

    Decision (documented in ``docs/argoverse.md``):
    * more than ``t_obs + t_fut`` timestamps: ``RawDataError`` (not an Argoverse 1 sequence of this config);
    * fewer than ``t_obs``: ``SceneError`` (no full history);
    * train/val with fewer than ``t_obs + t_fut``: ``SceneError`` (missing future: no labels; a
      truncated file is not silently turned into a sample with a partial label);
    * test with ``t_obs`` to ``t_obs + t_fut``: padded with invalid steps; the timestamps of the padded
      steps continue at the median observed step (they carry no observation).

    Returns:
        timestamps_s (T,) float64 seconds, xy (N, T, 2) float64 metres world frame, valid (N, T) bool,
        with ``T = t_obs + t_fut``; read-only.
    """
    num_steps = t_obs + t_fut
    have = seq.num_steps
    if have > num_steps:
        raise RawDataError(
            f"{seq.path}: {have} distinct timestamps, more than the {num_steps} of the window"
            f" ({t_obs} observed + {t_fut} future); not an Argoverse 1 sequence of this config"
        )
    if have < t_obs:
        raise SceneError(f"{seq.path}: {have} distinct timestamps, fewer than the {t_obs} observed steps needed")
    if have == num_steps:
        return seq.timestamps_s, seq.xy, seq.valid
    if split != TEST_SPLIT:
        raise SceneError(
            f"{seq.path}: {have} distinct timestamps, expected {num_steps} ({t_obs} observed + {t_fut} future)"
            f" on split {split!r}: the future is missing, so there are no labels; use --split test for"
            " observed-only files"
        )
    step_s = float(np.median(np.diff(seq.timestamps_s[:t_obs])))
    extra = seq.timestamps_s[-1] + step_s * np.arange(1, num_steps - have + 1)
    timestamps = np.concatenate([seq.timestamps_s, extra])
    xy = np.zeros((seq.num_tracks, num_steps, 2), dtype=np.float64)
    xy[:, :have] = seq.xy
    valid = np.zeros((seq.num_tracks, num_steps), dtype=bool)
    valid[:, :have] = seq.valid
    for array in (timestamps, xy, valid):
        array.flags.writeable = False
    return timestamps, xy, valid


def check_pair_history(seq: Av1Sequence, valid: NDArrayBool, t_obs: int, min_points: int) -> None:
    """A and B must be observed at the current step ``t_obs - 1`` and at ``min_points`` observed steps.

    Raises:
        SceneError: naming the file, the role and the track.
    """
    for role, kind, index in (("A", TYPE_AGENT, seq.agent_index), ("B", TYPE_AV, seq.av_index)):
        observed = valid[index, :t_obs]
        count = int(observed.sum())
        track_id = seq.track_ids[index]
        if not observed[t_obs - 1]:
            raise SceneError(
                f"{seq.path}: {role} ({kind} track {track_id}) is not observed at the current step {t_obs - 1}"
                f" ({count} of {t_obs} observed points)"
            )
        if count < min_points:
            raise SceneError(
                f"{seq.path}: {role} ({kind} track {track_id}) has {count} observed point(s),"
                f" fewer than the {min_points} needed (min_history_points)"
            )

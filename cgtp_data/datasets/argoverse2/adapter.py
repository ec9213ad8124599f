"""Argoverse 2 Motion Forecasting: one scenario folder to one ``Scene``.

Layout (the public one)::

    <raw_dir>/**/<scenario_id>/scenario_<scenario_id>.parquet    tracks, one row per (track, timestep)
    <raw_dir>/**/<scenario_id>/log_map_archive_<scenario_id>.json the scenario's own map

The pair is A = the focal track (``focal_track_id``), B = the ego vehicle (track ``AV``). Tracks are
laid on a grid of ``t_obs + t_fut`` steps at 10 Hz (110 for the default 50 + 60); ``timestep`` is
the grid index. A test-split scenario has only the observed steps: its tracks are still padded to
the full grid, with the future steps invalid, and the scene has ``has_future=False`` and
``split="test"``. Argoverse 2 gives no box sizes (``box_length_width_m`` is None; the features use
flagged defaults); heading and velocity are kept, world frame.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from cgtp_data.datasets.argoverse2.map_json import read_map_json
from cgtp_data.datasets.base import DatasetAdapter, SceneSource
from cgtp_data.errors import MissingMapError, RawDataError, SceneError
from cgtp_data.maps.lane_graph import LaneGraph
from cgtp_data.scene import DatasetName, ObjectType, Scene, Track
from cgtp_data.store.arrow_buffers import numpy_view
from cgtp_data.types import NDArrayF64

logger = logging.getLogger(__name__)

AV_TRACK_ID: Final = "AV"
STEP_S: Final = 0.1
"""Argoverse 2 is sampled at 10 Hz."""

SCENARIO_PREFIX: Final = "scenario_"
MAP_PREFIX: Final = "log_map_archive_"

OBJECT_TYPES: Final = {
    "vehicle": ObjectType.VEHICLE,
    "bus": ObjectType.VEHICLE,
    "pedestrian": ObjectType.PEDESTRIAN,
    "cyclist": ObjectType.CYCLIST,
    "motorcyclist": ObjectType.CYCLIST,
}
"""Argoverse 2 ``object_type`` to ours; anything else (static, background, construction,
riderless_bicycle, unknown) is OTHER. The raw string stays in ``Track.dataset_type``."""

COLUMNS: Final = (
    "track_id",
    "object_type",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "scenario_id",
    "focal_track_id",
    "city",
    "start_timestamp",
)
"""Columns read; both public layouts (16 columns, and 18 with ``map_id`` and ``slice_id``) have them."""

_STRING_COLUMNS: Final = ["track_id", "object_type", "scenario_id", "focal_track_id", "city"]
_SCENARIO_STRING_COLUMNS: Final = ("scenario_id", "focal_track_id", "city")
"""One value per scenario: taken from the Parquet statistics when they show it (``_read_columns``)."""


class Argoverse2Adapter(DatasetAdapter):
    """Argoverse 2 scenario folders to scenes. ``options.map_dir`` is not used: maps sit next to the data."""

    dataset = DatasetName.ARGOVERSE2

    def list_sources(self) -> list[SceneSource]:
        """One source per ``scenario_*.parquet`` under ``raw_dir`` (recursive), sorted by relative path.

        Folders that hold a map archive but no scenario file (such as the devkit's dummy map) are
        skipped and logged.

        Raises:
            RawDataError: ``raw_dir`` is not a directory.
        """
        raw_dir = self.options.raw_dir
        if not raw_dir.is_dir():
            raise RawDataError(f"{raw_dir}: Argoverse 2 raw dir not found (expected scenario folders)")
        sources = []
        for folder, dirs, files in os.walk(raw_dir):
            dirs.sort()
            parquets = sorted(f for f in files if f.startswith(SCENARIO_PREFIX) and f.endswith(".parquet"))
            if not parquets:
                if any(f.startswith(MAP_PREFIX) and f.endswith(".json") for f in files):
                    logger.info("%s: map archive without a scenario parquet, skipped", folder)
                continue
            for name in parquets:
                path = Path(folder) / name
                sources.append(SceneSource(path=path, relative=path.relative_to(raw_dir).as_posix()))
        sources.sort(key=lambda s: s.relative)
        logger.debug("%s: %d Argoverse 2 scenarios", raw_dir, len(sources))
        return sources

    def load_scene(self, source: SceneSource) -> Scene:
        """Read one scenario parquet (and its map) into a ``Scene`` with A = focal, B = AV.

        Raises:
            RawDataError: unreadable file, missing columns, bad timesteps, duplicate rows, NaN positions.
            SceneError: no focal or AV track, or either not observed at the current step.
            MissingMapError / MapFormatError: the map archive is absent or malformed.
        """
        t_obs, t_fut = self.options.t_obs, self.options.t_fut
        num_steps = t_obs + t_fut
        name = source.relative
        table, constants = _read_table(source.path, name)

        scenario_id, focal_id, city = (
            constants[c] if c in constants else _constant_string(table, c, name)
            for c in ("scenario_id", "focal_track_id", "city")
        )
        start_ns = table.column("start_timestamp")[0].as_py()

        timestep = numpy_view(table.column("timestep"))
        if timestep.size and int(timestep.min()) < 0:
            raise RawDataError(f"{name}: negative timestep {int(timestep.min())} in column 'timestep'")
        has_future_rows = bool(timestep.size) and int(timestep.max()) >= t_obs
        has_future = has_future_rows and self.options.split != "test"
        # Rows past the grid are dropped (a config with shorter windows), and so are future rows
        # of a scene without labels.
        keep_below = num_steps if has_future else t_obs
        in_grid = timestep < keep_below
        all_in_grid = bool(in_grid.all())

        track_codes, track_names = _dictionary(table.column("track_id"))
        type_codes, type_names = _dictionary(table.column("object_type"))
        px = numpy_view(table.column("position_x"))
        py = numpy_view(table.column("position_y"))
        heading = numpy_view(table.column("heading"))
        vx = numpy_view(table.column("velocity_x"))
        vy = numpy_view(table.column("velocity_y"))
        if not all_in_grid:
            track_codes, type_codes, timestep = track_codes[in_grid], type_codes[in_grid], timestep[in_grid]
            px, py, heading, vx, vy = px[in_grid], py[in_grid], heading[in_grid], vx[in_grid], vy[in_grid]

        finite = np.isfinite(px) & np.isfinite(py)
        if not finite.all():
            row = int(np.argmin(finite))
            raise RawDataError(
                f"{name}: NaN/inf position of track {track_names[track_codes[row]]} at timestep"
                f" {int(timestep[row])} (columns position_x/position_y)"
            )

        num_tracks = len(track_names)
        # One flat (track, step) index for all the scatters: half the cost of 2-d fancy indexing.
        cell = track_codes.astype(np.intp) * num_steps + timestep
        xy = np.zeros((num_tracks, num_steps, 2), dtype=np.float64)
        valid = np.zeros((num_tracks, num_steps), dtype=bool)
        heading_rad = np.zeros((num_tracks, num_steps), dtype=np.float64)
        velocity = np.zeros((num_tracks, num_steps, 2), dtype=np.float64)
        xy_cells, velocity_cells = xy.reshape(-1, 2), velocity.reshape(-1, 2)  # views of the zeroed grids
        xy_cells[cell, 0] = px
        xy_cells[cell, 1] = py
        valid.reshape(-1)[cell] = True
        heading_rad.reshape(-1)[cell] = heading
        velocity_cells[cell, 0] = vx
        velocity_cells[cell, 1] = vy
        if int(valid.sum()) != len(timestep):
            raise RawDataError(f"{name}: duplicate (track_id, timestep) rows")

        # A track's type is the one of its first row; tracks without rows in the grid are dropped.
        present, first_row = np.unique(track_codes, return_index=True)
        # Per-track values as Python lists and row views made in one C pass each (a few hundred tracks).
        dataset_types = [type_names[c] for c in type_codes[first_row].tolist()]
        xy_rows, valid_rows, heading_rows, velocity_rows = list(xy), list(valid), list(heading_rad), list(velocity)
        tracks = tuple(
            Track(
                track_id=track_names[k],
                object_type=OBJECT_TYPES.get(dataset_type, ObjectType.OTHER),
                xy=xy_rows[k],
                valid=valid_rows[k],
                heading_rad=heading_rows[k],
                velocity_xy=velocity_rows[k],
                box_length_width_m=None,
                dataset_type=dataset_type,
            )
            for k, dataset_type in zip(present.tolist(), dataset_types, strict=True)
        )
        index = {track.track_id: i for i, track in enumerate(tracks)}
        agent_a = _pair_index(index, focal_id, "focal", name)
        agent_b = _pair_index(index, AV_TRACK_ID, "AV", name)
        if agent_a == agent_b:
            raise SceneError(f"{name}: the focal track is the AV track; a pair needs two agents")
        for role, k in (("focal", agent_a), ("AV", agent_b)):
            if not tracks[k].valid[t_obs - 1]:
                raise SceneError(
                    f"{name}: {role} track {tracks[k].track_id} is not observed at the current step {t_obs - 1}"
                )

        lane_graph = self._load_map(source, scenario_id) if self.options.use_map else None
        split = self.options.split if has_future_rows else "test"
        return Scene(
            dataset=self.dataset,
            split=split,
            scene_id=scenario_id,
            city=city,
            source_file=name,
            timestamps_s=_timestamps_s(start_ns, num_steps),
            t_obs=t_obs,
            tracks=tracks,
            agent_a=agent_a,
            agent_b=agent_b,
            has_future=has_future,
            lane_graph=lane_graph,
        )

    def _load_map(self, source: SceneSource, scenario_id: str) -> LaneGraph:
        """The scenario's own map archive, next to its parquet."""
        folder = source.path.parent
        path = folder / f"{MAP_PREFIX}{scenario_id}.json"
        try:
            return read_map_json(path)  # no existence check first: one system call less per scene
        except MissingMapError as missing:
            # Not under the scenario's name: the one archive of the folder, whatever it is called.
            candidates = sorted(folder.glob(f"{MAP_PREFIX}*.json"))
            if len(candidates) != 1:
                found = ", ".join(p.name for p in candidates) or "none"
                raise MissingMapError(
                    f"{source.relative}: map archive {path.name} not found next to the scenario"
                    f" (log_map_archive_*.json found: {found}); pass --no-map to run without maps"
                ) from missing
        return read_map_json(candidates[0])


def _read_table(path: Path, name: str) -> tuple[pa.Table, dict[str, str]]:
    """The needed columns of one scenario parquet (string columns dictionary-encoded), and the per-scenario
    string columns that the file's statistics show to be constant (those are not read; see
    :func:`_constant_strings_from_statistics`)."""
    # An open arrow file: ParquetFile then skips resolving a filesystem from the path (a third of its cost).
    try:
        handle = pa.OSFile(str(path))
    except FileNotFoundError as exc:
        raise RawDataError(f"{name}: scenario parquet not found") from exc
    except OSError as exc:
        raise RawDataError(f"{name}: cannot open the scenario parquet: {exc}") from exc
    with handle:
        return _read_columns(handle, name)


def _constant_strings_from_statistics(parquet: pq.ParquetFile, columns: Sequence[str]) -> dict[str, str]:
    """``{column: value}`` for each of ``columns`` whose every row group's statistics say one string, no nulls.

    Exactly the value a full read would find in every row, at the cost of the footer already read. A
    column without usable statistics (absent, truncated to unequal bounds, bytes, nulls) is left out,
    so the caller reads and checks it as any other.
    """
    meta = parquet.metadata
    position = {n: i for i, n in enumerate(meta.schema.names)}
    groups = [meta.row_group(g) for g in range(meta.num_row_groups)]
    out: dict[str, str] = {}
    for column in columns:
        k = position.get(column)
        if k is None or not groups:
            continue
        values = set()
        for group in groups:
            stats = group.column(k).statistics
            if (stats is None or not stats.has_min_max or not stats.has_null_count or stats.null_count
                    or not isinstance(stats.min, str) or stats.min != stats.max):
                break
            values.add(stats.min)
        else:
            if len(values) == 1:
                out[column] = values.pop()
    return out


def _read_columns(handle: pa.NativeFile, name: str) -> tuple[pa.Table, dict[str, str]]:
    try:
        try:
            parquet = pq.ParquetFile(handle, pre_buffer=False, read_dictionary=_STRING_COLUMNS)
        except KeyError:  # a string column is missing: reopen plainly, the check below names it
            parquet = pq.ParquetFile(handle, pre_buffer=False)
    except (OSError, pa.ArrowException) as exc:
        raise RawDataError(f"{name}: not a readable Parquet file: {exc}") from exc
    try:
        constants = _constant_strings_from_statistics(parquet, _SCENARIO_STRING_COLUMNS)
    except (OSError, pa.ArrowException) as exc:
        raise RawDataError(f"{name}: unreadable Parquet metadata: {exc}") from exc
    wanted = [c for c in COLUMNS if c not in constants]
    try:
        # Columns absent from the file are left out of the table (checked below, from the table's own
        # schema: the file's Arrow schema costs a tenth of the read to build).
        table = parquet.read(columns=wanted, use_threads=False, use_pandas_metadata=False)
    except (OSError, pa.ArrowException) as exc:
        raise RawDataError(f"{name}: cannot read the Parquet data: {exc}") from exc
    if table.column_names != wanted:
        missing = [c for c in wanted if c not in set(table.column_names)]
        raise RawDataError(
            f"{name}: missing column(s) {missing}; an Argoverse 2 scenario parquet needs {list(COLUMNS)}"
            if missing else f"{name}: columns {table.column_names} where {wanted} were asked for"
            " (a column name repeated in the file?)"
        )
    if table.num_rows == 0:
        raise RawDataError(f"{name}: no rows")
    schema = table.schema
    for col in ("timestep",):
        if not pa.types.is_integer(schema.field(col).type):
            raise RawDataError(f"{name}: column {col!r} must be integers, got {schema.field(col).type}")
    for col in ("position_x", "position_y", "heading", "velocity_x", "velocity_y", "start_timestamp"):
        if not pa.types.is_floating(schema.field(col).type):
            raise RawDataError(f"{name}: column {col!r} must be floating point, got {schema.field(col).type}")
    for col, column in zip(wanted, table.columns, strict=True):  # read in the order asked for
        if column.null_count:
            raise RawDataError(f"{name}: column {col!r} has null values")
    return table, constants


def _dictionary(column: pa.ChunkedArray) -> tuple[np.ndarray, list[str]]:
    """(rows,) int codes and the list of distinct string values of a (string) column."""
    array = column.combine_chunks() if column.num_chunks != 1 else column.chunk(0)
    if not pa.types.is_dictionary(array.type):
        array = array.dictionary_encode()
    return numpy_view(array), [str(v) for v in array.dictionary.to_pylist()]


def _constant_string(table: pa.Table, column: str, name: str) -> str:
    """The single value of a per-scenario column (``scenario_id``, ``focal_track_id``, ``city``)."""
    codes, values = _dictionary(table.column(column))
    if len(values) != 1 and np.unique(codes).size != 1:
        raise RawDataError(f"{name}: column {column!r} must hold one value per scenario, found {len(values)}")
    return values[int(codes[0])]


def _pair_index(index: dict[str, int], track_id: str, role: str, name: str) -> int:
    if track_id not in index:
        raise SceneError(f"{name}: no {role} track {track_id!r} in the scenario (or none within the time window)")
    return index[track_id]


def _timestamps_s(start_ns: float, num_steps: int) -> NDArrayF64:
    """(T,) float64 seconds: the scenario's start time plus the 10 Hz grid."""
    return start_ns * 1e-9 + STEP_S * np.arange(num_steps, dtype=np.float64)

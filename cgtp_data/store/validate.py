"""Validate a feature store before training on it: every problem, with its shard and row.

Checks (each problem is a :class:`Problem` naming the check, the shard and, where it applies, the
row inside that shard and the sample id):

- ``manifest``: the manifest reads, its schema version is known, no path is listed twice.
- ``missing_file`` / ``unlisted_file``: a manifest entry with no file; a ``*.parquet`` file under the store
  that the manifest does not list (``*.tmp`` files of interrupted writes are only noted).
- ``size`` / ``checksum``: file size and sha256 against the manifest (a truncated file, a flipped byte).
- ``readable``: the Parquet footer and every row group decode.
- ``rows``: rows and row groups against the manifest; the error count against the error table.
- ``schema_version``: the shard's ``cgtp.schema_version`` metadata is one this code reads and the manifest's.
- ``schema``: the shard's Arrow schema against the ``data_schemas/`` snapshot (names, types, nullability;
  fixed sizes are the store's dims, checked by ``shape``), and the config hash and dims metadata against
  the manifest.
- ``shape``: fixed sizes against the manifest's dims (K = P * G goal candidates, O + 1 agents, P lanes, ...).
- ``finite``: no NaN or Inf where the masks say the data is valid (and in transforms, boxes, velocities).
- ``labels``: the target index is -1 or points to a valid candidate; ``lane_valid`` matches the goals;
  the hidden-intention labels (schema v2) are complete or absent, with a probability in (0, 1), and
  only on synthetic samples.
- ``unique_id``: no ``sample_id`` appears twice in the store.

Reading is streaming: one row group of one shard at a time. The only state that grows with the store
is the set of sample ids seen (for uniqueness).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from cgtp_data.errors import CgtpError, SchemaMismatchError
from cgtp_data.resources import data_schemas_dir
from cgtp_data.store.errors_table import ERROR_SCHEMA
from cgtp_data.store.fs import TMP_SUFFIX, StoreRoot, open_root
from cgtp_data.store.manifest import Manifest, ShardEntry, read_manifest, reprocess_command
from cgtp_data.store.schema import (
    AGENT_COLUMNS,
    F_A,
    KNOWN_SCHEMA_VERSIONS,
    META_CONFIG_HASH,
    META_DIMS,
    META_SCHEMA_VERSION,
    SCHEMA_VERSION,
    StoreDims,
    check_schema_version,
    decode_batch,
    field_shape,
    sample_schema,
    schema_to_json,
)

logger = logging.getLogger(__name__)

DEFAULT_SCHEMA_DIR: Final = data_schemas_dir()
SYNTHETIC_DATASET: Final = "synthetic"
"""``DatasetName.SYNTHETIC.value``, spelled out: the store layer imports nothing above it."""
"""The versioned schema snapshots of this installation: ``data_schemas/`` of a checkout, package data of a
wheel (see :mod:`cgtp_data.resources`)."""

RowGroupCallback = Callable[[int], None]
"""Called with the number of rows after each row group is checked (progress bars)."""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a store.

    Attributes:
        check: which check found it (see the module docstring).
        message: what is wrong, and where relevant what to do.
        shard: the file, relative to the store (None for store-level problems).
        row: row index inside ``shard`` (None when the problem is about the whole file).
        sample_id: the sample at that row, when it could be read.
    """

    check: str
    message: str
    shard: str | None = None
    row: int | None = None
    sample_id: str | None = None

    def __str__(self) -> str:
        where = self.shard or "<store>"
        if self.row is not None:
            where += f" row {self.row}"
        if self.sample_id:
            where += f" ({self.sample_id})"
        return f"[{self.check}] {where}: {self.message}"


@dataclass
class ValidationReport:
    """Outcome of :func:`validate_store`.

    Attributes:
        schema_reference: what shard schemas were compared with (a snapshot file, or the code).
        notes: facts worth saying that are not problems (leftover ``.tmp`` files, skipped checks).
    """

    store: str
    problems: list[Problem] = field(default_factory=list)
    shards_listed: int = 0
    shards_checked: int = 0
    row_groups_checked: int = 0
    rows_checked: int = 0
    rows_listed: int = 0
    schema_reference: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, check: str, message: str, shard: str | None = None, row: int | None = None,
            sample_id: str | None = None) -> None:
        self.problems.append(Problem(check, message, shard, row, sample_id))

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["ok"] = self.ok
        return data


# --------------------------------------------------------------------------- schema snapshot
def _strip_sizes(desc: Any) -> Any:
    """A ``schema_to_json`` description with fixed-list sizes and shapes removed (they are the store's dims)."""
    if isinstance(desc, dict):
        return {k: _strip_sizes(v) for k, v in desc.items() if k not in ("size", "shape")}
    if isinstance(desc, list):
        return [_strip_sizes(v) for v in desc]
    return desc


def _snapshot_fields(data: Any) -> tuple[int, list[Any]] | None:
    """(schema_version, fields) of a snapshot document, or None if it is not one.

    Accepts the bare ``schema_to_json`` form or a wrapper holding it under any key.
    """
    if isinstance(data, dict):
        if isinstance(data.get("fields"), list):
            return int(data.get("schema_version", SCHEMA_VERSION)), data["fields"]
        for value in data.values():
            found = _snapshot_fields(value)
            if found is not None:
                if "schema_version" in data and isinstance(data["schema_version"], int):
                    return data["schema_version"], found[1]
                return found
    return None


@dataclass(frozen=True)
class SchemaReference:
    """The shape-free schema description shards are compared with, and where it came from."""

    source: str
    fields: list[Any]


def load_schema_reference(dims: StoreDims, version: int = SCHEMA_VERSION, schema_dir: Path | None = None,
                          dataset: str | None = None) -> SchemaReference:
    """The ``data_schemas/`` snapshot to compare shards with, else the schema in code.

    Every ``*.json`` file of ``schema_dir`` (default ``data_schemas/``) with ``schema_version == version``
    is a candidate; preferred is the one of ``dataset`` with the same dims, then any with the same dims,
    then the first (sorted). Sizes are always compared with the manifest's dims separately, so a snapshot
    of other dims still checks names, types and nullability. Without any, ``sample_schema(dims)`` is used.
    """
    folder = DEFAULT_SCHEMA_DIR if schema_dir is None else Path(schema_dir)
    candidates: list[tuple[int, Path, list[Any]]] = []
    if folder.is_dir():
        for path in sorted(folder.glob("*.json")):
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                logger.warning("%s: not a readable schema snapshot (%s)", path, exc)
                continue
            found = _snapshot_fields(data)
            if found is None or found[0] != version:
                continue
            same_dims = isinstance(data, dict) and data.get("dims") == json.loads(dims.to_json())
            same_dataset = dataset is not None and isinstance(data, dict) and data.get("dataset") == dataset
            rank = 0 if (same_dims and same_dataset) else 1 if same_dims else 2
            candidates.append((rank, path, found[1]))
    if candidates:
        rank, path, fields = min(candidates, key=lambda c: (c[0], str(c[1])))
        how = "" if rank < 2 else " (other dims: names and types only)"
        return SchemaReference(f"{path}{how}", _strip_sizes(fields))
    code = schema_to_json(sample_schema(dims))["fields"]
    return SchemaReference(f"sample_schema(dims) in code (no v{version} snapshot in {folder})", _strip_sizes(code))


def _field_differences(actual: list[Any], expected: list[Any], prefix: str = "") -> list[str]:
    """Human list of differences between two shape-free field descriptions."""
    out: list[str] = []
    a_by = {f["name"]: f for f in actual}
    e_by = {f["name"]: f for f in expected}
    for name in e_by:
        if name not in a_by:
            out.append(f"missing field {prefix}{name}")
    for name in a_by:
        if name not in e_by:
            out.append(f"unexpected field {prefix}{name}")
    for name, e in e_by.items():
        a = a_by.get(name)
        if a is None:
            continue
        if a.get("nullable") != e.get("nullable"):
            out.append(f"{prefix}{name}: nullable {a.get('nullable')}, expected {e.get('nullable')}")
        at, et = a.get("type"), e.get("type")
        if isinstance(at, dict) and isinstance(et, dict) and "struct" in at and "struct" in et:
            out.extend(_field_differences(at["struct"], et["struct"], f"{prefix}{name}."))
        elif at != et:
            out.append(f"{prefix}{name}: type {json.dumps(at)}, expected {json.dumps(et)}")
    if not out and [f["name"] for f in actual] != [f["name"] for f in expected]:
        out.append(f"{prefix or 'top-level '}field order differs")
    return out


def _size_differences(actual: pa.Schema, expected: pa.Schema) -> list[str]:
    """Fixed shapes (``field_shape``: the ``cgtp.shape`` metadata and list sizes) that differ between
    two schemas with the same fields."""
    out: list[str] = []

    def walk(name: str, a: pa.Field, e: pa.Field) -> None:
        if pa.types.is_struct(a.type) and pa.types.is_struct(e.type):
            e_by = {f.name: f for f in e.type}
            for f in a.type:
                if f.name in e_by:
                    walk(f"{name}.{f.name}", f, e_by[f.name])
        elif pa.types.is_fixed_size_list(a.type) and pa.types.is_fixed_size_list(e.type):
            try:
                a_shape = field_shape(a)
            except SchemaMismatchError as exc:
                out.append(f"{name}: {exc}")
                return
            e_shape = field_shape(e)
            if a_shape != e_shape:
                out.append(f"{name}: shape {list(a_shape)}, dims say {list(e_shape)}")

    e_top = {f.name: f for f in expected}
    for f in actual:
        if f.name in e_top:
            walk(f.name, f, e_top[f.name])
    return out


# --------------------------------------------------------------------------- content checks
def expected_shapes(dims: StoreDims) -> dict[str, tuple[int, ...]]:
    """Per-sample shape of every fixed-shape agent field (without the leading row axis)."""
    o1, k = dims.num_agents, dims.num_goals
    return {
        "world_to_agent": (3,),
        "box_length_width": (2,),
        "history_xy": (dims.t_obs, 2),
        "history_valid": (dims.t_obs,),
        "future_xy": (dims.t_fut, 2),
        "future_valid": (dims.t_fut,),
        "velocity_xy": (2,),
        "agent_vectors": (o1, dims.t_obs - 1, F_A),
        "agent_vectors_valid": (o1, dims.t_obs - 1),
        "agent_track_ids": (o1,),
        "lane_valid": (dims.num_lanes,),
        "goal_xy": (k, 2),
        "goal_valid": (k,),
        "goal_lane_segment_id": (k,),
        "goal_lane_flags": (k,),
        "goal_target_offset": (2,),
    }


def _bad_rows(values: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """(n,) bool: rows with a non-finite value where ``valid`` (same leading shape) is True."""
    n = values.shape[0]
    finite = np.isfinite(values)
    if valid is not None:
        extra = finite.ndim - valid.ndim
        finite = finite.reshape(*valid.shape, -1).all(axis=-1) if extra else finite
        bad = valid & ~finite
    else:
        bad = ~finite
    return bad.reshape(n, -1).any(axis=1)


FINITE_CHECKS: Final = (
    ("world_to_agent", None),
    ("box_length_width", None),
    ("velocity_xy", None),
    ("history_xy", "history_valid"),
    ("future_xy", "future_valid"),
    ("agent_vectors", "agent_vectors_valid"),
    ("goal_xy", "goal_valid"),
)


def _check_rows(arrays: Mapping[str, np.ndarray], dims: StoreDims, shard: str, first_row: int,
                report: ValidationReport) -> None:
    """Shape, finiteness and label checks of one decoded row group; rows reported relative to the shard."""
    ids = arrays["sample_id"]
    shapes = expected_shapes(dims)
    k = dims.num_goals
    for role in AGENT_COLUMNS:
        for name, shape in shapes.items():
            got = arrays[f"{role}.{name}"].shape[1:]
            if got != shape:
                report.add("shape", f"{role}.{name} has shape {got}, dims say {shape}", shard)
                return  # further checks would index out of bounds
    for role in AGENT_COLUMNS:
        for name, mask in FINITE_CHECKS:
            values = arrays[f"{role}.{name}"]
            valid = arrays[f"{role}.{mask}"] if mask else None
            for r in np.flatnonzero(_bad_rows(values, valid)):
                where = f" where {role}.{mask} is True" if mask else ""
                report.add("finite", f"NaN or Inf in {role}.{name}{where}", shard, first_row + int(r), str(ids[r]))
        target = arrays[f"{role}.goal_target_index"].astype(np.int64)
        goal_valid = arrays[f"{role}.goal_valid"]
        offset_bad = (target >= 0) & ~np.isfinite(arrays[f"{role}.goal_target_offset"]).all(axis=1)
        for r in np.flatnonzero(offset_bad):
            report.add("finite", f"NaN or Inf in {role}.goal_target_offset", shard, first_row + int(r), str(ids[r]))
        out_of_range = (target < -1) | (target >= k)
        for r in np.flatnonzero(out_of_range):
            report.add("labels", f"{role}.goal_target_index {int(target[r])} outside [-1, {k})", shard,
                       first_row + int(r), str(ids[r]))
        in_range = (target >= 0) & (target < k)
        rows = np.flatnonzero(in_range)
        points_invalid = rows[~goal_valid[rows, target[rows]]] if rows.size else rows
        for r in points_invalid:
            report.add("labels", f"{role}.goal_target_index {int(target[r])} points to an invalid candidate",
                       shard, first_row + int(r), str(ids[r]))
        per_lane = goal_valid.reshape(len(ids), dims.num_lanes, dims.goals_per_lane).any(axis=2)
        mismatch = (per_lane != arrays[f"{role}.lane_valid"]).any(axis=1)
        for r in np.flatnonzero(mismatch):
            report.add("labels", f"{role}.lane_valid disagrees with {role}.goal_valid", shard,
                       first_row + int(r), str(ids[r]))
    _check_intention_labels(arrays, shard, first_row, report)


def _check_intention_labels(arrays: Mapping[str, np.ndarray], shard: str, first_row: int,
                            report: ValidationReport) -> None:
    """The hidden-intention columns: all four set or all null, a probability in (0, 1), finite mode
    endpoints, and only on synthetic samples."""
    if "latent_decision" not in arrays:
        return
    ids = arrays["sample_id"]
    decision = np.array([v is not None for v in arrays["latent_decision"].tolist()])
    mode = np.array([v is not None for v in arrays["joint_mode"].tolist()])
    p = arrays["decision_probability"].astype(np.float64)
    ends = arrays["mode_endpoint_xy"].astype(np.float64).reshape(len(ids), -1)
    has_p, has_ends = ~np.isnan(p), ~np.isnan(ends).all(axis=1)
    partial = (decision != mode) | (decision != has_p) | (decision != has_ends)
    for r in np.flatnonzero(partial):
        report.add("labels", "hidden-intention labels only partly set (latent_decision, decision_probability, "
                   "joint_mode and mode_endpoint_xy go together)", shard, first_row + int(r), str(ids[r]))
    bad_p = has_p & ~((p > 0.0) & (p < 1.0))
    for r in np.flatnonzero(bad_p):
        report.add("labels", f"decision_probability {p[r]} outside (0, 1)", shard, first_row + int(r), str(ids[r]))
    bad_ends = has_ends & ~np.isfinite(ends).all(axis=1)
    for r in np.flatnonzero(bad_ends):
        report.add("finite", "NaN or Inf in mode_endpoint_xy", shard, first_row + int(r), str(ids[r]))
    foreign = decision & (arrays["dataset"].astype(str) != SYNTHETIC_DATASET)
    for r in np.flatnonzero(foreign):
        report.add("labels", "hidden-intention labels on a sample that is not synthetic", shard,
                   first_row + int(r), str(ids[r]))


# --------------------------------------------------------------------------- files
def _check_entry_file(
    store: StoreRoot, entry: ShardEntry, checksums: bool, report: ValidationReport
) -> pq.ParquetFile | None:
    """Existence, size, checksum, footer, rows and row groups of one listed file; the open file or None."""
    if not store.is_file(entry.path):
        report.add("missing_file", "listed in the manifest but not on disk", entry.path)
        return None
    size = store.size(entry.path)
    if size != entry.num_bytes:
        report.add("size", f"{size} bytes on disk, the manifest says {entry.num_bytes} (truncated or rewritten)",
                   entry.path)
    if checksums:
        digest = store.sha256(entry.path)
        if digest != entry.sha256:
            report.add("checksum", f"sha256 {digest[:16]}... differs from the manifest's {entry.sha256[:16]}...",
                       entry.path)
    try:
        pf = store.parquet_file(entry.path)
    except (OSError, pa.ArrowException) as exc:
        report.add("readable", f"not a readable Parquet file ({exc})", entry.path)
        return None
    meta = pf.metadata
    if meta.num_rows != entry.num_rows:
        report.add("rows", f"{meta.num_rows} rows in the file, the manifest says {entry.num_rows}", entry.path)
    if meta.num_row_groups != entry.num_row_groups:
        report.add("rows", f"{meta.num_row_groups} row groups in the file, the manifest says {entry.num_row_groups}",
                   entry.path)
    return pf


def _check_shard_schema(pf: pq.ParquetFile, entry: ShardEntry, manifest: Manifest, reference: SchemaReference,
                        report: ValidationReport) -> bool:
    """Version, metadata and schema of one shard; True if its rows can be decoded with the store's dims."""
    schema = pf.schema_arrow
    meta = schema.metadata or {}
    try:
        version = check_schema_version(meta, entry.path)
    except CgtpError as exc:
        report.add("schema_version", str(exc).removeprefix(f"{entry.path}: "), entry.path)
        return False
    if version != manifest.schema_version:
        report.add("schema_version", f"schema version {version}, the manifest says {manifest.schema_version}",
                   entry.path)
        return False
    decodable = True
    diffs = _field_differences(_strip_sizes(schema_to_json(schema)["fields"]), reference.fields)
    for diff in diffs:
        report.add("schema", f"{diff} (against {reference.source})", entry.path)
    if diffs:
        decodable = False
    expected = sample_schema(manifest.dims, manifest.config_hash)
    size_diffs = _size_differences(schema, expected)
    for diff in size_diffs:
        report.add("shape", diff, entry.path)
    if size_diffs:
        decodable = False
    if not diffs and not size_diffs and not schema.equals(expected, check_metadata=False):
        report.add("schema", "schema differs from sample_schema(dims) of the manifest", entry.path)
        decodable = False
    raw_dims = meta.get(META_DIMS)
    if raw_dims is None:
        report.add("schema", f"no {META_DIMS.decode()} metadata", entry.path)
    else:
        try:
            file_dims = StoreDims.from_json(raw_dims)
        except (ValueError, TypeError) as exc:
            report.add("schema", f"unreadable {META_DIMS.decode()} metadata ({exc})", entry.path)
        else:
            if file_dims != manifest.dims:
                report.add("shape", f"dims {file_dims.to_json()} differ from the manifest's {manifest.dims.to_json()}",
                           entry.path)
    file_hash = meta.get(META_CONFIG_HASH, b"").decode()
    if file_hash != manifest.config_hash:
        report.add("schema", f"config hash {file_hash!r} differs from the manifest's {manifest.config_hash!r}"
                   " (a shard of another preprocessing run)", entry.path)
    return decodable


def _unlisted_files(store: StoreRoot, manifest: Manifest, report: ValidationReport) -> None:
    """Report files the manifest does not list (a check of the tool, not how readers decide what exists)."""
    listed = {s.path for s in manifest.shards} | {s.path for s in manifest.error_shards}
    tmp = []
    for rel in store.list_files():
        if rel.endswith(TMP_SUFFIX):
            tmp.append(rel)
        elif rel.endswith(".parquet") and rel not in listed:
            report.add("unlisted_file", "Parquet file on disk that the manifest does not list (a shard of an"
                       " unrecorded or foreign write); readers ignore it: delete it", rel)
    if tmp:
        report.notes.append(f"{len(tmp)} leftover {TMP_SUFFIX} file(s) of an interrupted write (ignored): "
                            + ", ".join(tmp[:5]) + (" ..." if len(tmp) > 5 else ""))


def _iter_row_groups(pf: pq.ParquetFile, entry: ShardEntry,
                     report: ValidationReport) -> Iterator[tuple[int, tuple[int, pa.Table]]]:
    """(row group index, (first row in the shard, table)) of each readable row group; unreadable ones become
    problems."""
    first = 0
    for g in range(pf.metadata.num_row_groups):
        n = pf.metadata.row_group(g).num_rows
        try:
            table = pf.read_row_group(g)
        except (OSError, pa.ArrowException) as exc:
            report.add("readable", f"row group {g} (rows {first}..{first + n - 1}) does not decode ({exc})",
                       entry.path, first)
        else:
            if table.num_rows != n:
                report.add("rows", f"row group {g} decodes to {table.num_rows} rows, its footer says {n}",
                           entry.path, first)
            yield g, (first, table)
        first += n


class _SeenIds:
    """Every sample id read so far, as a 64-bit hash with where it was: 16 bytes a row instead of a dict of the
    ids themselves (about 300 bytes a row, which made ``validate`` of 205,942 samples 60 MB larger than of
    3,000). Duplicates are found once every shard is read and confirmed on the ids themselves, so a hash
    collision is never reported; each later occurrence is a problem naming the first, as in reading order.
    """

    def __init__(self) -> None:
        self._hashes: list[np.ndarray] = []
        self._groups: list[tuple[str, int, int]] = []  # (shard path, row group, first row) of each id batch

    def add(self, shard: str, row_group: int, first: int, ids: list[str]) -> None:
        self._hashes.append(np.fromiter(map(hash, ids), dtype=np.int64, count=len(ids)))
        self._groups.append((shard, row_group, first))

    def report_duplicates(self, store: StoreRoot, report: ValidationReport) -> None:
        if not self._hashes:
            return
        hashes = np.concatenate(self._hashes)
        batch = np.repeat(np.arange(len(self._hashes)), [len(h) for h in self._hashes])
        offset = np.arange(len(hashes)) - np.repeat(np.cumsum([0] + [len(h) for h in self._hashes[:-1]]),
                                                    [len(h) for h in self._hashes])
        order = np.argsort(hashes, kind="stable")  # equal hashes stay in reading order
        sorted_h = hashes[order]
        repeated = np.flatnonzero(sorted_h[1:] == sorted_h[:-1])
        if not repeated.size:
            return
        candidates = np.unique(np.concatenate([order[repeated], order[repeated + 1]]))  # reading order
        ids = self._ids_at(store, batch[candidates], offset[candidates])
        first_at: dict[str, int] = {}
        for pos, sid in zip(candidates.tolist(), ids, strict=True):
            prior = first_at.setdefault(sid, pos)
            if prior != pos:
                p_shard, _, p_first = self._groups[batch[prior]]
                shard, _, first = self._groups[batch[pos]]
                report.add("unique_id", f"sample id also at {p_shard} row {p_first + offset[prior]}", shard,
                           int(first + offset[pos]), sid)

    def _ids_at(self, store: StoreRoot, batches: np.ndarray, rows: np.ndarray) -> list[str]:
        """The sample ids at (id batch, row in it), re-read from their row groups (one read per row group)."""
        tables: dict[int, list[str]] = {}
        out = []
        for b, r in zip(batches.tolist(), rows.tolist(), strict=True):
            if b not in tables:
                shard, group, _ = self._groups[b]
                column = store.parquet_file(shard).read_row_group(group, columns=["sample_id"]).column(0)
                tables[b] = [str(v) for v in column.to_pylist()]
            out.append(tables[b][r])
        return out


def validate_store(path: Path | str | StoreRoot, checksums: bool = True, content: bool = True,
                   schema_dir: Path | None = None, on_row_group: RowGroupCallback | None = None) -> ValidationReport:
    """Run every check of the module docstring over the store at ``path``.

    Args:
        checksums: compare sha256 of every file with the manifest (reads every byte once).
        content: decode every row group for shape, finiteness, label and uniqueness checks.
        schema_dir: where the schema snapshots are (default ``data_schemas/`` of the checkout).
        on_row_group: progress callback, called with the rows of each checked row group.

    Returns:
        The report; ``report.ok`` is True when no problem was found. Never raises for a broken store.
    """
    try:
        store = open_root(path)
    except CgtpError as exc:
        report = ValidationReport(store=str(path))
        report.add("manifest", str(exc))
        return report
    report = ValidationReport(store=store.url)
    try:
        manifest = read_manifest(store)
    except CgtpError as exc:
        report.add("manifest", str(exc))
        return report
    report.shards_listed = len(manifest.shards)
    report.rows_listed = manifest.num_samples
    if manifest.schema_version not in KNOWN_SCHEMA_VERSIONS:
        report.add("manifest", f"schema version {manifest.schema_version} is not one this code reads"
                   f" {KNOWN_SCHEMA_VERSIONS}; upgrade cgtp, or reprocess the store: "
                   f"{reprocess_command(manifest, store)} --overwrite")
        return report
    reference = load_schema_reference(manifest.dims, manifest.schema_version, schema_dir, manifest.dataset)
    report.schema_reference = reference.source
    paths = [s.path for s in manifest.shards] + [s.path for s in manifest.error_shards]
    for dup in sorted({p for p in paths if paths.count(p) > 1}):
        report.add("manifest", "listed more than once in the manifest", dup)
    _unlisted_files(store, manifest, report)

    seen = _SeenIds()
    for entry in sorted(manifest.shards, key=lambda s: s.path):
        pf = _check_entry_file(store, entry, checksums, report)
        if pf is None:
            continue
        report.shards_checked += 1
        if not _check_shard_schema(pf, entry, manifest, reference, report):
            continue
        if not content:
            continue
        for group, (first, table) in _iter_row_groups(pf, entry, report):
            arrays = decode_batch(table)
            _check_rows(arrays, manifest.dims, entry.path, first, report)
            seen.add(entry.path, group, first, arrays["sample_id"].tolist())
            report.row_groups_checked += 1
            report.rows_checked += table.num_rows
            if on_row_group is not None:
                on_row_group(table.num_rows)
    seen.report_duplicates(store, report)
    if not manifest.shards:
        report.add("rows", f"the store holds no samples ({manifest.num_errors} source(s) failed: cgtp-shards errors"
                   f" {store}); nothing can be trained or evaluated on it")
    if not manifest.complete:
        report.notes.append("the manifest is not complete: a run is in progress or was interrupted (rerun it to"
                            " finish); the listed shards are whole")
    if not content:
        report.notes.append("content checks (finite, labels, unique ids) skipped (--no-content)")
    if not checksums:
        report.notes.append("checksums skipped (--no-checksums)")

    error_rows = 0
    for entry in sorted(manifest.error_shards, key=lambda s: s.path):
        pf = _check_entry_file(store, entry, checksums, report)
        if pf is None:
            continue
        if pf.schema_arrow.names != ERROR_SCHEMA.names:
            report.add("schema", f"error table columns {pf.schema_arrow.names}, expected {ERROR_SCHEMA.names}",
                       entry.path)
        error_rows += pf.metadata.num_rows
    if error_rows != manifest.num_errors and all(store.is_file(e.path) for e in manifest.error_shards):
        report.add("rows", f"error table holds {error_rows} rows, the manifest counts {manifest.num_errors}")
    if any(p.check in REPAIRED_BY_RERUN for p in report.problems):
        report.notes.append(f"to repair missing or damaged files, rerun the command that wrote the store (it redoes"
                            f" their scenes): {reprocess_command(manifest, store)}")
    return report


REPAIRED_BY_RERUN: Final = frozenset({"missing_file", "size", "checksum", "readable"})
"""Problems a rerun of the store's ``cgtp-preprocess`` command repairs (``pipeline/repair.py``)."""


__all__ = [
    "DEFAULT_SCHEMA_DIR",
    "META_SCHEMA_VERSION",
    "Problem",
    "SchemaReference",
    "ValidationReport",
    "expected_shapes",
    "load_schema_reference",
    "validate_store",
]

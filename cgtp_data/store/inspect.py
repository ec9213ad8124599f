"""Read-only views of a feature store for people: shard listing, manifest summary, one sample, errors.

Each function returns a frozen dataclass (``to_dict()`` gives its JSON form); the ``cgtp-shards``
CLI only formats them. Nothing here loads more than one row group of one shard at a time.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, Final

import numpy as np
import pyarrow as pa

from cgtp_data.store.fs import StoreRoot
from cgtp_data.store.reader import FeatureStore
from cgtp_data.store.schema import AGENT_COLUMNS, FLAG_INTERSECTION, TOP_FIELDS, StoreDims

MAX_ERROR_EXAMPLES: Final = 3
"""Example source files kept per error group."""


# --------------------------------------------------------------------------- ls

def format_bytes(n: float) -> str:
    """A byte count in binary units, the one form every CLI prints: ``512 B``, ``12.1 KiB``, ``3.5 MiB``."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


@dataclass(frozen=True)
class ShardListing:
    """One shard as the manifest lists it, with whether its file is on disk.

    Attributes:
        path: relative to the store. num_rows, num_bytes, num_row_groups: from the manifest.
        on_disk: the file exists.
    """

    path: str
    num_rows: int
    num_bytes: int
    num_row_groups: int
    on_disk: bool


def list_shards(store: FeatureStore) -> list[ShardListing]:
    """Every sample shard of the manifest, sorted by path."""
    return [
        ShardListing(s.path, s.num_rows, s.num_bytes, s.num_row_groups, store.root.is_file(s.path))
        for s in store.shards
    ]


# --------------------------------------------------------------------------- info
@dataclass(frozen=True)
class StoreInfo:
    """The manifest in human terms.

    Attributes:
        size_on_disk_bytes: every file under the store directory (shards, errors, manifest, journals).
        shard_bytes: the sample shards only (manifest sizes); bytes_per_sample = shard_bytes / num_samples.
    """

    path: str
    dataset: str
    split: str
    schema_version: int
    config_hash: str
    code_version: str
    config: dict[str, Any]
    dims: dict[str, Any]
    created_utc: str
    updated_utc: str
    complete: bool
    source_count: int
    source: dict[str, Any]
    num_shards: int
    num_samples: int
    num_error_files: int
    num_errors: int
    shard_bytes: int
    size_on_disk_bytes: int
    bytes_per_sample: float | None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _tree_bytes(root: StoreRoot) -> int:
    return sum(root.size(rel) for rel in root.list_files())


def store_info(store: FeatureStore) -> StoreInfo:
    """Summarize the manifest of ``store`` (no shard is opened)."""
    m = store.manifest
    n = m.num_samples
    return StoreInfo(
        path=str(store.path),
        dataset=m.dataset,
        split=m.split,
        schema_version=m.schema_version,
        config_hash=m.config_hash,
        code_version=m.code_version,
        config=m.config,
        dims=asdict(m.dims),
        created_utc=m.created_utc,
        updated_utc=m.updated_utc,
        complete=m.complete,
        source_count=m.source_count,
        source=dict(m.source),
        num_shards=len(m.shards),
        num_samples=n,
        num_error_files=len(m.error_shards),
        num_errors=m.num_errors,
        shard_bytes=m.num_bytes,
        size_on_disk_bytes=_tree_bytes(store.root),
        bytes_per_sample=(m.num_bytes / n) if n else None,
    )


# --------------------------------------------------------------------------- show
@dataclass(frozen=True)
class FieldSummary:
    """One decoded field: name (``agent_a.goal_xy``), per-sample shape, dtype and a short value summary."""

    name: str
    shape: tuple[int, ...]
    dtype: str
    summary: str


@dataclass(frozen=True)
class AgentSummary:
    """What one agent block holds, in that agent's frame (metres, +y = heading).

    Attributes:
        origin_world_xy: the frame origin in world metres; rotation_rad / rotation_deg: the frame angle.
        heading_world_deg: the agent's world heading, ``90 - rotation_deg`` (counter-clockwise from +x).
        agents_present: agent polylines with a track (the agent, its partner, the surrounding ones);
            agents_masked: padding rows (O + 1 - present).
        present_track_ids: track ids of the present polylines, in order.
        lanes_found: valid future lanes (of P); lane_fallback: the virtual straight lane was used.
        num_goals / valid_goals: candidates (P * G) and how many are valid.
        goal_target_index: nearest candidate to the true endpoint (-1 without labels);
        goal_target_xy, goal_target_offset_xy, endpoint_xy: agent frame, metres (None without labels).
        endpoint_to_target_m: distance from the true endpoint to that candidate.
    """

    role: str
    track_id: str
    object_type: str
    origin_world_xy: tuple[float, float]
    rotation_rad: float
    rotation_deg: float
    heading_world_deg: float
    box_length_width_m: tuple[float, float]
    box_is_default: bool
    speed_mps: float
    history_valid_steps: int
    history_steps: int
    future_valid_steps: int
    future_steps: int
    agents_present: int
    agents_masked: int
    present_track_ids: tuple[str, ...]
    lanes_found: int
    num_lanes: int
    lane_fallback: bool
    num_goals: int
    valid_goals: int
    intersection_goals: int
    goal_target_index: int
    goal_target_xy: tuple[float, float] | None
    goal_target_offset_xy: tuple[float, float] | None
    endpoint_xy: tuple[float, float] | None
    endpoint_to_target_m: float | None


@dataclass(frozen=True)
class SampleSummary:
    """One sample decoded: provenance, both agents, and every field's shape."""

    index: int | None
    sample_id: str
    provenance: dict[str, Any]
    agents: tuple[AgentSummary, ...]
    fields: tuple[FieldSummary, ...]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _scalar(value: Any) -> Any:
    """A numpy scalar or 0-d value to a plain Python value (None stays None)."""
    if isinstance(value, np.generic):
        return value.item()
    return value


def _dtype_name(values: np.ndarray) -> str:
    """numpy dtype as people read it: ``str`` for text and nullable values, else the numpy name."""
    return "str" if values.dtype == object or values.dtype.kind in "US" else str(values.dtype)


def _summarize_values(values: np.ndarray, name: str = "") -> str:
    """A one-line summary of one sample's field: min/max/mean for numbers, counts for bools, text for strings.

    Integer id fields (``*_id``) with more than one value are summarized as distinct ids (``-1`` = padding).
    """
    if name.endswith("_id") and values.dtype.kind == "i" and values.ndim >= 1:
        ids = np.unique(values[values >= 0])
        return f"{ids.size} distinct ids" + (f" ({int((values < 0).sum())} padding -1)" if (values < 0).any() else "")
    if values.dtype == object or values.dtype.kind in "US":
        items = list(np.ravel(values))
        if values.ndim == 0:
            return "None" if items[0] is None else repr(str(items[0]))
        non_empty = [v for v in items if v]
        return f"{len(non_empty)} non-empty of {len(items)}"
    if values.dtype == np.bool_:
        if values.ndim == 0:
            return str(bool(values))
        return f"{int(values.sum())} true of {values.size}"
    if values.size == 0:
        return "empty"
    if values.ndim == 0:
        return f"{values.item():.6g}" if values.dtype.kind == "f" else str(values.item())
    if values.size <= 3:
        return "[" + ", ".join(f"{v:.6g}" for v in np.ravel(values).tolist()) + "]"
    finite = values[np.isfinite(values)] if values.dtype.kind == "f" else values
    bad = values.size - finite.size
    text = f"min {finite.min():.4g}, max {finite.max():.4g}, mean {finite.mean():.4g}" if finite.size else "no finite"
    return text + (f", {bad} non-finite" if bad else "")


def _agent_summary(row: Mapping[str, np.ndarray], role: str, dims: StoreDims) -> AgentSummary:
    def get(name: str) -> np.ndarray:
        return np.asarray(row[f"{role}.{name}"])

    w2a = get("world_to_agent").astype(np.float64)
    ids = [str(v) for v in get("agent_track_ids")]
    present = [i for i in ids if i]
    goal_xy, goal_valid = get("goal_xy"), get("goal_valid")
    fut_xy, fut_valid = get("future_xy"), get("future_valid")
    target = int(get("goal_target_index"))
    endpoint = None
    if fut_valid.any():
        e = fut_xy[np.flatnonzero(fut_valid)[-1]]
        endpoint = (float(e[0]), float(e[1]))
    target_xy = offset = dist = None
    if 0 <= target < len(goal_xy):
        target_xy = (float(goal_xy[target, 0]), float(goal_xy[target, 1]))
        off = get("goal_target_offset")
        offset = (float(off[0]), float(off[1]))
        if endpoint is not None:
            dist = float(math.hypot(endpoint[0] - target_xy[0], endpoint[1] - target_xy[1]))
    box = get("box_length_width")
    rot_deg = math.degrees(float(w2a[2]))
    heading_deg = (90.0 - rot_deg + 180.0) % 360.0 - 180.0
    return AgentSummary(
        role=role,
        track_id=str(_scalar(row[f"{role}.track_id"])),
        object_type=str(_scalar(row[f"{role}.object_type"])),
        origin_world_xy=(float(w2a[0]), float(w2a[1])),
        rotation_rad=float(w2a[2]),
        rotation_deg=rot_deg,
        heading_world_deg=heading_deg,
        box_length_width_m=(float(box[0]), float(box[1])),
        box_is_default=bool(get("box_is_default")),
        speed_mps=float(np.linalg.norm(get("velocity_xy"))),
        history_valid_steps=int(get("history_valid").sum()),
        history_steps=dims.t_obs,
        future_valid_steps=int(fut_valid.sum()),
        future_steps=dims.t_fut,
        agents_present=len(present),
        agents_masked=len(ids) - len(present),
        present_track_ids=tuple(present),
        lanes_found=int(get("lane_valid").sum()),
        num_lanes=dims.num_lanes,
        lane_fallback=bool(get("lane_fallback")),
        num_goals=int(goal_valid.size),
        valid_goals=int(goal_valid.sum()),
        intersection_goals=int(((get("goal_lane_flags") & FLAG_INTERSECTION) != 0)[goal_valid].sum()),
        goal_target_index=target,
        goal_target_xy=target_xy,
        goal_target_offset_xy=offset,
        endpoint_xy=endpoint,
        endpoint_to_target_m=dist,
    )


def summarize_sample(row: Mapping[str, np.ndarray], dims: StoreDims, index: int | None = None) -> SampleSummary:
    """Summarize one decoded row (``decode_batch`` output with a leading axis of 1, or without it).

    Args:
        row: ``{"sample_id": (1,), "agent_a.goal_xy": (1, K, 2), ...}``.
        dims: the store's shapes.
        index: the row's global index in the store, when known.
    """
    one = {k: (v[0] if isinstance(v, np.ndarray) and v.ndim >= 1 else v) for k, v in row.items()}
    provenance: dict[str, Any] = {
        name: _scalar(one[name]) for name in TOP_FIELDS if name in one and name != "sample_id"
    }
    fields = tuple(
        FieldSummary(name, tuple(np.shape(v)), _dtype_name(np.asarray(v)), _summarize_values(np.asarray(v), name))
        for name, v in one.items()
    )
    agents = tuple(_agent_summary(one, role, dims) for role in AGENT_COLUMNS)
    return SampleSummary(index, str(one["sample_id"]), provenance, agents, fields)


def read_sample(store: FeatureStore, sample_id: str | None = None, index: int | None = None) -> dict[str, np.ndarray]:
    """The decoded row of one sample, by id or by global index (exactly one of them).

    Raises:
        ValueError: neither or both given. KeyError: unknown id. IndexError: index out of range.
    """
    if (sample_id is None) == (index is None):
        raise ValueError("give exactly one of a sample id or an index")
    if sample_id is not None:
        return store.read_id(sample_id)
    return store.read_index(int(index))  # type: ignore[arg-type]


def sample_index(store: FeatureStore, sample_id: str) -> int | None:
    """Global row index of ``sample_id`` (scans the id column row group by row group), or None."""
    for ref in store.row_groups():
        ids = store.read_row_group(ref, ["sample_id"]).column("sample_id").to_pylist()
        if sample_id in ids:
            return ref.first_row + ids.index(sample_id)
    return None


# --------------------------------------------------------------------------- errors
@dataclass(frozen=True)
class ErrorGroup:
    """Error-table rows sharing a reason: stage, exception type and message pattern.

    Attributes:
        pattern: the message with the file name, numbers and quoted values replaced by placeholders.
        count: rows in the group. examples: up to :data:`MAX_ERROR_EXAMPLES` distinct source files.
        example_reason: one full message.
    """

    stage: str
    error_type: str
    pattern: str
    count: int
    examples: tuple[str, ...]
    example_reason: str


_QUOTED = re.compile(r"'[^']*'|\"[^\"]*\"")
_NUMBER = re.compile(r"(?<![A-Za-z_])[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_PATHLIKE = re.compile(r"\S+\.(?:csv|parquet|json|tfrecord|xml|pb)(?:#\S*)?")


def reason_pattern(reason: str, source_file: str = "", scene_id: str | None = None) -> str:
    """Group key of an error message: the file, scene id, quoted values and numbers become placeholders.

    >>> reason_pattern("/raw/a/b.csv: agent A has 1 observed points", "a/b.csv")
    '<file>: agent A has <n> observed points'
    """
    text = reason
    if source_file:  # the reason may name it with the raw-dir prefix: the whole path token goes
        text = re.sub(r"[^\s'\"]*" + re.escape(source_file), "<file>", text)
    if scene_id:
        text = text.replace(scene_id, "<scene>")
    text = _PATHLIKE.sub("<file>", text)
    text = _QUOTED.sub("<value>", text)
    text = _NUMBER.sub("<n>", text)
    return text


def group_errors(table: pa.Table) -> list[ErrorGroup]:
    """The error table (``ERROR_SCHEMA``) grouped by reason, largest group first (ties by stage, type, pattern)."""
    groups: dict[tuple[str, str, str], list[tuple[str, str]]] = {}
    cols = {name: table.column(name).to_pylist() for name in table.schema.names}
    for i in range(table.num_rows):
        source = cols["source_file"][i] or ""
        key = (
            str(cols["stage"][i]),
            str(cols["error_type"][i]),
            reason_pattern(str(cols["reason"][i]), source, cols["scene_id"][i]),
        )
        groups.setdefault(key, []).append((source, str(cols["reason"][i])))
    out = []
    for (stage, etype, pattern), rows in groups.items():
        examples = tuple(dict.fromkeys(r[0] for r in rows))[:MAX_ERROR_EXAMPLES]
        out.append(ErrorGroup(stage, etype, pattern, len(rows), examples, rows[0][1]))
    out.sort(key=lambda g: (-g.count, g.stage, g.error_type, g.pattern))
    return out


@dataclass(frozen=True)
class ErrorsReport:
    """The grouped error table of a store, with the manifest's count for comparison."""

    num_errors: int
    manifest_num_errors: int
    groups: tuple[ErrorGroup, ...]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def errors_report(store: FeatureStore) -> ErrorsReport:
    """Read the (small) error table and group it; see :func:`group_errors`."""
    table = store.read_errors()
    return ErrorsReport(table.num_rows, store.manifest.num_errors, tuple(group_errors(table)))


__all__ = [
    "AgentSummary",
    "format_bytes",
    "ErrorGroup",
    "ErrorsReport",
    "FieldSummary",
    "SampleSummary",
    "ShardListing",
    "StoreInfo",
    "errors_report",
    "group_errors",
    "list_shards",
    "read_sample",
    "reason_pattern",
    "sample_index",
    "store_info",
    "summarize_sample",
]

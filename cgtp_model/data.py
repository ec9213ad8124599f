"""Streaming loader: a feature store into fixed-shape tensor batches.

:class:`StoreDataset` is a ``torch.utils.data.IterableDataset`` that yields already-collated
:class:`PairBatch` objects (use it with ``DataLoader(batch_size=None)``):

- the unit of work is one (shard, row group); an epoch's units are permuted with ``(seed, epoch)``
  and dealt round-robin over ``world_size * num_workers`` consumers (distributed rank first, then
  DataLoader worker), so every sample is seen exactly once per epoch over all ranks and workers;
- each unit is read with ``ParquetFile.read_row_group`` (only the columns the model needs) and
  decoded for the whole row group at once with :func:`cgtp_data.store.schema.decode_batch`; lane
  vectors are rebuilt with :func:`~cgtp_data.store.schema.lane_vectors_from_goals`;
- rows are pooled until ``shuffle_buffer`` rows are held, the pool is permuted with a generator
  seeded by ``(seed, epoch, consumer)`` and cut into batches; a short remainder is carried into the
  next pool, and the last one is yielded as a smaller batch (or dropped with ``drop_last``).

All work is vectorised over rows; there is no Python loop over samples.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from torch.utils.data import IterableDataset, get_worker_info

from cgtp_data.errors import SchemaMismatchError, StoreError
from cgtp_data.store.manifest import Manifest, read_manifest
from cgtp_data.store.schema import (
    AGENT_COLUMNS,
    META_DIMS,
    META_SCHEMA_VERSION,
    StoreDims,
    check_schema_version,
    decode_batch,
    lane_vectors_from_goals,
)

logger = logging.getLogger(__name__)

AGENT_READ_FIELDS: Final = (
    "world_to_agent",
    "box_length_width",
    "history_xy",
    "history_valid",
    "future_xy",
    "future_valid",
    "velocity_xy",
    "agent_vectors",
    "agent_vectors_valid",
    "goal_xy",
    "goal_valid",
    "goal_lane_segment_id",
    "goal_lane_flags",
    "goal_target_index",
    "goal_target_offset",
    "lane_fallback",
)
"""Fields of each agent struct the loader reads (track-id strings are skipped for speed)."""

TOP_READ_FIELDS: Final = ("sample_id", "has_future", "is_junction")


@dataclass
class AgentBatch:
    """One agent's side of a batch, every tensor in that agent's own frame (metres, +y = heading).

    Shapes: B samples, O1 = O+1 agent polylines, Tv = T_obs-1 vectors, P lanes, G1 = G-1 lane
    vectors, K = P*G goal candidates.

    Attributes:
        agent_vectors: (B, O1, Tv, F_A) float32; agent_vectors_valid (B, O1, Tv) bool.
        lane_vectors: (B, P, G1, F_L) float32; lane_vectors_valid (B, P, G1) bool.
        goal_xy: (B, K, 2) float32; goal_valid (B, K) bool; goal_lane_segment_id (B, K) int64, or
            (B, 0) when the loader skips lane ids (training).
        history_xy: (B, T_obs, 2) float32; history_valid (B, T_obs) bool.
        future_xy: (B, T_fut, 2) float32; future_valid (B, T_fut) bool.
        velocity_xy: (B, 2) float32, m/s.
        world_to_agent: (B, 3) float64, (origin x, origin y, angle) in world metres / radians.
        box_length_width: (B, 2) float32, metres.
        goal_target_index: (B,) int64, -1 without labels; goal_target_offset (B, 2) float32.
        lane_fallback: (B,) bool.
    """

    agent_vectors: torch.Tensor
    agent_vectors_valid: torch.Tensor
    lane_vectors: torch.Tensor
    lane_vectors_valid: torch.Tensor
    goal_xy: torch.Tensor
    goal_valid: torch.Tensor
    goal_lane_segment_id: torch.Tensor
    history_xy: torch.Tensor
    history_valid: torch.Tensor
    future_xy: torch.Tensor
    future_valid: torch.Tensor
    velocity_xy: torch.Tensor
    world_to_agent: torch.Tensor
    box_length_width: torch.Tensor
    goal_target_index: torch.Tensor
    goal_target_offset: torch.Tensor
    lane_fallback: torch.Tensor

    def to(self, device: torch.device | str, non_blocking: bool = False) -> AgentBatch:
        return AgentBatch(**{f.name: getattr(self, f.name).to(device, non_blocking=non_blocking)
                             for f in fields(self)})

    def pin_memory(self) -> AgentBatch:
        return AgentBatch(**{f.name: getattr(self, f.name).pin_memory() for f in fields(self)})

    @property
    def true_endpoint(self) -> torch.Tensor:
        """(B, 2) float32: the labelled endpoint, candidate ``goal_target_index`` plus its offset."""
        index = self.goal_target_index.clamp(min=0)
        cand = torch.gather(self.goal_xy, 1, index[:, None, None].expand(-1, 1, 2))[:, 0]
        return cand + self.goal_target_offset


@dataclass
class PairBatch:
    """A collated batch of samples (pairs A, B).

    Attributes:
        a, b: the two agents' blocks.
        has_future: (B,) bool, labels present.
        is_junction: (B,) bool (False where the store has no value).
        sample_id: B strings.
    """

    a: AgentBatch
    b: AgentBatch
    has_future: torch.Tensor
    is_junction: torch.Tensor
    sample_id: list[str]

    def __len__(self) -> int:
        return len(self.sample_id)

    def to(self, device: torch.device | str, non_blocking: bool = False) -> PairBatch:
        return PairBatch(self.a.to(device, non_blocking), self.b.to(device, non_blocking),
                         self.has_future.to(device, non_blocking=non_blocking),
                         self.is_junction.to(device, non_blocking=non_blocking), self.sample_id)

    def pin_memory(self) -> PairBatch:
        return PairBatch(self.a.pin_memory(), self.b.pin_memory(), self.has_future.pin_memory(),
                         self.is_junction.pin_memory(), self.sample_id)

    @property
    def labelled(self) -> torch.Tensor:
        """(B,) bool: labels present and both target indices valid."""
        return self.has_future & (self.a.goal_target_index >= 0) & (self.b.goal_target_index >= 0)


# --------------------------------------------------------------------------- store opening
@dataclass(frozen=True)
class StoreInfo:
    """A checked store: its manifest and the (shard path, row group, rows) units it holds."""

    root: Path
    manifest: Manifest
    units: tuple[tuple[str, int, int], ...]

    @property
    def dims(self) -> StoreDims:
        return self.manifest.dims

    @property
    def num_samples(self) -> int:
        return sum(u[2] for u in self.units)


def open_store(store: Path | str) -> StoreInfo:
    """Read and check a store's manifest and every shard's footer.

    Raises:
        StoreError: no manifest, a listed shard missing, or a shard whose dims differ from the manifest.
        SchemaMismatchError: a manifest or shard with a schema version this code does not know.
    """
    root = Path(store)
    manifest = read_manifest(root)
    check_schema_version({META_SCHEMA_VERSION: str(manifest.schema_version).encode()}, str(root / "manifest.json"))
    units: list[tuple[str, int, int]] = []
    for entry in sorted(manifest.shards, key=lambda s: s.path):
        path = root / entry.path
        if not path.is_file():
            raise StoreError(f"{path}: listed in {root / 'manifest.json'} but missing; re-run cgtp-preprocess")
        meta = pq.read_metadata(path)
        schema_meta = meta.schema.to_arrow_schema().metadata
        check_schema_version(schema_meta, str(path))
        raw_dims = (schema_meta or {}).get(META_DIMS)
        if raw_dims is not None and StoreDims.from_json(raw_dims) != manifest.dims:
            raise StoreError(f"{path}: shard dims {raw_dims.decode()} differ from the manifest's {manifest.dims}")
        for rg in range(meta.num_row_groups):
            units.append((str(path), rg, meta.row_group(rg).num_rows))
    if not units:
        raise StoreError(f"{root}: the store holds no samples")
    return StoreInfo(root=root, manifest=manifest, units=tuple(units))


def _read_columns(lane_ids: bool) -> list[str]:
    cols = list(TOP_READ_FIELDS)
    for agent in AGENT_COLUMNS:
        cols.extend(f"{agent}.{name}" for name in AGENT_READ_FIELDS
                    if lane_ids or name != "goal_lane_segment_id")
    return cols


def read_unit(path: str, row_group: int, lane_ids: bool = True) -> dict[str, np.ndarray]:
    """Decode one row group into ``{"agent_a.goal_xy": (n, K, 2), ...}`` numpy arrays.

    ``lane_ids=False`` skips the (K,) int64 lane-segment ids (only the CR metric needs them).
    """
    pf = pq.ParquetFile(path)
    check_schema_version(pf.schema_arrow.metadata, path)
    try:
        table = pf.read_row_group(row_group, columns=_read_columns(lane_ids))
    except (pa.ArrowInvalid, KeyError) as exc:
        raise SchemaMismatchError(f"{path}: row group {row_group} lacks a column the loader needs ({exc})") from exc
    return decode_batch(table)


def pair_type_rows(info: StoreInfo, pair_types: Sequence[str]) -> tuple[StoreInfo, dict[tuple[str, int], np.ndarray]]:
    """Restrict a store to the pairs whose two agents' object types are both in ``pair_types``.

    Reads only the nested ``agent_a.object_type`` / ``agent_b.object_type`` columns of every row group
    (dictionary-encoded strings, a few bytes per row), never the rest of the rows.

    Returns:
        The store with its units' row counts cut to the kept rows (units with none dropped), and for each
        kept unit ``(path, row_group)`` the (n,) int64 row indices to take from it, in store order.

    Raises:
        StoreError: no row of the store passes the filter.
    """
    wanted = pa.array(sorted(set(pair_types)), type=pa.string())
    units: list[tuple[str, int, int]] = []
    keep: dict[tuple[str, int], np.ndarray] = {}
    columns = [f"{agent}.object_type" for agent in AGENT_COLUMNS]
    for path, row_group, _ in info.units:
        table = pq.ParquetFile(path).read_row_group(row_group, columns=columns)
        ok = np.ones(table.num_rows, dtype=bool)
        for agent in AGENT_COLUMNS:
            types = table.column(agent).combine_chunks().field("object_type").cast(pa.string())
            ok &= np.asarray(pc.is_in(types, value_set=wanted).fill_null(False), dtype=bool)
        rows = np.flatnonzero(ok)
        if rows.size:
            units.append((path, row_group, int(rows.size)))
            keep[(path, row_group)] = rows
    if not units:
        raise StoreError(f"{info.root}: no sample has both agents of the types {sorted(set(pair_types))}")
    return StoreInfo(root=info.root, manifest=info.manifest, units=tuple(units)), keep


def _agent_tensors(arrays: dict[str, np.ndarray], agent: str, dims: StoreDims) -> AgentBatch:
    def get(name: str) -> np.ndarray:
        return arrays[f"{agent}.{name}"]

    goal_xy = np.ascontiguousarray(get("goal_xy"), dtype=np.float32)
    goal_valid = np.ascontiguousarray(get("goal_valid"), dtype=bool)
    lanes, lanes_valid = lane_vectors_from_goals(goal_xy, goal_valid, get("goal_lane_flags"), dims)

    def t(x: np.ndarray, dtype: np.dtype | type) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(x, dtype=dtype))

    key = f"{agent}.goal_lane_segment_id"
    lane_ids = t(arrays[key], np.int64) if key in arrays else torch.empty((len(goal_xy), 0), dtype=torch.int64)

    return AgentBatch(
        agent_vectors=t(get("agent_vectors"), np.float32),
        agent_vectors_valid=t(get("agent_vectors_valid"), np.bool_),
        lane_vectors=torch.from_numpy(lanes),
        lane_vectors_valid=torch.from_numpy(lanes_valid),
        goal_xy=torch.from_numpy(goal_xy),
        goal_valid=torch.from_numpy(goal_valid),
        goal_lane_segment_id=lane_ids,
        history_xy=t(get("history_xy"), np.float32),
        history_valid=t(get("history_valid"), np.bool_),
        future_xy=t(get("future_xy"), np.float32),
        future_valid=t(get("future_valid"), np.bool_),
        velocity_xy=t(get("velocity_xy"), np.float32),
        world_to_agent=t(get("world_to_agent"), np.float64),
        box_length_width=t(get("box_length_width"), np.float32),
        goal_target_index=t(get("goal_target_index"), np.int64),
        goal_target_offset=t(get("goal_target_offset"), np.float32),
        lane_fallback=t(get("lane_fallback"), np.bool_),
    )


def collate_arrays(arrays: dict[str, np.ndarray], dims: StoreDims) -> PairBatch:
    """Decoded rows (see :func:`read_unit`) to one :class:`PairBatch`, vectorised over rows.

    Arrays that come zero-copy from Arrow are read-only; the tensors share them (no copy), and
    nothing in the model writes into its inputs.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return _collate(arrays, dims)


def _collate(arrays: dict[str, np.ndarray], dims: StoreDims) -> PairBatch:
    junction = arrays["is_junction"]
    if junction.dtype == object:  # nullable bool column with nulls
        junction = np.array([bool(v) if v is not None else False for v in junction], dtype=bool)
    return PairBatch(
        a=_agent_tensors(arrays, AGENT_COLUMNS[0], dims),
        b=_agent_tensors(arrays, AGENT_COLUMNS[1], dims),
        has_future=torch.from_numpy(np.ascontiguousarray(arrays["has_future"], dtype=bool)),
        is_junction=torch.from_numpy(np.ascontiguousarray(junction, dtype=bool)),
        sample_id=[str(s) for s in arrays["sample_id"]],
    )


def pack_batch(batch: PairBatch) -> PairBatch:
    """The same batch with all tensors as views of one buffer per dtype.

    A DataLoader worker sends every tensor storage through its own shared-memory segment; packing
    cuts that from ~34 storages per batch to 4, which is most of the cost of moving a batch between
    processes.
    """
    tensors: list[tuple[str, str, torch.Tensor]] = []
    for side, block in (("a", batch.a), ("b", batch.b)):
        tensors.extend((side, f.name, getattr(block, f.name)) for f in fields(block))
    tensors.append(("", "has_future", batch.has_future))
    tensors.append(("", "is_junction", batch.is_junction))
    by_dtype: dict[torch.dtype, list[int]] = {}
    for i, (_, _, t) in enumerate(tensors):
        by_dtype.setdefault(t.dtype, []).append(i)
    packed: list[torch.Tensor] = [t for _, _, t in tensors]
    for indices in by_dtype.values():
        flat = torch.cat([tensors[i][2].reshape(-1) for i in indices])
        offset = 0
        for i in indices:
            t = tensors[i][2]
            packed[i] = flat[offset : offset + t.numel()].view(t.shape)
            offset += t.numel()
    values = {(side, name): packed[i] for i, (side, name, _) in enumerate(tensors)}
    a = AgentBatch(**{f.name: values[("a", f.name)] for f in fields(AgentBatch)})
    b = AgentBatch(**{f.name: values[("b", f.name)] for f in fields(AgentBatch)})
    return PairBatch(a, b, values[("", "has_future")], values[("", "is_junction")], batch.sample_id)


def _concat(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if len(parts) == 1:
        return parts[0]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def _take(arrays: dict[str, np.ndarray], index: np.ndarray | slice) -> dict[str, np.ndarray]:
    return {key: value[index] for key, value in arrays.items()}


def _rows(arrays: dict[str, np.ndarray]) -> int:
    return len(arrays["sample_id"])


class StoreDataset(IterableDataset[PairBatch]):
    """Collated batches streamed from one store (see the module docstring).

    Args:
        store: the store directory (holding ``manifest.json``).
        batch_size: rows per yielded batch.
        shuffle: permute unit order and rows (seeded); False keeps store order.
        shuffle_buffer: rows pooled before a within-pool permutation.
        seed: base seed; the epoch (``set_epoch``) and the consumer index are mixed in.
        drop_last: drop each consumer's final short batch.
        rank, world_size: distributed position; ``None`` reads ``torch.distributed`` if initialised.
        limit: read at most this many units (row groups) per epoch, over all consumers (smoke runs).
        lane_ids: also read the goal lane-segment ids (needed by the CR metric, not by training).
        pair_types: keep only the samples whose two agents are of these object types (``vehicle``,
            ``pedestrian``, ``cyclist``, ``other``); None: all. See :func:`pair_type_rows`.
    """

    def __init__(
        self,
        store: Path | str,
        batch_size: int,
        shuffle: bool = True,
        shuffle_buffer: int = 2048,
        seed: int = 0,
        drop_last: bool = False,
        rank: int | None = None,
        world_size: int | None = None,
        limit: int | None = None,
        lane_ids: bool = True,
        pair_types: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.info = open_store(store)
        self._keep_rows: dict[tuple[str, int], np.ndarray] | None = None
        if pair_types:
            self.info, self._keep_rows = pair_type_rows(self.info, pair_types)
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.shuffle_buffer = shuffle_buffer
        self.seed = seed
        self.drop_last = drop_last
        if rank is None or world_size is None:
            rank, world_size = _dist_position()
        self.rank = rank
        self.world_size = world_size
        self.limit = limit
        self.lane_ids = lane_ids
        self.epoch = 0

    @property
    def dims(self) -> StoreDims:
        return self.info.dims

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch whose permutation the next iteration uses."""
        self.epoch = epoch

    def epoch_units(self) -> list[tuple[str, int, int]]:
        """All units of the current epoch in their (seeded) order, before splitting."""
        units = list(self.info.units)
        if self.shuffle:
            rng = np.random.default_rng([self.seed, self.epoch, 0x5EED])
            units = [units[i] for i in rng.permutation(len(units))]
        if self.limit is not None:
            units = units[: self.limit]
        return units

    def consumer_units(self, consumer: int, num_consumers: int) -> list[tuple[str, int, int]]:
        """The units that consumer ``consumer`` of ``num_consumers`` reads this epoch."""
        return self.epoch_units()[consumer::num_consumers]

    def num_rows_for_rank(self) -> int:
        """Samples this rank sees per epoch (all its workers together)."""
        return sum(u[2] for u in self.epoch_units()[self.rank :: self.world_size])

    def __iter__(self) -> Iterator[PairBatch]:
        worker = get_worker_info()
        worker_id, num_workers = (worker.id, worker.num_workers) if worker is not None else (0, 1)
        consumer = self.rank * num_workers + worker_id
        num_consumers = self.world_size * num_workers
        units = self.consumer_units(consumer, num_consumers)
        rng = np.random.default_rng([self.seed, self.epoch, consumer, 0xB0FF])
        for batch in self._batches(units, rng):
            yield pack_batch(batch) if worker is not None else batch

    def _batches(self, units: list[tuple[str, int, int]], rng: np.random.Generator) -> Iterator[PairBatch]:
        pool: list[dict[str, np.ndarray]] = []
        pooled = 0
        for path, row_group, _ in units:
            arrays = read_unit(path, row_group, self.lane_ids)
            if self._keep_rows is not None:
                arrays = _take(arrays, self._keep_rows[(path, row_group)])
            pool.append(arrays)
            pooled += _rows(arrays)
            if pooled >= max(self.shuffle_buffer, self.batch_size):
                rows = _concat(pool)
                if self.shuffle:
                    rows = _take(rows, rng.permutation(_rows(rows)))
                n_full = (_rows(rows) // self.batch_size) * self.batch_size
                for start in range(0, n_full, self.batch_size):
                    yield collate_arrays(_take(rows, slice(start, start + self.batch_size)), self.dims)
                rest = _take(rows, slice(n_full, None))
                pool = [rest] if _rows(rest) else []
                pooled = _rows(rest)
        if pooled:
            rows = _concat(pool)
            if self.shuffle:
                rows = _take(rows, rng.permutation(_rows(rows)))
            for start in range(0, _rows(rows), self.batch_size):
                chunk = _take(rows, slice(start, start + self.batch_size))
                if self.drop_last and _rows(chunk) < self.batch_size:
                    break
                yield collate_arrays(chunk, self.dims)


def _dist_position() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def make_loader(dataset: StoreDataset, num_workers: int = 0, pin_memory: bool = False) -> torch.utils.data.DataLoader:
    """A DataLoader over already-collated batches (``batch_size=None``)."""
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=None,
        num_workers=num_workers,
        pin_memory=pin_memory,
        persistent_workers=False,
        prefetch_factor=4 if num_workers > 0 else None,
    )

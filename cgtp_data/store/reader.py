"""Read a feature store: manifest, shards, row groups, samples. Torch-free.

The streaming unit is the Parquet *row group* (``StoreConfig.rows_per_row_group`` rows): a reader
holds at most one row group of the selected columns in memory at a time. The model's loader
splits the list of :class:`RowGroupRef` across DataLoader workers and distributed ranks, and
the ``cgtp-shards`` CLI lists, shows and validates stores through :class:`FeatureStore`.

Only shards listed in the manifest are read: files still being written (``*.tmp``) and files a
killed run committed without recording them never appear. The store may be a local folder or a
URL (``s3://bucket/st``, ``gs://...``; see ``store/fs.py``): the manifest says what exists, so the
reader never lists a bucket.

Example::

    store = FeatureStore.open("stores/argoverse")
    for ref in store.row_groups():
        batch = store.read_row_group(ref, columns=["sample_id", "agent_a"])
        arrays = decode_batch(batch)          # {"agent_a.goal_xy": (n, K, 2) float32, ...}
"""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from cgtp_data.errors import SchemaMismatchError, StoreError
from cgtp_data.store.errors_table import ERROR_SCHEMA
from cgtp_data.store.fs import StoreRoot, open_root
from cgtp_data.store.manifest import MANIFEST_NAME, Manifest, ShardEntry, read_manifest
from cgtp_data.store.schema import (
    KNOWN_SCHEMA_VERSIONS,
    META_DIMS,
    META_SCHEMA_VERSION,
    StoreDims,
    check_schema_version,
    decode_batch,
    sample_schema,
)

logger = logging.getLogger(__name__)

MAX_OPEN_SHARDS: Final = 4
"""Shards a :class:`FeatureStore` keeps open. An open ``ParquetFile`` holds on to what it has read (about 1.4 MiB
per 2.3 MB shard), so a reader that kept every shard open grew with the store: ``cgtp-shards stats`` of 1,024
shards peaked at 2.0 GB against 0.2 GB for 16 (``benchmarks/README.md``, issue 22)."""
SAMPLE_ID_COLUMN = "sample_id"


@dataclass(frozen=True)
class RowGroupRef:
    """One row group of one shard: the unit readers stream and loaders split.

    Attributes:
        shard: index into ``FeatureStore.shards``. row_group: index inside that file.
        num_rows: rows in it. first_row: global index of its first row in the store.
    """

    shard: int
    row_group: int
    num_rows: int
    first_row: int


class FeatureStore:
    """A feature store opened for reading.

    Args:
        path: the store: a directory holding ``manifest.json``, a URL (``s3://bucket/st``) or a
            :class:`~cgtp_data.store.fs.StoreRoot`.

    Attributes:
        root: where the bytes are. path: the local folder (a ``Path``), or the URL (a ``str``).

    Raises:
        StoreError: no or invalid manifest.
        SchemaMismatchError: a schema version this code does not read.
    """

    def __init__(self, path: Path | str | StoreRoot) -> None:
        self.root = open_root(path)
        self.path: Path | str = self.root.local_path if self.root.is_local else self.root.url
        self.manifest: Manifest = read_manifest(self.root)
        check_schema_version(
            {META_SCHEMA_VERSION: str(self.manifest.schema_version).encode()}, self.root.location(MANIFEST_NAME)
        )
        self._files: OrderedDict[int, pq.ParquetFile] = OrderedDict()  # the last MAX_OPEN_SHARDS opened
        self._row_groups: list[RowGroupRef] | None = None

    @classmethod
    def open(cls, path: Path | str | StoreRoot) -> FeatureStore:
        return cls(path)

    # ----------------------------------------------------------------------------- metadata
    @property
    def dims(self) -> StoreDims:
        return self.manifest.dims

    @property
    def schema(self) -> pa.Schema:
        """The Arrow schema of every shard (with version, dims and config hash metadata)."""
        return sample_schema(self.dims, self.manifest.config_hash)

    @property
    def shards(self) -> list[ShardEntry]:
        """Complete shards, sorted by path (as listed in the manifest)."""
        return sorted(self.manifest.shards, key=lambda s: s.path)

    @property
    def num_samples(self) -> int:
        return self.manifest.num_samples

    def __len__(self) -> int:
        return self.num_samples

    def shard_path(self, shard: int | ShardEntry) -> str:
        """Where a shard is: a local path or a URL (a string either way)."""
        entry = self.shards[shard] if isinstance(shard, int) else shard
        return self.root.location(entry.path)

    def _file(self, shard: int) -> pq.ParquetFile:
        """The open shard ``shard`` (checked once per opening); at most :data:`MAX_OPEN_SHARDS` stay open."""
        if shard in self._files:
            self._files.move_to_end(shard)
        else:
            path = self.shard_path(shard)
            try:
                pf = self.root.parquet_file(self.shards[shard].path)
            except FileNotFoundError as exc:
                raise StoreError(f"{path}: listed in the manifest but missing; run cgtp-shards validate") from exc
            except (OSError, pa.ArrowInvalid) as exc:
                raise StoreError(f"{path}: not a readable Parquet file ({exc})") from exc
            meta = pf.schema_arrow.metadata
            check_schema_version(meta, str(path))
            dims_raw = (meta or {}).get(META_DIMS)
            if dims_raw is not None and StoreDims.from_json(dims_raw) != self.dims:
                raise SchemaMismatchError(
                    f"{path}: dims {dims_raw.decode()} differ from the manifest's {self.dims.to_json()}"
                )
            self._files[shard] = pf
            while len(self._files) > MAX_OPEN_SHARDS:
                self._files.popitem(last=False)
        return self._files[shard]

    def row_groups(self) -> list[RowGroupRef]:
        """Every row group of the store in order (shards by path, then row group index)."""
        if self._row_groups is None:
            refs: list[RowGroupRef] = []
            first = 0
            for i in range(len(self.shards)):
                meta = self._file(i).metadata
                for g in range(meta.num_row_groups):
                    n = meta.row_group(g).num_rows
                    refs.append(RowGroupRef(shard=i, row_group=g, num_rows=n, first_row=first))
                    first += n
            self._row_groups = refs
        return self._row_groups

    # ----------------------------------------------------------------------------- reading
    def read_row_group(self, ref: RowGroupRef, columns: Sequence[str] | None = None) -> pa.Table:
        """One row group as a table (``columns``: top-level names, or all)."""
        return self._file(ref.shard).read_row_group(ref.row_group, columns=list(columns) if columns else None)

    def iter_batches(
        self, columns: Sequence[str] | None = None, refs: Sequence[RowGroupRef] | None = None
    ) -> Iterator[pa.RecordBatch]:
        """Stream record batches, one per row group (bounded memory: one row group at a time).

        Args:
            columns: top-level column names to read (default all).
            refs: the row groups to read, e.g. this worker's share (default all, in order).
        """
        for ref in self.row_groups() if refs is None else refs:
            table = self.read_row_group(ref, columns)
            yield from table.combine_chunks().to_batches(max_chunksize=max(ref.num_rows, 1))

    def iter_decoded(
        self, columns: Sequence[str] | None = None, refs: Sequence[RowGroupRef] | None = None
    ) -> Iterator[dict[str, np.ndarray]]:
        """As :meth:`iter_batches`, decoded by :func:`decode_batch` into ``{column.field: (n, ...)}`` arrays."""
        for batch in self.iter_batches(columns, refs):
            yield decode_batch(batch)

    def read_index(self, index: int, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The sample at global row ``index`` (0 .. len-1), decoded; arrays keep a leading axis of 1.

        Raises:
            IndexError: out of range.
        """
        n = self.num_samples
        if not -n <= index < n:
            raise IndexError(f"sample index {index} out of range for a store of {n} samples")
        index %= n
        for ref in self.row_groups():
            if ref.first_row <= index < ref.first_row + ref.num_rows:
                table = self.read_row_group(ref, columns).slice(index - ref.first_row, 1)
                return decode_batch(table)
        raise StoreError(f"{self.path}: row {index} not found although the manifest counts {n} rows")

    def read_id(self, sample_id: str, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The sample with this ``sample_id``, decoded (leading axis of 1).

        Scans the ``sample_id`` column row group by row group.

        Raises:
            KeyError: no such sample.
        """
        for ref in self.row_groups():
            ids = self.read_row_group(ref, [SAMPLE_ID_COLUMN]).column(SAMPLE_ID_COLUMN)
            hits = pc.index(ids, sample_id).as_py()
            if hits is not None and hits >= 0:
                return decode_batch(self.read_row_group(ref, columns).slice(hits, 1))
        raise KeyError(f"{self.path}: no sample with id {sample_id!r}")

    def sample_ids(self) -> list[str]:
        """Every sample id, in store order."""
        out: list[str] = []
        for ref in self.row_groups():
            out.extend(self.read_row_group(ref, [SAMPLE_ID_COLUMN]).column(SAMPLE_ID_COLUMN).to_pylist())
        return out

    def read_errors(self) -> pa.Table:
        """The whole error table (file, key, stage, error type, reason, scene id); small by nature."""
        tables = [self.root.parquet_file(e.path).read()
                  for e in sorted(self.manifest.error_shards, key=lambda e: e.path)]
        if not tables:
            return ERROR_SCHEMA.empty_table()
        return pa.concat_tables(tables).cast(ERROR_SCHEMA)

    # ----------------------------------------------------------------------------- checks
    def verify(self, checksums: bool = True) -> list[str]:
        """Check every listed file against the manifest; returns problems (empty when the store is sound).

        Checks existence, size, row count, row groups, schema version and (optionally) sha256.
        """
        problems: list[str] = []
        for entry in [*self.manifest.shards, *self.manifest.error_shards]:
            if not self.root.is_file(entry.path):
                problems.append(f"{entry.path}: missing")
                continue
            size = self.root.size(entry.path)
            if size != entry.num_bytes:
                problems.append(f"{entry.path}: {size} bytes, manifest says {entry.num_bytes}")
            try:
                pf = self.root.parquet_file(entry.path)
            except (OSError, pa.ArrowInvalid) as exc:
                problems.append(f"{entry.path}: unreadable ({exc})")
                continue
            if pf.metadata.num_rows != entry.num_rows:
                problems.append(f"{entry.path}: {pf.metadata.num_rows} rows, manifest says {entry.num_rows}")
            if pf.metadata.num_row_groups != entry.num_row_groups:
                problems.append(
                    f"{entry.path}: {pf.metadata.num_row_groups} row groups, manifest says {entry.num_row_groups}"
                )
            if entry in self.manifest.shards:
                try:
                    check_schema_version(pf.schema_arrow.metadata, entry.path)
                except SchemaMismatchError as exc:
                    problems.append(str(exc))
            if checksums and self.root.sha256(entry.path) != entry.sha256:
                problems.append(f"{entry.path}: sha256 differs from the manifest")
        return problems

    def content_hash(self) -> str:
        """sha256 over the samples' content, independent of shard layout, row order and worker count.

        Each row is hashed over its decoded arrays (column order of the schema); the row digests are
        sorted by ``sample_id`` and hashed together.
        """
        rows: list[tuple[str, str]] = []
        for arrays in self.iter_decoded():
            keys = sorted(arrays)
            ids = arrays[SAMPLE_ID_COLUMN]
            for i in range(len(ids)):
                h = hashlib.sha256()
                for key in keys:
                    value = arrays[key][i]
                    h.update(key.encode())
                    if isinstance(value, np.ndarray) and value.dtype != object:
                        h.update(np.ascontiguousarray(value).tobytes())
                    else:
                        h.update(repr(value.tolist() if isinstance(value, np.ndarray) else value).encode())
                rows.append((str(ids[i]), h.hexdigest()))
        rows.sort()
        total = hashlib.sha256()
        for sample_id, digest in rows:
            total.update(f"{sample_id}:{digest}\n".encode())
        return total.hexdigest()


def open_store(path: Path | str | StoreRoot) -> FeatureStore:
    """Open a feature store for reading (see :class:`FeatureStore`)."""
    return FeatureStore(path)


__all__ = ["KNOWN_SCHEMA_VERSIONS", "FeatureStore", "RowGroupRef", "open_store"]

"""The preprocessing pipeline: scene sources -> per-scene function -> shard writers -> a store.

Data flow::

    adapter.list_sources()  (sorted)  ->  chunks of contiguous sources (deterministic, not tied to -j)
        -> executor.map(run_chunk, chunks)        (serial, joblib; Dask later: same picklable task)
             per chunk, inside a worker:
               adapter (built once per worker, its maps cached) ->
               process_source(): load_scene + build_sample -> Sample | ErrorRecord   (pure)
               -> ShardWriter  shards/<split>-c<chunk>-<seq>.parquet
               -> ErrorTableWriter  errors/errors-c<chunk>-<seq>.parquet
               -> journal  progress/c<chunk>.json  (committed with each shard) -> manifest.json

Determinism: a chunk is a fixed slice of the sorted source list, and shard names depend only on
the chunk and a per-chunk sequence number, so the store has the same files with the same rows
whatever the number of workers or the scheduling.

Resume: a chunk's journal lists the source keys whose samples (or error rows) are inside
committed files, and those files. It is rewritten (atomically) right after each shard is renamed
into place. A rerun skips journalled sources, deletes files of the chunk that the journal does not
name (a shard renamed just before a kill), and continues the sequence: no duplicates, no gaps.
The manifest is rebuilt from all journals under a file lock after every commit, so it always
lists exactly the complete shards.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import os
import resource
import shutil
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final, Protocol, TypeVar

import cgtp_data
from cgtp_data.config import FeatureConfig, PreprocessConfig
from cgtp_data.datasets.base import AdapterOptions, DatasetAdapter, SceneSource, adapter_class
from cgtp_data.errors import (
    CgtpError,
    ConfigError,
    ConfigMismatchError,
    FeatureError,
    MapFormatError,
    MissingMapError,
    SceneError,
    SceneFailure,
    SchemaMismatchError,
    Stage,
    StoreError,
)
from cgtp_data.scene import DatasetName, Scene
from cgtp_data.store.manifest import (
    ERRORS_DIR,
    MANIFEST_NAME,
    PROGRESS_DIR,
    SHARDS_DIR,
    Manifest,
    ShardEntry,
    new_manifest,
    read_manifest,
    write_manifest,
)
from cgtp_data.store.schema import Sample, StoreDims, sample_schema, samples_to_record_batch
from cgtp_data.store.writer import TMP_SUFFIX, ErrorRecord, ErrorTableWriter, ShardWriter

logger = logging.getLogger(__name__)

Featurize = Callable[[Scene, FeatureConfig], Sample]
"""The per-scene feature function: ``cgtp_data.features.sample.build_sample`` by default."""

TARGET_CHUNKS: Final = 16
"""A store is cut into at least this many chunks (when it has enough sources), for parallelism."""
MIN_CHUNK_SOURCES: Final = 64
"""Smallest chunk, so tiny stores do not become many tiny shards."""
LIVE_INTERVAL_S: Final = 0.5
"""How often a worker publishes its progress count for the parent's progress bar."""
LOCK_NAME: Final = ".lock"

T = TypeVar("T")
R = TypeVar("R")


# ============================================================================ executors
class Executor(Protocol):
    """Runs a picklable, pure function over work items; results come back in any order."""

    @property
    def num_workers(self) -> int: ...

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]: ...


class SerialExecutor:
    """Everything in the calling process (debugging, tests, ``-j 1``)."""

    num_workers = 1

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        for item in items:
            yield fn(item)


class JoblibExecutor:
    """Worker processes through joblib's loky backend; items are dispatched one at a time."""

    def __init__(self, n_jobs: int) -> None:
        if n_jobs < 1:
            raise ValueError(f"n_jobs must be >= 1, got {n_jobs}")
        self._n_jobs = n_jobs

    @property
    def num_workers(self) -> int:
        return self._n_jobs

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=self._n_jobs, backend="loky", batch_size=1, return_as="generator_unordered")
        yield from parallel(delayed(fn)(item) for item in items)


def make_executor(num_workers: int) -> Executor:
    """Serial for 1 worker, joblib otherwise."""
    return SerialExecutor() if num_workers <= 1 else JoblibExecutor(num_workers)


# ============================================================================ the per-scene function
def _failure(source: SceneSource, stage: Stage, exc: BaseException, scene_id: str | None = None) -> ErrorRecord:
    reason = str(exc) or type(exc).__name__
    if source.relative not in reason:
        reason = f"{source.key}: {reason}"
    return ErrorRecord(
        source_file=source.relative,
        source_key=source.key,
        stage=stage.value,
        error_type=type(exc).__name__,
        reason=reason,
        scene_id=scene_id,
    )


def _load_stage(exc: CgtpError) -> Stage:
    if isinstance(exc, SceneFailure):
        return exc.stage
    if isinstance(exc, MissingMapError | MapFormatError):
        return Stage.MAP
    if isinstance(exc, SceneError):
        return Stage.SCENE
    if isinstance(exc, FeatureError):
        return Stage.FEATURES
    return Stage.READ


def process_source(
    adapter: DatasetAdapter, source: SceneSource, features: FeatureConfig, featurize: Featurize
) -> Sample | ErrorRecord:
    """One scene source to one sample, or to the error record saying why not. Never raises for bad data.

    Known failures (the ``cgtp_data.errors`` classes) are recorded with their stage. Any other
    exception is a bug in an adapter or the features: it is recorded too (stage of the step that
    raised, the class name as error type) and logged with its traceback, so one bad scene never
    ends a long run. ``MemoryError`` and non-``Exception`` errors propagate.
    """
    try:
        scene = adapter.load_scene(source)
    except CgtpError as exc:
        return _failure(source, _load_stage(exc), exc)
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - recorded in the error table, with the traceback logged
        logger.warning("unexpected error reading %s:\n%s", source.key, traceback.format_exc())
        return _failure(source, Stage.READ, exc)
    try:
        return featurize(scene, features)
    except CgtpError as exc:
        stage = exc.stage if isinstance(exc, SceneFailure) else (
            Stage.SCENE if isinstance(exc, SceneError) else Stage.FEATURES
        )
        if isinstance(exc, MissingMapError | MapFormatError):
            stage = Stage.MAP
        return _failure(source, stage, exc, scene.scene_id)
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - recorded in the error table, with the traceback logged
        logger.warning("unexpected error featurizing %s:\n%s", source.key, traceback.format_exc())
        return _failure(source, Stage.FEATURES, exc, scene.scene_id)


def failure_category(stage: str, error_type: str) -> str:
    """The key errors are counted under in summaries: ``"<stage>: <ErrorType>"``."""
    return f"{stage}: {error_type}"


# ============================================================================ store layout helpers
def shard_name(split: str, chunk: int, seq: int) -> str:
    """Relative path of a sample shard: ``shards/<split>-c<chunk:05d>-<seq:04d>.parquet``."""
    return f"{SHARDS_DIR}/{split}-c{chunk:05d}-{seq:04d}.parquet"


def error_shard_name(chunk: int, seq: int) -> str:
    """Relative path of an error-table file: ``errors/errors-c<chunk:05d>-<seq:04d>.parquet``."""
    return f"{ERRORS_DIR}/errors-c{chunk:05d}-{seq:04d}.parquet"


def journal_name(chunk: int) -> str:
    return f"{PROGRESS_DIR}/c{chunk:05d}.json"


def live_name(chunk: int) -> str:
    return f"{PROGRESS_DIR}/c{chunk:05d}.live"


def chunk_size_for(num_sources: int, rows_per_shard: int) -> int:
    """Sources per chunk: a function of the source count and the config only (never of -j)."""
    return max(MIN_CHUNK_SOURCES, min(math.ceil(num_sources / TARGET_CHUNKS), rows_per_shard))


def plan_chunks(sources: Sequence[SceneSource], rows_per_shard: int) -> list[tuple[SceneSource, ...]]:
    """Contiguous chunks of the (already sorted) sources."""
    size = chunk_size_for(len(sources), rows_per_shard)
    return [tuple(sources[i : i + size]) for i in range(0, len(sources), size)]


def _sources_digest(sources: Sequence[SceneSource]) -> str:
    import hashlib

    h = hashlib.sha256()
    for s in sources:
        h.update(s.key.encode())
        h.update(b"\n")
    return h.hexdigest()[:16]


def _atomic_write_text(path: Path, text: str, fsync: bool = True) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}{TMP_SUFFIX}")
    with open(tmp, "w") as fh:
        fh.write(text)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


@contextlib.contextmanager
def _store_lock(store: Path) -> Iterator[None]:
    """Exclusive advisory lock on the store (serialises manifest rewrites across worker processes)."""
    path = store / PROGRESS_DIR / LOCK_NAME
    with open(path, "a") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


# ============================================================================ journals
@dataclass
class Journal:
    """Per-chunk resume record, ``progress/c<chunk>.json``; see the module docstring.

    Attributes:
        chunk: chunk index. config_hash: the store's config hash.
        sources_digest: hash of the chunk's source keys (a different source list refuses to resume).
        num_sources: sources in the chunk. done_keys: sources whose rows are in committed files.
        shards / error_shards: committed files of this chunk, in sequence order.
        failures: error counts by :func:`failure_category`. complete: every source is done.
    """

    chunk: int
    config_hash: str
    sources_digest: str
    num_sources: int
    done_keys: list[str] = field(default_factory=list)
    shards: list[ShardEntry] = field(default_factory=list)
    error_shards: list[ShardEntry] = field(default_factory=list)
    failures: dict[str, int] = field(default_factory=dict)
    complete: bool = False

    @property
    def num_samples(self) -> int:
        return sum(s.num_rows for s in self.shards)

    @property
    def num_errors(self) -> int:
        return sum(s.num_rows for s in self.error_shards)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str) -> Journal:
        try:
            data = json.loads(text)
            data["shards"] = [ShardEntry(**s) for s in data["shards"]]
            data["error_shards"] = [ShardEntry(**s) for s in data["error_shards"]]
            return cls(**data)
        except (ValueError, KeyError, TypeError) as exc:
            raise StoreError(f"{where}: corrupt resume journal ({exc}); rerun with --overwrite") from exc


def read_journal(store: Path, chunk: int) -> Journal | None:
    path = store / journal_name(chunk)
    try:
        return Journal.from_json(path.read_text(), str(path))
    except FileNotFoundError:
        return None


def read_journals(store: Path) -> list[Journal]:
    """Every committed journal of the store, by chunk."""
    out = []
    for path in sorted((store / PROGRESS_DIR).glob("c*.json")):
        out.append(Journal.from_json(path.read_text(), str(path)))
    return sorted(out, key=lambda j: j.chunk)


def refresh_manifest(store: Path, complete: bool | None = None) -> Manifest:
    """Rebuild the manifest's shard lists and counts from the journals, atomically, under the store lock."""
    with _store_lock(store):
        manifest = read_manifest(store)
        journals = read_journals(store)
        manifest.shards = sorted((s for j in journals for s in j.shards), key=lambda s: s.path)
        manifest.error_shards = sorted((s for j in journals for s in j.error_shards), key=lambda s: s.path)
        manifest.num_errors = sum(j.num_errors for j in journals)
        manifest.updated_utc = _utc_now()
        if complete is not None:
            manifest.complete = complete
        write_manifest(store, manifest)
        return manifest


# ============================================================================ the chunk task
@dataclass(frozen=True)
class ChunkTask:
    """One unit of work: a chunk of sources into its own shards. Picklable; runs anywhere the store is.

    Attributes:
        store: store directory. chunk: chunk index. sources: the chunk's sources, sorted.
        config: the whole preprocessing config. config_hash: its hash with the code version.
        adapter_cls / adapter_options: how a worker builds (once) its dataset adapter.
        featurize: the per-scene feature function (None: ``build_sample``).
    """

    store: Path
    chunk: int
    sources: tuple[SceneSource, ...]
    config: PreprocessConfig
    config_hash: str
    adapter_cls: type[DatasetAdapter]
    adapter_options: AdapterOptions
    featurize: Featurize | None = None


@dataclass(frozen=True)
class ChunkResult:
    """What one chunk task did in this run.

    Attributes:
        chunk: index. skipped: sources already done by an earlier run. processed: sources handled now.
        samples / errors: rows written now. failures: this run's errors by category.
        elapsed_s: wall time of the task. pid: worker process. peak_rss_bytes: that worker's peak RSS so far.
    """

    chunk: int
    skipped: int
    processed: int
    samples: int
    errors: int
    failures: dict[str, int]
    elapsed_s: float
    pid: int
    peak_rss_bytes: int


_WORKER_ADAPTER: dict[tuple[str, AdapterOptions], DatasetAdapter] = {}


def worker_adapter(cls: type[DatasetAdapter], options: AdapterOptions) -> DatasetAdapter:
    """The adapter of this worker process, built once (its maps parsed once) and reused by every chunk."""
    key = (f"{cls.__module__}.{cls.__qualname__}", options)
    adapter = _WORKER_ADAPTER.get(key)
    if adapter is None:
        _WORKER_ADAPTER.clear()  # one adapter per worker: drop another run's maps
        adapter = cls(options)
        _WORKER_ADAPTER[key] = adapter
    return adapter


def _default_featurize() -> Featurize:
    from cgtp_data.features.sample import build_sample

    return build_sample


def _peak_rss_bytes() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # Linux reports KiB


def _remove_orphans(store: Path, journal: Journal, split: str) -> None:
    """Delete this chunk's files the journal does not name (renamed just before a kill, or ``.tmp``)."""
    known = {s.path for s in journal.shards} | {s.path for s in journal.error_shards}
    patterns = [
        (store / SHARDS_DIR, f"{split}-c{journal.chunk:05d}-*"),
        (store / ERRORS_DIR, f"errors-c{journal.chunk:05d}-*"),
    ]
    for folder, pattern in patterns:
        for path in sorted(folder.glob(pattern)):
            rel = f"{folder.name}/{path.name}"
            if rel not in known:
                logger.info("removing %s: not in the resume journal of chunk %d", rel, journal.chunk)
                path.unlink(missing_ok=True)


class _ChunkRun:
    """State of one chunk while it runs inside a worker."""

    def __init__(self, task: ChunkTask) -> None:
        self.task = task
        self.store = Path(task.store)
        cfg = task.config
        self.split = cfg.split
        digest = _sources_digest(task.sources)
        journal = read_journal(self.store, task.chunk)
        if journal is None:
            journal = Journal(task.chunk, task.config_hash, digest, len(task.sources))
        elif journal.config_hash != task.config_hash or journal.sources_digest != digest:
            raise ConfigMismatchError(
                f"{self.store / journal_name(task.chunk)}: written by another config or source list"
                f" (config {journal.config_hash}, this run {task.config_hash}); rerun with --overwrite"
            )
        self.journal = journal
        self.uncommitted_keys: list[str] = []
        self.run_failures: Counter[str] = Counter()
        self.run_samples = 0
        self.run_errors = 0
        self._last_live = 0.0

    def commit(self, entry: ShardEntry | None, errors: ErrorTableWriter, complete: bool) -> None:
        """Record a committed shard (and flush pending errors with it) in the journal, then the manifest."""
        error_entry = errors.flush()
        if entry is not None:
            self.journal.shards.append(entry)
        if error_entry is not None:
            self.journal.error_shards.append(error_entry)
        self.journal.done_keys.extend(self.uncommitted_keys)
        self.uncommitted_keys = []
        self.journal.complete = complete
        _atomic_write_text(self.store / journal_name(self.task.chunk), self.journal.to_json())
        refresh_manifest(self.store)

    def record_error(self, errors: ErrorTableWriter, record: ErrorRecord) -> None:
        errors.write(record)
        category = failure_category(record.stage, record.error_type)
        self.run_errors += 1
        self.run_failures[category] += 1
        self.journal.failures[category] = self.journal.failures.get(category, 0) + 1

    def publish_live(self, count: int, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_live >= LIVE_INTERVAL_S:
            _atomic_write_text(self.store / live_name(self.task.chunk), str(count), fsync=False)
            self._last_live = now


def _write_samples(writer: ShardWriter, errors: ErrorTableWriter, run: _ChunkRun, samples: list[Sample],
                   sources: dict[str, SceneSource]) -> None:
    """Write buffered samples; a sample that does not fit the schema becomes a ``write``-stage error."""
    if not samples:
        return
    try:
        batch = samples_to_record_batch(samples, writer.schema)
    except SchemaMismatchError:
        good = []
        for sample in samples:
            try:
                samples_to_record_batch([sample], writer.schema)
            except SchemaMismatchError as exc:
                run.record_error(errors, _failure(sources[sample.sample_id], Stage.WRITE, exc, sample.scene_id))
                run.run_samples -= 1
            else:
                good.append(sample)
        if not good:
            return
        batch = samples_to_record_batch(good, writer.schema)
    writer.write_batch(batch)


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Process one chunk: skip journalled sources, write the rest into the chunk's shards, journal each commit.

    Memory: at most one row group of samples is buffered. Runs in a worker process (or serially).
    """
    start = time.perf_counter()
    run = _ChunkRun(task)
    journal = run.journal
    store_cfg = task.config.store
    skipped = len(journal.done_keys)
    if journal.complete:
        run.publish_live(journal.num_sources, force=True)
        return ChunkResult(task.chunk, skipped, 0, 0, 0, {}, time.perf_counter() - start, os.getpid(),
                           _peak_rss_bytes())
    _remove_orphans(run.store, journal, run.split)
    done = set(journal.done_keys)
    todo = [s for s in task.sources if s.key not in done]
    adapter = worker_adapter(task.adapter_cls, task.adapter_options)
    featurize = task.featurize or _default_featurize()
    schema = sample_schema(_dims(task.config.features), task.config_hash)
    errors = ErrorTableWriter(run.store, lambda seq: error_shard_name(task.chunk, seq),
                              first_seq=len(journal.error_shards), store=store_cfg)
    # The journal commit happens inside the writer's roll, i.e. right after each shard's rename.
    writer = ShardWriter(
        run.store,
        lambda seq: shard_name(run.split, task.chunk, seq),
        schema,
        store_cfg,
        first_seq=len(journal.shards),
        on_shard_closed=lambda entry: run.commit(entry, errors, complete=False),
    )
    buffer: list[Sample] = []
    by_id: dict[str, SceneSource] = {}
    processed = 0
    with writer:
        for source in todo:
            result = process_source(adapter, source, task.config.features, featurize)
            processed += 1
            run.uncommitted_keys.append(source.key)
            if isinstance(result, ErrorRecord):
                run.record_error(errors, result)
            else:
                buffer.append(result)
                by_id[result.sample_id] = source
                run.run_samples += 1
            # Flush at a row group, or exactly at the shard bound, so a batch never straddles two
            # shards: a commit then covers exactly the keys processed so far.
            room = store_cfg.rows_per_shard - writer.pending_rows
            if len(buffer) >= min(store_cfg.rows_per_row_group, room):
                _write_samples(writer, errors, run, buffer, by_id)
                buffer, by_id = [], {}
            run.publish_live(skipped + processed)
        _write_samples(writer, errors, run, buffer, by_id)
    # The writer's exit committed the last, shorter shard (journalled without ``complete``).
    run.commit(None, errors, complete=True)
    run.publish_live(skipped + processed, force=True)
    return ChunkResult(
        chunk=task.chunk,
        skipped=skipped,
        processed=processed,
        samples=run.run_samples,
        errors=run.run_errors,
        failures=dict(run.run_failures),
        elapsed_s=time.perf_counter() - start,
        pid=os.getpid(),
        peak_rss_bytes=_peak_rss_bytes(),
    )


def _dims(features: FeatureConfig) -> StoreDims:
    return features.store_dims()


# ============================================================================ the run
@dataclass(frozen=True)
class PreprocessRequest:
    """Everything one preprocessing run needs (what ``cgtp-preprocess`` parses its flags into).

    Attributes:
        config: the preprocessing config (dataset, split, features, store).
        raw_dir: dataset root. map_dir: map folder (None: the adapter's default).
        out: the store directory.
        num_workers: ``-j``. limit: process only the first N sorted sources.
        overwrite: replace a store written with another config (or source list).
        progress: show a tqdm progress bar on stderr.
        adapter_cls: override the registry's adapter (tests, custom datasets).
        featurize: override the feature function (tests).
    """

    config: PreprocessConfig
    raw_dir: Path
    out: Path
    map_dir: Path | None = None
    num_workers: int = 1
    limit: int | None = None
    overwrite: bool = False
    progress: bool = False
    adapter_cls: type[DatasetAdapter] | None = None
    featurize: Featurize | None = None


@dataclass(frozen=True)
class PreprocessSummary:
    """What a run did and where things went.

    Attributes:
        store: the store directory. manifest_path / errors_dir: where the manifest and error table are.
        dataset, split, config_hash: what was processed.
        num_sources: sources in the store's plan. skipped: done by an earlier run. processed: handled now.
        samples_run / errors_run: rows written now. samples / errors: totals in the store.
        failures: store-wide errors by category (``"<stage>: <ErrorType>"``).
        elapsed_s: wall time of this run. scenes_per_s: processed / elapsed. num_workers: -j.
        store_bytes: bytes of sample shards. bytes_per_sample: store_bytes / samples.
        peak_rss_bytes: largest peak RSS seen among workers. complete: every source is done.
    """

    store: Path
    manifest_path: Path
    errors_dir: Path
    dataset: str
    split: str
    config_hash: str
    num_sources: int
    skipped: int
    processed: int
    samples_run: int
    errors_run: int
    samples: int
    errors: int
    failures: dict[str, int]
    elapsed_s: float
    num_workers: int
    store_bytes: int
    peak_rss_bytes: int
    complete: bool

    @property
    def scenes_per_s(self) -> float:
        return self.processed / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def scenes_per_s_per_worker(self) -> float:
        return self.scenes_per_s / max(self.num_workers, 1)

    @property
    def bytes_per_sample(self) -> float:
        return self.store_bytes / self.samples if self.samples else 0.0

    def format(self) -> str:
        """The one-screen text summary the CLI prints."""
        mib = self.store_bytes / (1 << 20)
        lines = [
            f"cgtp-preprocess: {self.dataset}/{self.split} -> {self.store}",
            f"  scenes      {self.num_sources} in plan: {self.processed} processed now, "
            f"{self.skipped} already done (resumed){'' if self.complete else ', INCOMPLETE'}",
            f"  samples     {self.samples} in store ({self.samples_run} written now)",
            f"  failures    {self.errors} in store ({self.errors_run} now)",
        ]
        for category, count in sorted(self.failures.items(), key=lambda kv: (-kv[1], kv[0])):
            lines.append(f"    {count:6d}  {category}")
        lines += [
            f"  throughput  {self.scenes_per_s:.1f} scenes/s on {self.num_workers} worker(s)"
            f" ({self.scenes_per_s_per_worker:.1f} per worker), {self.elapsed_s:.1f} s",
            f"  store       {mib:.2f} MiB in shards, {self.bytes_per_sample / 1000:.1f} kB/sample",
            f"  peak RSS    {self.peak_rss_bytes / (1 << 20):.0f} MiB per worker (max)",
            f"  manifest    {self.manifest_path}",
            f"  errors      {self.errors_dir} (config {self.config_hash})",
        ]
        return "\n".join(lines)


def _is_store_dir(out: Path) -> bool:
    return (out / MANIFEST_NAME).is_file()


def wipe_store(out: Path) -> None:
    """Delete a store's manifest, shards, errors and journals (nothing else in the folder).

    Raises:
        StoreError: the folder holds other files but no manifest (not a store: refuse to delete).
    """
    if not out.exists():
        return
    ours = {MANIFEST_NAME, SHARDS_DIR, ERRORS_DIR, PROGRESS_DIR}
    others = sorted(p.name for p in out.iterdir() if p.name not in ours and not p.name.endswith(TMP_SUFFIX))
    if not _is_store_dir(out) and others:
        raise StoreError(f"{out}: not a CGTP store (no {MANIFEST_NAME}) and not empty ({others[:3]}); refusing to "
                         "overwrite it, choose another --out")
    for name in (SHARDS_DIR, ERRORS_DIR, PROGRESS_DIR):
        shutil.rmtree(out / name, ignore_errors=True)
    (out / MANIFEST_NAME).unlink(missing_ok=True)


def prepare_store(out: Path, config: PreprocessConfig, config_hash: str, num_sources: int,
                  overwrite: bool) -> Manifest:
    """Create the store, or check that an existing one may be resumed with this config.

    Raises:
        ConfigMismatchError: an existing store has another config hash, dataset, split or source count,
            and ``overwrite`` is False.
        StoreError: ``out`` is a non-empty folder that is not a store.
    """
    out = Path(out)
    if _is_store_dir(out):
        existing = read_manifest(out)
        mismatch = []
        if existing.config_hash != config_hash:
            mismatch.append(f"config hash {existing.config_hash} (this run {config_hash})")
        if existing.dataset != config.dataset or existing.split != config.split:
            mismatch.append(f"dataset/split {existing.dataset}/{existing.split} (this run {config.dataset}/"
                            f"{config.split})")
        if existing.source_count != num_sources:
            mismatch.append(f"{existing.source_count} sources (this run lists {num_sources}; --limit or raw dir "
                            "changed?)")
        if mismatch and not overwrite:
            raise ConfigMismatchError(
                f"{out / MANIFEST_NAME}: the store was written with " + "; ".join(mismatch)
                + ". Refusing to mix; rerun with --overwrite to replace it, or choose another --out"
            )
        if not mismatch:
            return existing
        logger.info("overwriting %s (%s)", out, "; ".join(mismatch))
    if out.exists() and any(out.iterdir()):
        wipe_store(out)  # raises unless the folder is a store or only holds a store's leftovers
    for name in (SHARDS_DIR, ERRORS_DIR, PROGRESS_DIR):
        (out / name).mkdir(parents=True, exist_ok=True)
    manifest = new_manifest(config.dataset, config.split, config_hash, cgtp_data.__version__, config.to_dict(),
                            _dims(config.features))
    manifest.created_utc = manifest.updated_utc = _utc_now()
    manifest.source_count = num_sources
    write_manifest(out, manifest)
    return manifest


def resolve_input_dirs(dataset: DatasetName, raw_dir: Path | None, map_dir: Path | None) -> tuple[Path, Path | None]:
    """The data and map folders of a run; with no ``raw_dir``, the built-in synthetic sample.

    The built-in sample (``cgtp_data.sample_data.builtin_sample_dir()``) is in the Argoverse 1 layout:
    ``<sample>/data/*.csv`` and ``<sample>/map/``. ``argoverse`` reads it with the Argoverse 1
    adapter (``raw_dir = <sample>/data``), ``synthetic`` with the synthetic adapter (``raw_dir =
    <sample>``, where its sidecar table lives). An explicit ``map_dir`` always wins.

    Raises:
        ConfigError: no ``raw_dir`` for a dataset without a built-in sample.
    """
    if raw_dir is not None:
        return Path(raw_dir), Path(map_dir) if map_dir is not None else None
    if dataset not in (DatasetName.ARGOVERSE, DatasetName.SYNTHETIC):
        raise ConfigError(
            f"--raw-dir is required for --dataset {dataset.value}: the built-in sample is synthetic scenes in the "
            "Argoverse 1 layout (use --dataset argoverse or synthetic without --raw-dir)"
        )
    from cgtp_data.sample_data import builtin_sample_dir

    sample = builtin_sample_dir()
    data = sample / "data" if dataset is DatasetName.ARGOVERSE else sample
    return data, Path(map_dir) if map_dir is not None else sample / "map"


def list_sources(adapter: DatasetAdapter, limit: int | None) -> list[SceneSource]:
    """The adapter's sources sorted by key, cut to ``limit``."""
    sources = sorted(adapter.list_sources(), key=lambda s: s.key)
    keys = [s.key for s in sources]
    if len(set(keys)) != len(keys):
        raise StoreError("the adapter listed the same source key twice; cannot make unique sample ids")
    return sources if limit is None else sources[: max(limit, 0)]


class _ProgressMonitor:
    """Polls the chunks' live counters and drives a tqdm bar (scenes, scenes/s)."""

    def __init__(self, store: Path, chunks: Sequence[int], total: int, enabled: bool, initial: int) -> None:
        self.store, self.chunks, self.enabled = store, list(chunks), enabled
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bar: Any = None
        self._initial = initial
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=total, initial=initial, unit="scene", desc="preprocess", dynamic_ncols=True,
                             smoothing=0.1)

    def _count(self) -> int:
        total = 0
        for chunk in self.chunks:
            try:
                total += int((self.store / live_name(chunk)).read_text() or 0)
            except (FileNotFoundError, ValueError):
                continue
        return total

    def _loop(self) -> None:
        while not self._stop.wait(LIVE_INTERVAL_S):
            self.update()

    def update(self) -> None:
        if self._bar is not None:
            count = max(self._count(), self._initial)
            self._bar.update(count - self._bar.n)

    def __enter__(self) -> _ProgressMonitor:
        if self.enabled:
            self._thread = threading.Thread(target=self._loop, name="cgtp-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._bar is not None:
            self.update()
            self._bar.close()


def run_preprocess(request: PreprocessRequest, executor: Executor | None = None) -> PreprocessSummary:
    """Preprocess a dataset split into a feature store (create, or resume with the same config).

    Args:
        request: what to process and where.
        executor: how to run the chunk tasks (default: serial for ``num_workers == 1``, else joblib).

    Returns:
        The run's summary; scene-level failures are in it and in the error table, never raised.

    Raises:
        ConfigError: invalid config. ConfigMismatchError: the store holds another config (see ``overwrite``).
        StoreError: the output folder is not a store, or is inconsistent.
        RawDataError / MissingMapError: the adapter could not even list the sources (bad ``raw_dir``).
    """
    start = time.perf_counter()
    cfg = request.config
    cfg.validate()
    config_hash = cfg.content_hash(cgtp_data.__version__)
    out = Path(request.out)
    cls = request.adapter_cls or adapter_class(cfg.dataset)
    options = AdapterOptions(
        raw_dir=Path(request.raw_dir),
        map_dir=Path(request.map_dir) if request.map_dir is not None else None,
        use_map=cfg.features.use_map,
        split=cfg.split,
        t_obs=cfg.features.t_obs,
        t_fut=cfg.features.t_fut,
        min_history_points=cfg.features.min_history_points,
    )
    sources = list_sources(cls(options), request.limit)
    prepare_store(out, cfg, config_hash, len(sources), request.overwrite)
    chunks = plan_chunks(sources, cfg.store.rows_per_shard)
    tasks = [
        ChunkTask(out.resolve(), i, chunk, cfg, config_hash, cls, options, request.featurize)
        for i, chunk in enumerate(chunks)
    ]
    executor = executor or make_executor(request.num_workers)
    already = sum(len(j.done_keys) for j in read_journals(out))
    results: list[ChunkResult] = []
    logger.info("%d sources in %d chunks, %d already done, %d worker(s)", len(sources), len(tasks), already,
                executor.num_workers)
    with _ProgressMonitor(out, range(len(tasks)), len(sources), request.progress, already):
        pending = [t for t in tasks if not _chunk_complete(out, t.chunk)]
        results.extend(executor.map_unordered(run_chunk, pending))
    journals = read_journals(out)
    complete = len(journals) == len(tasks) and all(j.complete for j in journals)
    manifest = refresh_manifest(out, complete=complete)
    for path in sorted((out / PROGRESS_DIR).glob("*.live")):
        path.unlink(missing_ok=True)
    failures: Counter[str] = Counter()
    for j in journals:
        failures.update(j.failures)
    return PreprocessSummary(
        store=out,
        manifest_path=out / MANIFEST_NAME,
        errors_dir=out / manifest.errors_dir,
        dataset=cfg.dataset,
        split=cfg.split,
        config_hash=config_hash,
        num_sources=len(sources),
        skipped=sum(r.skipped for r in results) + sum(len(t.sources) for t in tasks if _done_before(t, results)),
        processed=sum(r.processed for r in results),
        samples_run=sum(r.samples for r in results),
        errors_run=sum(r.errors for r in results),
        samples=manifest.num_samples,
        errors=manifest.num_errors,
        failures=dict(failures),
        elapsed_s=time.perf_counter() - start,
        num_workers=executor.num_workers,
        store_bytes=manifest.num_bytes,
        peak_rss_bytes=max((r.peak_rss_bytes for r in results), default=_peak_rss_bytes()),
        complete=complete,
    )


def _chunk_complete(store: Path, chunk: int) -> bool:
    journal = read_journal(store, chunk)
    return journal is not None and journal.complete


def _done_before(task: ChunkTask, results: Iterable[ChunkResult]) -> bool:
    """A chunk that was complete before this run (so no task ran for it)."""
    return all(r.chunk != task.chunk for r in results)

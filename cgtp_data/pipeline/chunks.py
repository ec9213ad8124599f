"""The chunk task: a fixed slice of the sorted sources into its own shards, inside one worker.

``process_source`` is the pure per-scene function (a source in, a ``Sample`` or an ``ErrorRecord``
out); ``run_chunk`` drives it over a chunk, writes shards and error rows, and journals each commit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import logging
import math
import os
import resource
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from cgtp_data.config import FeatureConfig, PairConfig, PreprocessConfig
from cgtp_data.datasets.base import AdapterOptions, DatasetAdapter, SceneSource
from cgtp_data.errors import (
    CgtpError,
    ConfigMismatchError,
    FeatureError,
    MapFormatError,
    MissingMapError,
    SceneError,
    SceneFailure,
    SchemaMismatchError,
    Stage,
)
from cgtp_data.pipeline import journal as _journal
from cgtp_data.pipeline.inputs import stage_input
from cgtp_data.pipeline.journal import (
    Journal,
    chunk_lock,
    error_shard_name,
    journal_name,
    live_name,
    read_journal,
    shard_name,
)
from cgtp_data.pipeline.repair import source_stamp
from cgtp_data.scene import Scene
from cgtp_data.store.fs import StoreRoot, open_root
from cgtp_data.store.manifest import ERRORS_DIR, SHARDS_DIR, ShardEntry
from cgtp_data.store.schema import Sample, sample_schema, samples_to_record_batch
from cgtp_data.store.writer import ErrorRecord, ErrorTableWriter, ShardWriter

logger = logging.getLogger(__name__)

Featurize = Callable[[Scene, FeatureConfig], Sample]
"""The per-scene feature function: ``cgtp_data.features.sample.build_sample`` by default."""

TARGET_CHUNKS: Final = 16
"""A store is cut into at least this many chunks (when it has enough sources), for parallelism."""
MIN_CHUNK_SOURCES: Final = 64
"""Smallest chunk, so tiny stores do not become many tiny shards."""
LIVE_INTERVAL_S: Final = 0.5
"""How often a worker publishes its progress count for the parent's progress bar (local stores only:
on object stores the driver follows the journals instead)."""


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


@dataclass(frozen=True)
class FilteredPair:
    """A scene whose pair the ``[pairs] types`` filter leaves out: counted, neither a sample nor an error.

    Attributes:
        source_key: the source. type_a / type_b: the pair's object types (``ObjectType`` values).
    """

    source_key: str
    type_a: str
    type_b: str


def process_source(
    adapter: DatasetAdapter,
    source: SceneSource,
    features: FeatureConfig,
    featurize: Featurize,
    pairs: PairConfig | None = None,
) -> Sample | ErrorRecord | FilteredPair:
    """One scene source to one sample, or to the error record saying why not. Never raises for bad data.

    With ``pairs``, a scene whose pair's object types the filter does not keep becomes a
    :class:`FilteredPair` right after loading (its features are not computed).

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
    if pairs is not None and pairs.types:
        type_a, type_b = scene.track_a.object_type.value, scene.track_b.object_type.value
        if not pairs.keeps(type_a, type_b):
            return FilteredPair(source.key, type_a, type_b)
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


@dataclass(frozen=True)
class ChunkTask:
    """One unit of work: a chunk of sources into its own shards. Picklable; runs anywhere the store is.

    Attributes:
        store: the store, as an absolute path or a URL (a string: it travels to other machines).
        chunk: chunk index. sources: the chunk's sources, sorted.
        config: the whole preprocessing config. config_hash: its hash with the code version.
        adapter_cls / adapter_options: how a worker builds (once) its dataset adapter.
        featurize: the per-scene feature function (None: ``build_sample``).
        raw_url / map_url: the ``--raw-dir`` / ``--map-dir`` URLs when they are URLs: the worker then
            stages them on its own machine (:mod:`cgtp_data.pipeline.inputs`) and reads the sources
            (``relative`` to the raw dir) from there.
        inputs: the run's ``repair.inputs_fingerprint``, recorded in the journal (a later run with
            other inputs retries the chunk's failed scenes).
    """

    store: str
    chunk: int
    sources: tuple[SceneSource, ...]
    config: PreprocessConfig
    config_hash: str
    adapter_cls: type[DatasetAdapter]
    adapter_options: AdapterOptions
    featurize: Featurize | None = None
    raw_url: str | None = None
    map_url: str | None = None
    inputs: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class ChunkResult:
    """What one chunk task did in this run.

    Attributes:
        chunk: index. skipped: sources already done by an earlier run. processed: sources handled now.
        samples / errors: rows written now. failures: this run's errors by category.
        elapsed_s: wall time of the task. pid: worker process. peak_rss_bytes: that worker's peak RSS so far.
        filtered: sources left out now by the ``[pairs] types`` filter.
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
    filtered: int = 0


_WORKER_ADAPTER: dict[tuple[str, AdapterOptions], DatasetAdapter] = {}
_WORKER_ADAPTER_LOCK = threading.Lock()


def worker_adapter(cls: type[DatasetAdapter], options: AdapterOptions) -> DatasetAdapter:
    """The adapter of this worker process, built once (its maps parsed once) and reused by every chunk.

    The cache is per process, so it holds for joblib's loky workers and Dask's worker processes alike
    (a Dask worker keeps its process across tasks). Thread-safe, for Dask workers with several threads.
    """
    key = (f"{cls.__module__}.{cls.__qualname__}", options)
    with _WORKER_ADAPTER_LOCK:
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
    """This process's own peak resident set: ``VmHWM`` of ``/proc/self/status`` where there is one.

    Not ``getrusage``'s ``ru_maxrss`` on Linux: it survives ``exec``, so a worker spawned by a driver of 280 MiB
    (loky forks, then execs) reported 280 MiB whatever it used itself; a full-size run's "peak RSS per worker"
    then grew with the driver's source list (279 MiB at 205,942 scenes against a real 208). Elsewhere (macOS) it
    is ``ru_maxrss``, in bytes there.
    """
    try:
        with open("/proc/self/status", "rb") as fh:
            for line in fh:
                if line.startswith(b"VmHWM:"):
                    return int(line.split()[1]) * 1024  # kB
    except OSError as exc:  # no procfs (macOS, some containers): getrusage is the only figure there
        logger.debug("peak RSS from getrusage: /proc/self/status unreadable (%s)", exc)
    peak = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return peak if sys.platform == "darwin" else peak * 1024  # Linux and the BSDs report KiB


def _remove_orphans(root: StoreRoot, journal: Journal, split: str) -> None:
    """Delete this chunk's files the journal does not name (renamed just before a kill, or ``.tmp``).

    Local stores only. On object stores an unjournalled object is left alone: it is not part of the
    store (nothing lists it), and the chunk's rerun writes the same bytes under the same name.
    """
    if not root.is_local:
        return
    store = root.local_path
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

    def __init__(self, task: ChunkTask, root: StoreRoot) -> None:
        self.task = task
        self.root = root
        cfg = task.config
        self.split = cfg.split
        digest = _sources_digest(task.sources)
        journal = read_journal(root, task.chunk)
        if journal is None:
            journal = Journal(task.chunk, task.config_hash, digest, len(task.sources))
        elif journal.config_hash != task.config_hash or journal.sources_digest != digest:
            raise ConfigMismatchError(
                f"{root.location(journal_name(task.chunk))}: written by another config or source list"
                f" (config {journal.config_hash}, this run {task.config_hash}); rerun with --overwrite"
            )
        self.journal = journal
        self.source_paths: dict[str, Path] = {} if task.raw_url is not None else {
            s.key: s.path for s in task.sources}
        self.uncommitted_keys: list[str] = []
        self.run_failures: Counter[str] = Counter()
        self.run_samples = 0
        self.run_errors = 0
        self.run_filtered = 0
        self.adapter: DatasetAdapter | None = None
        self._last_live = 0.0

    def commit(self, entry: ShardEntry | None, errors: ErrorTableWriter, complete: bool) -> None:
        """Record a committed shard (and flush pending errors with it) in the journal.

        The journal is written after the files it lists; the driver then lists them in the manifest.
        """
        error_entry = errors.flush()
        if entry is not None:
            self.journal.shards.append(entry)
        if error_entry is not None:
            self.journal.error_shards.append(error_entry)
        self.journal.done_keys.extend(self.uncommitted_keys)
        self.uncommitted_keys = []
        if self.adapter is not None:
            self.journal.map_warnings.update(self.adapter.map_warnings())
        self.journal.inputs = dict(self.task.inputs)
        self.journal.complete = complete
        _journal._atomic_write_text(self.root, journal_name(self.task.chunk), self.journal.to_json())

    def record_error(self, errors: ErrorTableWriter, record: ErrorRecord) -> None:
        errors.write(record)
        category = failure_category(record.stage, record.error_type)
        self.run_errors += 1
        self.run_failures[category] += 1
        self.journal.failures[category] = self.journal.failures.get(category, 0) + 1
        path = self.source_paths.get(record.source_key)
        if path is not None:
            self.journal.failed_stamps[record.source_key] = source_stamp(path)

    def record_filtered(self) -> None:
        """Count a filtered pair; the journal's count is persisted with the source's key at the next commit."""
        self.run_filtered += 1
        self.journal.filtered += 1

    def publish_live(self, count: int, force: bool = False) -> None:
        if not self.root.is_local:
            return
        now = time.monotonic()
        if force or now - self._last_live >= LIVE_INTERVAL_S:
            _journal._atomic_write_text(self.root, live_name(self.task.chunk), str(count), fsync=False)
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


def _staged(task: ChunkTask) -> tuple[AdapterOptions, tuple[SceneSource, ...]]:
    """Adapter options and sources pointing at this machine's staged copy of URL inputs."""
    if task.raw_url is None and task.map_url is None:
        return task.adapter_options, task.sources
    options = task.adapter_options
    sources = task.sources
    if task.raw_url is not None:
        raw = stage_input(task.raw_url)
        assert raw is not None
        options = dataclasses.replace(options, raw_dir=raw)
        sources = tuple(dataclasses.replace(s, path=raw / s.relative) for s in sources)
    if task.map_url is not None:
        options = dataclasses.replace(options, map_dir=stage_input(task.map_url))
    return options, sources


CHUNK_GC_THRESHOLDS: Final = (50_000, 50, 100)
"""Collector thresholds (generation 0, 1, 2) while a chunk runs; the process's own are restored after."""


@contextlib.contextmanager
def fewer_gc_passes() -> Iterator[None]:
    """Run the cyclic garbage collector less often for the duration of the block.

    A scene allocates tens of thousands of short-lived objects (decoded map structs, lists, arrays)
    and the default generation-0 threshold (700 allocations) runs the collector dozens of times per
    scene, each pass walking the buffered samples: 5-8 % of an Argoverse 2 run. Those objects are
    freed by reference counting (the pipeline makes no cycles), so collecting less often costs at
    most a few MB of not-yet-collected objects. Thresholds only go up, never down.
    """
    old = gc.get_threshold()
    gc.set_threshold(*(max(a, b) for a, b in zip(old, CHUNK_GC_THRESHOLDS, strict=True)))
    try:
        yield
    finally:
        gc.set_threshold(*old)


@contextlib.contextmanager
def system_arrow_pool() -> Iterator[None]:
    """Let Arrow allocate from the C library's ``malloc`` for the duration of the block (unless the user chose a
    pool with ``ARROW_DEFAULT_MEMORY_POOL``); the previous default pool is restored after.

    pyarrow's default on Linux, mimalloc, keeps what the Parquet write of each row group frees (a 256-row group is
    14 MiB of Arrow data and 30-40 MiB of encoder and zstd buffers) in its own segments, so a worker's peak grew
    with the number of row groups it wrote: 233 against 188 MiB of ``VmHWM`` for 6,000 Argoverse 1 scenes at
    -j 1 (jemalloc 191), with no difference in CPU time beyond the machine's noise (``benchmarks/README.md``,
    issue 22). Buffers remember their pool, so those allocated before or after the block are freed correctly.
    """
    if os.environ.get("ARROW_DEFAULT_MEMORY_POOL"):
        yield
        return
    import pyarrow as pa

    old = pa.default_memory_pool()
    pa.set_memory_pool(pa.system_memory_pool())
    try:
        yield
    finally:
        pa.set_memory_pool(old)


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Process one chunk: skip journalled sources, write the rest into the chunk's shards, journal each commit.

    Holds the chunk's lock (:func:`~cgtp_data.pipeline.journal.chunk_lock`) for the whole task, so a
    retry of the chunk elsewhere resumes from this attempt's journal instead of racing it.
    Memory: at most one row group of samples is buffered. Runs in a worker process (or serially).
    """
    root = open_root(task.store)
    with chunk_lock(root, task.chunk), fewer_gc_passes(), system_arrow_pool():
        return _run_chunk(task, root)


def _run_chunk(task: ChunkTask, root: StoreRoot) -> ChunkResult:
    start = time.perf_counter()
    run = _ChunkRun(task, root)
    journal = run.journal
    store_cfg = task.config.store
    skipped = len(journal.done_keys)
    if journal.complete:
        run.publish_live(journal.num_sources, force=True)
        return ChunkResult(task.chunk, skipped, 0, 0, 0, {}, time.perf_counter() - start, os.getpid(),
                           _peak_rss_bytes())
    _remove_orphans(root, journal, run.split)
    options, sources = _staged(task)
    done = set(journal.done_keys)
    todo = [s for s in sources if s.key not in done]
    adapter = run.adapter = worker_adapter(task.adapter_cls, options)
    featurize = task.featurize or _default_featurize()
    schema = sample_schema(task.config.features.store_dims(), task.config_hash)
    errors = ErrorTableWriter(root, lambda seq: error_shard_name(task.chunk, seq),
                              first_seq=len(journal.error_shards), store=store_cfg)
    # The journal commit happens inside the writer's roll, i.e. right after each shard's rename.
    writer = ShardWriter(
        root,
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
            result = process_source(adapter, source, task.config.features, featurize, task.config.pairs)
            processed += 1
            run.uncommitted_keys.append(source.key)
            if isinstance(result, FilteredPair):
                run.record_filtered()
            elif isinstance(result, ErrorRecord):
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
        filtered=run.run_filtered,
    )

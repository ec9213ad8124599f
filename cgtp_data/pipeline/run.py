"""The run: plan the chunks, take the store, run them on an executor, and summarise.

See the package docstring for the data flow, determinism and resume rules.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cgtp_data
from cgtp_data.config import PreprocessConfig
from cgtp_data.datasets.base import AdapterOptions, DatasetAdapter, SceneSource, adapter_class
from cgtp_data.errors import ConfigError, StoreError
from cgtp_data.pipeline.chunks import (
    LIVE_INTERVAL_S,
    ChunkResult,
    ChunkTask,
    Featurize,
    _peak_rss_bytes,
    plan_chunks,
    run_chunk,
)
from cgtp_data.pipeline.executors import Executor, make_executor
from cgtp_data.pipeline.journal import (
    StoreWriterLock,
    live_name,
    prepare_store,
    read_journal,
    read_journals,
    refresh_manifest,
)
from cgtp_data.scene import DatasetName
from cgtp_data.store.manifest import MANIFEST_NAME, PROGRESS_DIR

logger = logging.getLogger(__name__)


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
        filtered: store-wide sources whose pair the ``[pairs] types`` filter left out (not errors).
        map_warnings: problems tolerated in the maps (e.g. degenerate lanes skipped), per map file.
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
    filtered: int = 0
    map_warnings: dict[str, int] = field(default_factory=dict)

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
        if self.filtered:
            lines.insert(3, f"  filtered    {self.filtered} pairs left out by the [pairs] types filter (not errors)")
        if self.map_warnings:
            lines.append(f"  map warnings {sum(self.map_warnings.values())} degenerate lane(s) skipped in "
                         f"{len(self.map_warnings)} map file(s) (named in the log)")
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
        relation_oracle=cfg.pairs.relation_oracle,
    )
    sources = list_sources(cls(options), request.limit)
    with StoreWriterLock(out):
        return _run_locked(request, out, cls, options, sources, config_hash, executor, start)


def _run_locked(request: PreprocessRequest, out: Path, cls: type[DatasetAdapter], options: AdapterOptions,
                sources: list[SceneSource], config_hash: str, executor: Executor | None,
                start: float) -> PreprocessSummary:
    """The body of :func:`run_preprocess`, run while this process holds the store's writer lock."""
    cfg = request.config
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
        filtered=manifest.num_filtered,
        map_warnings=dict(manifest.map_warnings),
    )


def _chunk_complete(store: Path, chunk: int) -> bool:
    journal = read_journal(store, chunk)
    return journal is not None and journal.complete


def _done_before(task: ChunkTask, results: Iterable[ChunkResult]) -> bool:
    """A chunk that was complete before this run (so no task ran for it)."""
    return all(r.chunk != task.chunk for r in results)

"""Store layout names, chunk journals (resume), the manifest refresh and the store's locks.

A chunk's journal ``progress/c<chunk>.json`` lists the source keys whose samples (or error rows)
are inside committed files, and those files. It is rewritten atomically right after each shard is
renamed into place; the manifest is rebuilt from all journals under ``progress/.lock`` after every
commit. One run owns a store at a time through :class:`StoreWriterLock`.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import socket
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Final

import cgtp_data
from cgtp_data.config import PreprocessConfig
from cgtp_data.errors import ConfigMismatchError, StoreError, StoreLockedError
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
from cgtp_data.store.writer import TMP_SUFFIX

logger = logging.getLogger(__name__)

LOCK_NAME: Final = ".lock"
"""``progress/.lock``: serialises manifest rewrites across the worker processes of one run."""
WRITER_LOCK_NAME: Final = ".cgtp-writer.lock"
"""``<store>/.cgtp-writer.lock``: held by the one run that writes the store (see :class:`StoreWriterLock`)."""


# ============================================================================ layout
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
        filtered: sources among ``done_keys`` left out by the ``[pairs] types`` filter (no row anywhere).
        map_warnings: problems the adapter tolerated in the maps this chunk used, per map file
            (``DatasetAdapter.map_warnings``, e.g. degenerate lanes skipped).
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
    filtered: int = 0
    map_warnings: dict[str, int] = field(default_factory=dict)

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


def merged_map_warnings(journals: list[Journal]) -> dict[str, int]:
    """Map warnings of all chunks, each map file counted once (every worker reads the same files)."""
    merged: dict[str, int] = {}
    for journal in journals:
        for path, count in journal.map_warnings.items():
            merged[path] = max(merged.get(path, 0), count)
    return dict(sorted(merged.items()))


def refresh_manifest(store: Path, complete: bool | None = None) -> Manifest:
    """Rebuild the manifest's shard lists and counts from the journals, atomically, under the store lock."""
    with _store_lock(store):
        manifest = read_manifest(store)
        journals = read_journals(store)
        manifest.shards = sorted((s for j in journals for s in j.shards), key=lambda s: s.path)
        manifest.error_shards = sorted((s for j in journals for s in j.error_shards), key=lambda s: s.path)
        manifest.num_errors = sum(j.num_errors for j in journals)
        manifest.num_filtered = sum(j.filtered for j in journals)
        manifest.map_warnings = merged_map_warnings(journals)
        manifest.updated_utc = _utc_now()
        if complete is not None:
            manifest.complete = complete
        write_manifest(store, manifest)
        return manifest


# ============================================================================ store setup
def _is_store_dir(out: Path) -> bool:
    return (out / MANIFEST_NAME).is_file()


def wipe_store(out: Path) -> None:
    """Delete a store's manifest, shards, errors and journals (nothing else in the folder).

    Raises:
        StoreError: the folder holds other files but no manifest (not a store: refuse to delete).
    """
    if not out.exists():
        return
    ours = {MANIFEST_NAME, SHARDS_DIR, ERRORS_DIR, PROGRESS_DIR, WRITER_LOCK_NAME}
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
    if out.exists() and any(p.name != WRITER_LOCK_NAME for p in out.iterdir()):
        wipe_store(out)  # raises unless the folder is a store or only holds a store's leftovers
    for name in (SHARDS_DIR, ERRORS_DIR, PROGRESS_DIR):
        (out / name).mkdir(parents=True, exist_ok=True)
    manifest = new_manifest(config.dataset, config.split, config_hash, cgtp_data.__version__, config.to_dict(),
                            config.features.store_dims())
    manifest.created_utc = manifest.updated_utc = _utc_now()
    manifest.source_count = num_sources
    write_manifest(out, manifest)
    return manifest


# ============================================================================ the writer lock
@dataclass(frozen=True)
class LockHolder:
    """Who holds (or last held) a store's writer lock, as written into the lock file."""

    pid: int
    host: str
    started_utc: str

    def describe(self) -> str:
        return f"pid {self.pid} on host {self.host}, started {self.started_utc}"


def _read_holder(path: Path) -> LockHolder | None:
    try:
        data = json.loads(path.read_text() or "{}")
        return LockHolder(int(data["pid"]), str(data["host"]), str(data["started_utc"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def refuse_foreign_dir(out: Path) -> None:
    """Raise ``StoreError`` when ``out`` is a file, or a non-empty folder that is not a store.

    Called before anything is written into ``out`` (the writer lock included), so a wrong ``--out``
    never gets a stray file.
    """
    if out.exists() and not out.is_dir():
        raise StoreError(f"{out}: --out names an existing file, not a folder; choose a folder for the store")
    if not out.is_dir() or (out / MANIFEST_NAME).is_file():
        return
    ours = {MANIFEST_NAME, SHARDS_DIR, ERRORS_DIR, PROGRESS_DIR, WRITER_LOCK_NAME}
    others = sorted(p.name for p in out.iterdir() if p.name not in ours and not p.name.endswith(TMP_SUFFIX))
    if others:
        raise StoreError(f"{out}: not a CGTP store (no {MANIFEST_NAME}) and not empty ({others[:3]}); refusing to "
                         "write into it, choose another --out")


class StoreWriterLock:
    """The exclusive right to write one store, held for a whole preprocessing run.

    ``<store>/.cgtp-writer.lock`` carries an ``flock`` held by the writing process, and the holder's
    pid, host and start time as JSON. The kernel drops an ``flock`` when its process dies, however it
    dies, so a lock file left by a killed run holds no lock: the next run takes it over (and logs
    whose it was). Locks on a network filesystem are only as good as its ``flock`` support; object
    stores are handled by the manifest-last commit instead.

    Raises (on enter):
        StoreLockedError: another live process holds the lock; the message names it.
        StoreError: ``store`` is a file, or a non-empty folder that is not a store.
    """

    def __init__(self, store: Path) -> None:
        self.store = Path(store)
        self.path = self.store / WRITER_LOCK_NAME
        self._fd: int | None = None

    def __enter__(self) -> StoreWriterLock:
        refuse_foreign_dir(self.store)
        self.store.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = _read_holder(self.path)
            who = holder.describe() if holder else "another process (no holder recorded yet)"
            raise StoreLockedError(
                f"{self.store}: the store is being written by {who}; wait for that run to end, or write to "
                f"another --out (lock file {self.path})"
            ) from None
        stale = _read_holder(self.path)
        if stale is not None and stale.pid != os.getpid():
            logger.warning("%s: taking over the writer lock left by %s (that run is gone; resuming)", self.store,
                           stale.describe())
        me = LockHolder(os.getpid(), socket.gethostname(), _utc_now())
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(asdict(me)).encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is None:
            return
        # Empty the file before letting go, so a later run does not report a stale holder.
        with contextlib.suppress(OSError):
            os.ftruncate(self._fd, 0)
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

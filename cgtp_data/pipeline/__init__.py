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

Modules: ``executors`` (serial, joblib), ``chunks`` (the per-scene function and the chunk task),
``journal`` (layout names, resume journals, manifest refresh, the writer lock), ``run`` (the run and
its summary). The names below are the package's public interface.
"""

from cgtp_data.datasets.base import AdapterOptions
from cgtp_data.pipeline.chunks import (
    _WORKER_ADAPTER,
    ChunkResult,
    ChunkTask,
    Featurize,
    chunk_size_for,
    failure_category,
    plan_chunks,
    process_source,
    run_chunk,
    worker_adapter,
)
from cgtp_data.pipeline.executors import Executor, JoblibExecutor, SerialExecutor, make_executor
from cgtp_data.pipeline.journal import (
    Journal,
    StoreWriterLock,
    error_shard_name,
    journal_name,
    prepare_store,
    read_journal,
    read_journals,
    refresh_manifest,
    shard_name,
    wipe_store,
)
from cgtp_data.pipeline.run import (
    PreprocessRequest,
    PreprocessSummary,
    list_sources,
    resolve_input_dirs,
    run_preprocess,
)

__all__ = [
    "_WORKER_ADAPTER", "AdapterOptions", "ChunkResult", "ChunkTask", "Executor", "Featurize", "JoblibExecutor",
    "Journal", "PreprocessRequest", "PreprocessSummary", "SerialExecutor", "StoreWriterLock", "chunk_size_for",
    "error_shard_name", "failure_category", "journal_name", "list_sources", "make_executor", "plan_chunks",
    "prepare_store", "process_source", "read_journal", "read_journals", "refresh_manifest", "resolve_input_dirs",
    "run_chunk", "run_preprocess", "shard_name", "wipe_store", "worker_adapter",
]

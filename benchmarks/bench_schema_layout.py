"""Shard layout: schema v3's flat fixed-shape fields against v2's nested lists, on the same rows.

Builds real samples (the built-in synthetic sample's scenes through ``build_sample``, Argoverse 1 dims, and
the real Argoverse 2 scenarios, T_obs = 50), converts the same record batch to the v2 layout (one nested
fixed-size list per dimension, as schema v2 wrote them), and times, per row, in alternating rounds:

- **write**: ``pq.ParquetWriter`` with the store's settings (zstd level 1, ``encoding_options``), one row
  group, into memory;
- **read**: ``pq.ParquetFile(...).read`` of that buffer plus ``decode_batch`` to numpy arrays (the loader's
  work per row group);
- bytes per row of the file.

CPU time (``time.process_time``), best and median of ``--rounds``. Usage::

    python benchmarks/bench_schema_layout.py --rounds 7
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_real_preprocess as real  # noqa: E402

from cgtp_data.config import default_config_path, load_preprocess_config  # noqa: E402
from cgtp_data.datasets.base import AdapterOptions, adapter_class  # noqa: E402
from cgtp_data.errors import CgtpError  # noqa: E402
from cgtp_data.features.sample import build_sample  # noqa: E402
from cgtp_data.sample_data import builtin_sample_dir  # noqa: E402
from cgtp_data.store.schema import decode_batch, field_shape, sample_schema, samples_to_record_batch  # noqa: E402
from cgtp_data.store.writer import encoding_options  # noqa: E402


def _samples(dataset: str, raw: Path, map_dir: Path | None, limit: int) -> pa.RecordBatch:
    cfg = load_preprocess_config(default_config_path(dataset)) if dataset == "synthetic" else real._config(dataset)
    f = cfg.features
    adapter = adapter_class(dataset)(AdapterOptions(raw, map_dir, f.use_map, cfg.split, f.t_obs, f.t_fut,
                                                    f.min_history_points))
    samples = []
    for source in adapter.list_sources()[:limit]:
        try:
            samples.append(build_sample(adapter.load_scene(source), f))
        except CgtpError:
            continue
    return samples_to_record_batch(samples, sample_schema(f.store_dims()))


def nested_field(f: pa.Field) -> pa.Field:
    """The v2 form of a v3 field: one fixed-size list per dimension of its ``cgtp.shape``, no metadata."""
    if pa.types.is_struct(f.type):
        return pa.field(f.name, pa.struct([nested_field(c) for c in f.type]), f.nullable)
    if not pa.types.is_fixed_size_list(f.type):
        return f
    t = f.type.value_type
    for n in reversed(field_shape(f)):
        t = pa.list_(t, n)
    return pa.field(f.name, t, f.nullable)


def nested_array(arr: pa.Array, f: pa.Field) -> pa.Array:
    """The same values in the v2 layout of ``nested_field(f)``."""
    if pa.types.is_struct(f.type):
        children = [nested_array(arr.field(i), c) for i, c in enumerate(f.type)]
        return pa.StructArray.from_arrays(children, fields=list(nested_field(f).type))
    if not pa.types.is_fixed_size_list(f.type):
        return arr
    shape = field_shape(f)
    out = arr.values
    for n in reversed(shape[1:]):
        out = pa.FixedSizeListArray.from_arrays(out, n)
    mask = arr.is_null() if arr.null_count else None
    return pa.FixedSizeListArray.from_arrays(out, shape[0], mask=mask)


def to_v2(batch: pa.RecordBatch) -> pa.Table:
    schema = pa.schema([nested_field(f) for f in batch.schema], metadata=batch.schema.metadata)
    return pa.Table.from_arrays([nested_array(batch.column(i), f) for i, f in enumerate(batch.schema)],
                                schema=schema)


def _write(table: pa.Table) -> pa.Buffer:
    sink = pa.BufferOutputStream()
    with pq.ParquetWriter(sink, table.schema, compression="zstd", compression_level=1, store_schema=True,
                          **encoding_options(table.schema)) as writer:  # type: ignore[arg-type]
        writer.write_table(table, row_group_size=table.num_rows)
    return sink.getvalue()


def _read(buf: pa.Buffer) -> None:
    decode_batch(pq.ParquetFile(pa.BufferReader(buf)).read(use_threads=False))


def _cpu_ms_per_row(fn: Callable[[], object], rows: int, repeat: int = 3) -> float:
    start = time.process_time()
    for _ in range(repeat):
        fn()
    return (time.process_time() - start) / repeat / rows * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--scenes", type=int, default=256, help="synthetic scenes (rows) to use")
    args = parser.parse_args()
    sample = builtin_sample_dir()
    sets = {
        "synthetic (AV1 dims)": _samples("synthetic", sample, None, args.scenes),
        # 4 real scenarios, repeated to a row group (identical rows compress into each other: bytes are low)
        "Argoverse 2 x64": pa.concat_batches([_samples("argoverse2", real.RAW["argoverse2"], None, 4)] * 64),
    }
    print("| rows | layout | write ms/row (best, median) | read+decode ms/row (best, median) | bytes/row |")
    print("|---|---|---|---|---:|")
    for name, batch in sets.items():
        layouts = {"v2 nested": to_v2(batch), "v3 flat": pa.Table.from_batches([batch])}
        bufs = {k: _write(t) for k, t in layouts.items()}
        times: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in layouts}
        for _ in range(args.rounds):
            for k, table in layouts.items():
                times[k][0].append(_cpu_ms_per_row(lambda t=table: _write(t), batch.num_rows))
                times[k][1].append(_cpu_ms_per_row(lambda b=bufs[k]: _read(b), batch.num_rows))
        for k in layouts:
            w, r = times[k]
            print(f"| {name} ({batch.num_rows}) | {k} | {min(w):.3f}, {statistics.median(w):.3f} |"
                  f" {min(r):.3f}, {statistics.median(r):.3f} | {bufs[k].size / batch.num_rows:,.0f} |")


if __name__ == "__main__":
    main()

"""A tiny real feature store for the ``cgtp-shards`` tests: builder scenes -> build_sample -> ShardWriter.

Seven samples at the default dims (T_obs 20, T_fut 30, O 14, P 6, G 200): pairs on a two-lane straight
road, on a fork (two future lanes), near a dead end (masked candidates), with no map (the virtual-lane
fallback) and one test-split pair without labels. Shards of 3 rows in row groups of 2 (so 3 shards, 5 row
groups), plus an error table of three rows in two reasons, and a manifest as the pipeline writes it.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq

from cgtp_data.config import FeatureConfig, StoreConfig
from cgtp_data.features.sample import build_sample
from cgtp_data.scene import Scene
from cgtp_data.store.manifest import ERRORS_DIR, SHARDS_DIR, Manifest, ShardEntry, new_manifest, write_manifest
from cgtp_data.store.schema import META_SCHEMA_VERSION, Sample, StoreDims, sample_schema
from cgtp_data.store.writer import ErrorRecord, ErrorTableWriter, ShardWriter, file_sha256
from tests.builders import constant_velocity_track, dead_end_road, fork_road, make_scene, straight_road

CFG = FeatureConfig()
DIMS = StoreDims(CFG.t_obs, CFG.t_fut, CFG.num_others, CFG.num_lanes, CFG.goals_per_lane, CFG.goal_spacing_m)
CONFIG_HASH = "shards-test-0001"
STORE_CFG = StoreConfig(rows_per_shard=3, rows_per_row_group=2)
ERRORS = (
    ErrorRecord("s90.csv", "s90.csv", "scene", "SceneError",
                "s90.csv: agent B (track 7) has 1 observed points, fewer than the 2 needed", "s90"),
    ErrorRecord("s91.csv", "s91.csv", "scene", "SceneError",
                "s91.csv: agent B (track 12) has 1 observed points, fewer than the 2 needed", "s91"),
    ErrorRecord("s92.csv", "s92.csv", "read", "RawDataError", "s92.csv: missing column 'X'", None),
)


def scenes() -> list[Scene]:
    """The builder scenes of the store, each with a distinct scene id (hence sample id)."""
    straight = straight_road(lanes=2)
    out = []
    for i in range(3):
        a = constant_velocity_track("A", (10.0 + 5 * i, 0.2), (10.0, 0.0))
        b = constant_velocity_track("B", (40.0, 3.5), (8.0 + i, 0.0))
        c = constant_velocity_track("C", (0.0, 3.5), (9.0, 0.0))
        d = constant_velocity_track("D", (70.0, 0.0), (7.0, 0.0), valid=[k >= 12 for k in range(50)])
        out.append(make_scene([a, b, c, d], straight, scene_id=f"straight{i}"))
    fork = fork_road()
    out.append(make_scene([constant_velocity_track("A", (0.0, 0.0), (5.0, 0.0)),
                           constant_velocity_track("B", (-20.0, 0.0), (5.0, 0.0))], fork, scene_id="fork"))
    dead = dead_end_road(40.0)
    out.append(make_scene([constant_velocity_track("A", (0.0, 0.0), (5.0, 0.0)),
                           constant_velocity_track("B", (0.0, 3.0), (5.0, 0.0))], dead, scene_id="deadend"))
    out.append(make_scene([constant_velocity_track("A", (0.0, 0.0), (6.0, 1.0)),
                           constant_velocity_track("B", (10.0, 4.0), (6.0, -1.0))], None, scene_id="nomap"))
    out.append(make_scene([constant_velocity_track("A", (10.0, 0.2), (10.0, 0.0)),
                           constant_velocity_track("B", (40.0, 3.5), (8.0, 0.0))], straight, has_future=False,
                          scene_id="testsplit"))
    return out


def samples() -> list[Sample]:
    return [build_sample(s, CFG) for s in scenes()]


def shard_name(seq: int) -> str:
    return f"{SHARDS_DIR}/train-c00000-{seq:04d}.parquet"


def build_store(root: Path, with_errors: bool = True) -> Path:
    """Write the store under ``root`` (created); returns ``root``."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    manifest = new_manifest("synthetic", "train", CONFIG_HASH, "test", {"features": {"t_obs": CFG.t_obs}}, DIMS)
    manifest.created_utc = manifest.updated_utc = "2024-01-01T00:00:00+00:00"
    with ShardWriter(root, shard_name, sample_schema(DIMS, CONFIG_HASH), STORE_CFG) as writer:
        writer.write_samples(samples())
    manifest.shards = list(writer.entries)
    if with_errors:
        with ErrorTableWriter(root, lambda seq: f"{ERRORS_DIR}/errors-c00000-{seq:04d}.parquet") as errors:
            for record in ERRORS:
                errors.write(record)
        manifest.error_shards = list(errors.entries)
        manifest.num_errors = len(ERRORS)
    manifest.complete = True
    manifest.source_count = len(scenes()) + (len(ERRORS) if with_errors else 0)
    write_manifest(root, manifest)
    return root


def entry_for(root: Path, rel: str, num_row_groups: int) -> ShardEntry:
    """A manifest entry describing the file ``root / rel`` as it is now."""
    path = root / rel
    return ShardEntry(rel, pq.read_metadata(path).num_rows, path.stat().st_size, file_sha256(path), num_row_groups)


def rewrite_with_version(src: Path, dst: Path, version: int) -> None:
    """Copy the shard ``src`` to ``dst`` with ``cgtp.schema_version`` set to ``version`` (another writer)."""
    table = pq.read_table(src)
    meta = dict(table.schema.metadata or {})
    meta[META_SCHEMA_VERSION] = str(version).encode()
    pq.write_table(table.replace_schema_metadata(meta), dst, row_group_size=2, compression="zstd")


def append_entry(root: Path, manifest: Manifest, entry: ShardEntry) -> None:
    manifest.shards.append(entry)
    write_manifest(root, manifest)


__all__ = ["CFG", "DIMS", "ERRORS", "append_entry", "build_store", "entry_for", "rewrite_with_version",
           "samples", "scenes"]

"""Regenerate the shard-schema snapshots ``data_schemas/sample_v<version>_<dataset>.json``.

One snapshot per dataset config ``pipelines/<dataset>.toml`` (the shapes, hence the Arrow types, depend on each
dataset's dims). ``tests/cgtp_data/store/test_schema_snapshot.py`` fails when the code's schema
and a snapshot differ: a schema change must bump ``SCHEMA_VERSION`` (or be deliberate) and then
refresh the snapshots with::

    python data_schemas/regenerate.py          # write
    python data_schemas/regenerate.py --check  # exit 1 if a snapshot is stale
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cgtp_data.config import PIPELINES_DIR, load_preprocess_config
from cgtp_data.scene import DatasetName
from cgtp_data.store.schema import SCHEMA_VERSION, StoreDims, sample_schema, schema_to_json

SNAPSHOT_DIR = Path(__file__).resolve().parent


def snapshot_path(dataset: str) -> Path:
    return SNAPSHOT_DIR / f"sample_v{SCHEMA_VERSION}_{dataset}.json"


def snapshots() -> dict[Path, str]:
    """Expected snapshot text for every pipeline config."""
    out = {}
    for dataset in sorted(d.value for d in DatasetName):
        cfg = load_preprocess_config(PIPELINES_DIR / f"{dataset}.toml")
        f = cfg.features
        dims = StoreDims(f.t_obs, f.t_fut, f.num_others, f.num_lanes, f.goals_per_lane, f.goal_spacing_m)
        doc = {"dataset": cfg.dataset, "dims": json.loads(dims.to_json()), **schema_to_json(sample_schema(dims))}
        out[snapshot_path(cfg.dataset)] = json.dumps(doc, indent=1, sort_keys=True) + "\n"
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 if a snapshot is stale")
    args = parser.parse_args(argv)
    stale = [p for p, text in snapshots().items() if not p.is_file() or p.read_text() != text]
    if args.check:
        for p in stale:
            print(f"stale: {p}")
        return 1 if stale else 0
    for p, text in snapshots().items():
        p.write_text(text)
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

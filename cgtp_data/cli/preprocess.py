"""``cgtp-preprocess``: raw dataset files to a Parquet feature store (argument parsing only).

Everything happens in :func:`cgtp_data.pipeline.run_preprocess`; this module turns argv into a
:class:`~cgtp_data.pipeline.PreprocessRequest` and the summary into text and an exit code.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from cgtp_data.cli._common import EXIT_FAILURES, EXIT_OK, EXIT_USAGE, setup_logging
from cgtp_data.config import default_config_path, load_preprocess_config, parse_pair_types, with_overrides
from cgtp_data.errors import CgtpError
from cgtp_data.pipeline import PreprocessRequest, resolve_input_dirs, run_preprocess
from cgtp_data.scene import DatasetName

logger = logging.getLogger("cgtp-preprocess")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from exc
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from exc
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cgtp-preprocess",
        description=(
            "Turn raw scenes into a versioned Parquet feature store (one sample per interacting pair). "
            "Reruns with the same config resume; scenes that cannot make a sample go to the store's error "
            "table. With no --raw-dir, argoverse and synthetic run on the built-in synthetic sample."
        ),
        allow_abbrev=False,
    )
    parser.add_argument("--dataset", required=True, choices=[d.value for d in DatasetName],
                        help="dataset adapter that reads --raw-dir (required)")
    parser.add_argument("--raw-dir", type=Path, default=None,
                        help="dataset root (e.g. an Argoverse 1 'train/data' folder of CSVs); default: the "
                             "built-in sample (argoverse, synthetic only)")
    parser.add_argument("--map-dir", type=Path, default=None,
                        help="folder of the maps (Argoverse 1: pruned_argoverse_<CITY>_<ID>_vector_map.xml); "
                             "default: the adapter's own default (the built-in sample's map with no --raw-dir)")
    parser.add_argument("--split", choices=["train", "val", "test"], default=None,
                        help="split written into the samples ('test': no labels); default: the config's split")
    parser.add_argument("--out", type=Path, required=True,
                        help="feature store directory, created or resumed (required)")
    parser.add_argument("-j", "--jobs", type=_positive_int, default=1, help="worker processes (joblib); default: 1")
    parser.add_argument("--config", type=Path, default=None,
                        help="preprocessing config TOML; default: pipelines/<dataset>.toml")
    parser.add_argument("--limit", type=_non_negative_int, default=None,
                        help="process only the first N sources in sorted order (default: all)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing store written with another config or source list; default: refuse")
    parser.add_argument("--no-map", action="store_true",
                        help="ignore maps: every agent gets the straight virtual lane (flagged lane_fallback); "
                             "default: use maps")
    parser.add_argument("--pair-types", default=None, metavar="TYPES",
                        help="keep only pairs whose two agents are of these object types, a comma list of vehicle, "
                             "pedestrian, cyclist, other, or 'all'; left-out pairs are counted as 'filtered', not "
                             "errors; default: the config's [pairs] types (waymo: vehicle; others: all)")
    parser.add_argument("--max-failures", type=_non_negative_int, default=None,
                        help="exit 1 when the store's error table has more rows than this; default: any number "
                             "is tolerated")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar; default: a tqdm bar on stderr")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns 0 (ok), 1 (failures beyond --max-failures) or 2 (bad usage or refused store)."""
    parser = build_parser()
    args = parser.parse_args(argv)  # unknown flags: argparse prints usage and exits 2
    setup_logging(args.verbose)
    try:
        cfg = load_preprocess_config(args.config or default_config_path(args.dataset))
        if cfg.dataset != args.dataset:
            parser.error(f"config {args.config} is for dataset {cfg.dataset!r}, not {args.dataset!r}")
        if args.split is not None:
            cfg = dataclasses.replace(cfg, split=args.split)
            cfg.validate()
        if args.no_map:
            cfg = with_overrides(cfg, use_map=False)
        if args.pair_types is not None:
            pairs = dataclasses.replace(cfg.pairs, types=parse_pair_types(args.pair_types))
            cfg = dataclasses.replace(cfg, pairs=pairs)
        raw_dir, map_dir = resolve_input_dirs(DatasetName(args.dataset), args.raw_dir, args.map_dir)
        summary = run_preprocess(
            PreprocessRequest(
                config=cfg,
                raw_dir=raw_dir,
                map_dir=map_dir,
                out=args.out,
                num_workers=args.jobs,
                limit=args.limit,
                overwrite=args.overwrite,
                progress=not args.no_progress,
            )
        )
    except CgtpError as exc:
        sys.stderr.write(f"cgtp-preprocess: error: {exc}\n")
        return EXIT_USAGE
    print(summary.format())
    if args.max_failures is not None and summary.errors > args.max_failures:
        sys.stderr.write(
            f"cgtp-preprocess: {summary.errors} failures, more than --max-failures {args.max_failures}; "
            f"see {summary.errors_dir}\n"
        )
        return EXIT_FAILURES
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

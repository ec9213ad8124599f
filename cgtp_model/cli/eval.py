"""``cgtp-eval``: predictions and metrics of a trained checkpoint (or a baseline) on a store.

All logic lives in :func:`cgtp_model.infer.evaluate`; this module parses argv and prints a summary.
``--k`` defaults to 6 on a store whose manifest dataset is ``waymo`` (Waymo scores 6 pairs, taken by
NMS) and to 25 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from cgtp_data.errors import CgtpError
from cgtp_model.cli._common import EXIT_OK, EXIT_USAGE, setup_logging
from cgtp_model.config import InferConfig

EVAL_MODELS = ("checkpoint", "constant-velocity")
WAYMO_NUM_PAIRS = 6
DEFAULT_NUM_PAIRS = 25


def default_num_pairs(dataset: str) -> int:
    """Pairs per sample when ``--k`` is not given: 6 (after NMS) for Waymo, all 25 otherwise."""
    return WAYMO_NUM_PAIRS if dataset == "waymo" else DEFAULT_NUM_PAIRS


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cgtp-eval",
        description="Predict every sample of a store and compute the joint metrics (minADE, minFDE, MR@2m, OR, CR), "
                    "per-agent marginal metrics and the official single-agent Argoverse forms at K=6; on a Waymo "
                    "store also the Waymo forms at 2 Hz (speed-scaled MR, minADE, minFDE at 3/5/8 s, mAP with the "
                    "2021 and the 2024-03 buckets, Waymo's true-box overlap). Writes predictions.parquet and "
                    "metrics.json into --out.",
        allow_abbrev=False, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint of cgtp-train (required unless "
                                                                  "--model constant-velocity)")
    p.add_argument("--shards", type=Path, required=True, help="store to evaluate")
    p.add_argument("--model", choices=EVAL_MODELS, default="checkpoint",
                   help="'checkpoint' evaluates --checkpoint (any model of cgtp-train); 'constant-velocity' "
                        "the baseline")
    p.add_argument("--k", type=int, choices=(25, 6), default=None,
                   help="pairs per sample: all 25, or 6 after NMS (default: 6 on a Waymo store, else 25)")
    p.add_argument("--nms-threshold", type=float, default=None,
                   help="NMS distance on pair endpoints, metres (default: the checkpoint's config, 2.0)")
    p.add_argument("--batch-size", type=int, default=64, help="samples per inference batch")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--amp", action="store_true", help="bfloat16 autocast (CUDA, or CPU with avx512_bf16/AMX)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: next to the checkpoint, "
                                                           "eval-<store name>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    if args.model == "checkpoint" and args.checkpoint is None:
        parser.error("--checkpoint is required unless --model constant-velocity")
    from cgtp_model.baselines.constant_velocity import ConstantVelocity
    from cgtp_model.data import open_store
    from cgtp_model.infer import evaluate
    from cgtp_model.train import load_checkpoint, model_from_checkpoint

    try:
        device = torch.device(args.device)
        extra: dict[str, object] = {}
        nms = 2.0
        if args.model == "constant-velocity":
            predictor: object = ConstantVelocity(open_store(args.shards).dims.t_fut)
            extra["model"] = "constant-velocity"
            out = args.out or Path("runs") / "constant-velocity" / f"eval-{args.shards.name}"
        else:
            state = load_checkpoint(args.checkpoint, device)
            predictor = model_from_checkpoint(state, device)
            nms = float(state["config"]["infer"]["nms_threshold_m"])
            extra.update(model=state["model_name"], checkpoint=str(args.checkpoint), epoch=state["epoch"],
                         train_store=state["store"])
            out = args.out or args.checkpoint.parent.parent / f"eval-{args.shards.name}"
        num_pairs = args.k if args.k is not None else default_num_pairs(open_store(args.shards).manifest.dataset)
        config = InferConfig(num_pairs=num_pairs, batch_size=args.batch_size, amp=args.amp,
                             nms_threshold_m=args.nms_threshold if args.nms_threshold is not None else nms)
        summary = evaluate(predictor, args.shards, config, device, out, extra, progress=not args.no_progress)  # type: ignore[arg-type]
    except (CgtpError, OSError, RuntimeError) as exc:
        sys.stderr.write(f"cgtp-eval: error: {exc}\n")
        return EXIT_USAGE
    m = summary.metrics
    print(f"cgtp-eval: {extra.get('model')} on {args.shards}, {m['num_samples']} samples "
          f"({summary.samples_per_s:.1f} samples/s), K = {m.get('num_pairs')}")
    for key in ("joint", "OR", "CR"):
        if key in m:
            print(f"  {key}: {json.dumps(m[key])}")
    for combination, sub in m.get("by_pair_type", {}).items():
        print(f"  {combination} ({sub['num_samples']} samples): joint {json.dumps(sub.get('joint'))}")
    if "waymo" in m:
        w = m["waymo"]
        shown = {k: w[k]["mean"] for k in w if isinstance(w[k], dict) and "mean" in w[k]}
        print(f"  waymo (K = {w.get('K')}, 2 Hz, mean over 3/5/8 s): {json.dumps(shown) if shown else w}")
    print(f"  predictions: {summary.predictions_path}")
    print(f"  metrics: {summary.metrics_path}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

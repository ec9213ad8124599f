"""``cgtp-train``: train CGTP or a baseline (TNT, LSTM-ED, VectorNet(noGNN), VectorNet) from a feature store.

Argument parsing only.

All logic lives in :func:`cgtp_model.train.train`; this module turns argv into a
:class:`~cgtp_model.train.TrainRequest`, prints a one-screen summary and returns an exit code.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

from cgtp_data.errors import CgtpError
from cgtp_model.cli._common import EXIT_OK, EXIT_USAGE, ensure_sample_store, setup_logging
from cgtp_model.config import DEFAULT_TRAIN_CONFIG, PIPELINES_DIR, ModelName, load_run_config

SAMPLE_EPOCHS = 2
"""Epochs of the brief run on the built-in sample (no --shards and no --epochs)."""


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _store(text: str) -> Path | str:
    """A store directory, or a URL (``s3://bucket/st``) read through fsspec."""
    from cgtp_data.store.fs import parse_location

    try:
        return parse_location(text)
    except CgtpError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def default_config_path(model_name: str | None) -> Path:
    """``pipelines/train_<model>.toml`` of ``--model`` (``-`` read as ``_``), else ``pipelines/train_cgtp.toml``."""
    if model_name is not None:
        path = PIPELINES_DIR / f"train_{model_name.replace('-', '_')}.toml"
        if path.is_file():
            return path
    return DEFAULT_TRAIN_CONFIG


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cgtp-train",
        description="Train CGTP or a baseline (TNT, LSTM-ED, VectorNet(noGNN), VectorNet) on a feature store. "
                    "Defaults are the paper's: Adam, lr 5e-3 "
                    "halved every 30 epochs, batch 64. With no --shards, trains briefly on the store built from "
                    "the built-in synthetic sample (RUN_DIR/sample_store, built by cgtp-preprocess).",
        allow_abbrev=False, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--shards", type=_store, default=None,
                   help="training store (directory with manifest.json, or a URL such as s3://bucket/store)")
    p.add_argument("--val-shards", type=_store, default=None, help="validation store; adds val losses and joint "
                                                                  "minADE/minFDE/MR per epoch")
    p.add_argument("--config", type=Path, default=None,
                   help="run config TOML (default: pipelines/train_<model>.toml for --model, else "
                        "pipelines/train_cgtp.toml)")
    p.add_argument("--model", choices=[m.value for m in ModelName], default=None,
                   help="method to train (default: the config's model_name)")
    p.add_argument("--epochs", type=_positive, default=None, help="epochs (default: config; 2 on the sample)")
    p.add_argument("--batch-size", type=_positive, default=None, help="batch size per rank (default: config)")
    p.add_argument("--lr", type=float, default=None, help="initial learning rate (default: config)")
    p.add_argument("--num-workers", type=int, default=None, help="DataLoader workers (default: config)")
    p.add_argument("--seed", type=int, default=None, help="seed of init, data order and RNGs (default: config)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--amp", action=argparse.BooleanOptionalAction, default=None,
                   help="bfloat16 autocast on CUDA or CPU (default: config)")
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                   help="torch.compile on CUDA (default: config)")
    p.add_argument("--out", type=Path, default=None, help="run directory (default: runs/<model>)")
    p.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoints/last.pt")
    p.add_argument("--save-every-steps", type=int, default=None,
                   help="also checkpoint every N steps (default: config; 0 = epoch ends only)")
    p.add_argument("--max-steps", type=_positive, default=None, help="stop after N steps in this process")
    p.add_argument("--limit-row-groups", type=_positive, default=None,
                   help="read at most N row groups per epoch (smoke runs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.verbose)
    from cgtp_model.train import TrainRequest, train

    try:
        config = load_run_config(args.config or default_config_path(args.model))
        train_over = {k: v for k, v in {
            "epochs": args.epochs, "batch_size": args.batch_size, "lr": args.lr, "num_workers": args.num_workers,
            "seed": args.seed, "amp": args.amp, "compile": args.compile,
            "save_every_steps": args.save_every_steps}.items() if v is not None}
        model_name = args.model or config.model_name
        out = args.out or Path("runs") / model_name
        shards = args.shards
        if shards is None:
            shards = ensure_sample_store(out)
            train_over.setdefault("epochs", SAMPLE_EPOCHS)
        config = config.replace(model_name=model_name, train=dataclasses.replace(config.train, **train_over))
        summary = train(TrainRequest(shards=shards, val_shards=args.val_shards, out_dir=out, config=config,
                                     device=args.device, resume=args.resume, max_steps=args.max_steps,
                                     limit_units=args.limit_row_groups, progress=not args.no_progress))
    except (CgtpError, RuntimeError, OSError) as exc:
        sys.stderr.write(f"cgtp-train: error: {exc}\n")
        return EXIT_USAGE
    if int(os.environ.get("RANK", "0")) != 0:
        return EXIT_OK
    last = summary.last_metrics
    print(f"cgtp-train: {model_name} on {shards}")
    print(f"  epochs done {summary.epochs_done}/{config.train.epochs}, steps {summary.global_step}"
          f"{' (stopped by --max-steps)' if summary.stopped_early else ''}")
    print(f"  {summary.samples} samples in {summary.seconds:.1f} s = {summary.samples_per_s:.1f} samples/s")
    if last:
        shown = {k: round(v, 4) for k, v in last.items() if isinstance(v, float) and ("loss" in k or "min" in k
                                                                                      or "MR" in k)}
        print(f"  last epoch: {shown}")
    print(f"  checkpoint: {summary.checkpoint}")
    print(f"  metrics: {out / 'metrics.csv'}, tensorboard: {out / 'tensorboard'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

"""Shared CLI plumbing of ``cgtp-train`` and ``cgtp-eval`` (exit codes, logging, sample store)."""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Final

EXIT_OK: Final = 0
EXIT_FAILURES: Final = 1
EXIT_USAGE: Final = 2

SAMPLE_STORE_DIR: Final = "sample_store"
"""Where ``cgtp-train`` with no ``--shards`` builds the store of the built-in sample: ``RUN_DIR/sample_store``."""


def setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def ensure_sample_store(out_dir: Path) -> Path:
    """The store built from the built-in synthetic sample, made on first use.

    ``cgtp_model`` may import only ``cgtp_data.store``, so the store is built by running the
    ``cgtp-preprocess`` console script (``--dataset synthetic``, no ``--raw-dir``) in a subprocess
    into ``out_dir/sample_store``; an existing complete store there is reused.

    Raises:
        RuntimeError: the preprocessing command failed (its output is in the message).
    """
    store = out_dir / SAMPLE_STORE_DIR
    if (store / "manifest.json").is_file():
        return store
    exe = shutil.which("cgtp-preprocess")
    cmd = ([exe] if exe else [sys.executable, "-c", "import sys; from cgtp_data.cli.preprocess import main; "
                                             "sys.exit(main())"])
    cmd += ["--dataset", "synthetic", "--out", str(store)]
    logging.getLogger(__name__).info("no --shards: building the sample store with %s", " ".join(cmd))
    out_dir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0 or not (store / "manifest.json").is_file():
        raise RuntimeError(f"building the sample store failed (exit {proc.returncode}): {' '.join(cmd)}\n"
                           f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return store

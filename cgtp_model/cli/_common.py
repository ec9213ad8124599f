"""Shared CLI plumbing of ``cgtp-train`` and ``cgtp-eval``: the sample store, and the glue of every CLI.

Flags, help, logging, exit codes and signals come from :mod:`cgtp_data.cli._common`, so the five CLIs
behave as one tool; that module explains why the model CLIs import it (argv glue only, no data logic).
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Final

from cgtp_data.cli._common import EXIT_FAILURES, EXIT_OK, EXIT_USAGE, setup_logging

__all__ = ["EXIT_FAILURES", "EXIT_OK", "EXIT_USAGE", "SAMPLE_STORE_DIR", "ensure_sample_store", "setup_logging"]

SAMPLE_STORE_DIR: Final = "sample_store"
"""Where ``cgtp-train`` with no ``--shards`` builds the store of the built-in sample: ``RUN_DIR/sample_store``."""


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
    cmd += ["--dataset", "synthetic", "--out", str(store), "--no-progress"]
    logging.getLogger(__name__).info("no --shards: building the sample store with %s", " ".join(cmd))
    out_dir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0 or not (store / "manifest.json").is_file():
        raise RuntimeError(f"building the sample store failed (exit {proc.returncode}): {' '.join(cmd)}\n"
                           f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return store

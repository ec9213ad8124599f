"""Helpers shared by the command-line entry points (argv handling only)."""

from __future__ import annotations

import logging
import sys

EXIT_OK = 0
EXIT_FAILURES = 1
EXIT_USAGE = 2


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def not_implemented(command: str) -> int:
    sys.stderr.write(f"{command}: not yet implemented\n")
    return EXIT_USAGE

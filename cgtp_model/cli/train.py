"""`cgtp-train` entry point."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    sys.stderr.write("cgtp-train: not yet implemented\n")
    return 2

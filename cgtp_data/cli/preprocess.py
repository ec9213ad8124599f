"""`cgtp-preprocess` entry point."""

from __future__ import annotations

from cgtp_data.cli._common import not_implemented


def main(argv: list[str] | None = None) -> int:
    return not_implemented("cgtp-preprocess")

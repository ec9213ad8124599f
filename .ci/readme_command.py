"""Print the README's Nth command (1: install and main job, 2: tests), the bash block that follows the Nth
``<!-- excerpt: .ci/run runs these two ...`` marker, so that CI runs the commands exactly as a user reads them."""

from __future__ import annotations

import sys
from pathlib import Path

MARKER = "<!-- excerpt: .ci/run runs these two"


def readme_command(readme: Path, n: int) -> str:
    lines = readme.read_text().splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(MARKER)]
    if len(starts) < n:
        raise SystemExit(f"{readme}: {len(starts)} command markers ({MARKER!r}), command {n} asked for")
    i = starts[n - 1] + 1
    if not lines[i].startswith("```"):
        raise SystemExit(f"{readme}:{i + 1}: a code block must follow the marker of command {n}")
    end = next((j for j in range(i + 1, len(lines)) if lines[j].startswith("```")), None)
    if end is None or end != i + 2:
        raise SystemExit(f"{readme}:{i + 1}: command {n} must be one line in its own code block")
    return lines[i + 1]


if __name__ == "__main__":
    print(readme_command(Path(__file__).resolve().parents[1] / "README.md", int(sys.argv[1])))

"""The README's walk-through and Python snippet run as written (issue 10: a README a researcher can follow)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO_ROOT

README = REPO_ROOT / "README.md"


def marked_block(name: str, language: str) -> str:
    """The fenced ``language`` code between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in the README."""
    text = README.read_text()
    match = re.search(rf"<!-- {name}:begin -->\s*```{language}\n(.*?)```\s*<!-- {name}:end -->", text, re.S)
    assert match, f"{README}: no ```{language} block between <!-- {name}:begin --> and <!-- {name}:end -->"
    return match.group(1)


def _env() -> dict[str, str]:
    """The console scripts of this interpreter's environment first on PATH, and this checkout importable."""
    scripts = Path(sys.executable).parent
    if shutil.which("cgtp-train", path=str(scripts)) is None:
        pytest.skip(f"the console scripts are not installed next to {sys.executable} (pip install -e .)")
    env = dict(os.environ)
    env["PATH"] = f"{scripts}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["MPLBACKEND"] = "Agg"
    return env


@pytest.mark.unit
def test_the_walkthrough_names_only_what_it_creates() -> None:
    script = marked_block("walkthrough", "bash")
    commands = [line for line in script.splitlines() if line.strip() and not line.startswith("#")]
    assert [c.split()[0] for c in commands] == (["cgtp-synth"] * 4 + ["cgtp-preprocess"] * 3 + ["cgtp-shards"]
                                                 + ["cgtp-train"] + ["cgtp-eval"] * 2 + ["cgtp-shards"] * 2)
    for store in re.findall(r"stores/[\w-]+", script):
        assert f"--out {store}" in script, f"{store} is used but no command creates it"


@pytest.mark.slow
@pytest.mark.integration
def test_the_walkthrough_runs_as_written(tmp_path: Path) -> None:
    env = _env()
    script = marked_block("walkthrough", "bash")
    run = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=1800)
    assert run.returncode == 0, f"stdout:\n{run.stdout[-4000:]}\nstderr:\n{run.stderr[-4000:]}"
    for path in ("scene1.png", "pred.png", "runs/cgtp/checkpoints/best.pt", "runs/cgtp/metrics.csv",
                 "runs/cgtp/eval-synth-val/metrics.json", "runs/cgtp/eval-synth-test/predictions.parquet"):
        assert (tmp_path / path).is_file(), path
    assert (tmp_path / "pred.png").read_bytes()[:4] == b"\x89PNG"
    assert "no labels in this store" in run.stdout  # the test split
    assert "sample synthetic/1001/" in run.stdout  # show's first line: the sample id the plot step uses

    snippet = marked_block("python-snippet", "python")
    assert len(snippet.strip().splitlines()) <= 10
    py = subprocess.run([sys.executable, "-c", snippet], cwd=tmp_path, env=env, capture_output=True, text=True,
                        timeout=300)
    assert py.returncode == 0, py.stderr
    lines = py.stdout.splitlines()
    assert lines[0].startswith("24 StoreDims(t_obs=20, t_fut=30")
    assert lines[-2:] == ["(24, 30, 2)", "(24, 1200, 2)"]

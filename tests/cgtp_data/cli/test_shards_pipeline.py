"""`cgtp-shards` on stores made by `cgtp-preprocess`: real Argoverse 1 sequences, and the built-in sample."""

from __future__ import annotations

import importlib.util
import io
import json
from pathlib import Path

import pytest

from cgtp_data.cli.preprocess import main as preprocess
from cgtp_data.cli.shards import main as shards


def _run(*argv: str) -> tuple[int, str]:
    out = io.StringIO()
    return shards(list(argv), out=out), out.getvalue()


def _every_subcommand(store: Path, tmp_path: Path) -> dict[str, object]:
    code, text = _run("validate", str(store))
    assert code == 0, text
    for cmd in ("ls", "info", "errors"):
        assert _run(cmd, str(store))[0] == 0
    assert _run("show", str(store), "--index", "0")[0] == 0
    code, text = _run("stats", str(store), "--json", "--plot", str(tmp_path / "plots"))
    assert code == 0
    assert _run("plot", str(store), "--index", "0", "--out", str(tmp_path / "s.png"))[0] == 0
    assert (tmp_path / "s.png").stat().st_size > 10_000
    stats = json.loads(text)
    assert isinstance(stats, dict)
    return stats


@pytest.mark.integration
def test_real_argoverse_store_without_map(shared_data: Path, tmp_path: Path) -> None:
    raw = shared_data / "argoverse1" / "forecasting_sample"
    out = tmp_path / "store"
    assert preprocess(["--dataset", "argoverse", "--raw-dir", str(raw), "--out", str(out), "--no-map",
                       "--limit", "5", "--no-progress"]) == 0
    stats = _every_subcommand(out, tmp_path)
    assert stats["num_samples"] == 5
    agents = stats["agents"]
    assert isinstance(agents, dict)
    assert agents["agent_a"]["fallback_rate"] == 1.0  # --no-map: the virtual lane everywhere


@pytest.mark.integration
def test_builtin_sample_store(tmp_path: Path) -> None:
    if importlib.util.find_spec("cgtp_data.sample_data") is None:
        pytest.skip("the built-in sample (cgtp_data.sample_data) is not there yet")
    out = tmp_path / "store"
    assert preprocess(["--dataset", "argoverse", "--out", str(out), "--limit", "20", "--no-progress"]) == 0
    stats = _every_subcommand(out, tmp_path)
    assert 0 < int(stats["num_samples"]) <= 20  # type: ignore[call-overload]

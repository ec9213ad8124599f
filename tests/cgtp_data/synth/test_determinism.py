"""Same seed and arguments give byte-identical output, whatever the number of workers."""

from __future__ import annotations

from pathlib import Path

import pytest

from cgtp_data.synth.config import KindChoice, SynthConfig
from cgtp_data.synth.generator import generate


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.integration
def test_same_bytes_for_any_jobs(tmp_path: Path) -> None:
    outs = []
    for jobs in (1, 2):
        out = tmp_path / f"j{jobs}"
        generate(SynthConfig(out_dir=out, num_scenes=10, seed=5, kind=KindChoice.MIXED, jobs=jobs))
        outs.append(_files(out))
    assert outs[0].keys() == outs[1].keys()
    assert len(outs[0]) == 10 + 2
    for name in outs[0]:
        assert outs[0][name] == outs[1][name], name


@pytest.mark.unit
def test_seed_changes_output(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    generate(SynthConfig(out_dir=a, num_scenes=2, seed=1))
    generate(SynthConfig(out_dir=b, num_scenes=2, seed=2))
    assert (a / "data" / "1.csv").read_bytes() != (b / "data" / "1.csv").read_bytes()


@pytest.mark.unit
def test_refuses_non_empty_out_without_overwrite(tmp_path: Path) -> None:
    from cgtp_data.errors import ConfigError

    out = tmp_path / "o"
    generate(SynthConfig(out_dir=out, num_scenes=1, seed=1))
    with pytest.raises(ConfigError, match="--overwrite"):
        generate(SynthConfig(out_dir=out, num_scenes=1, seed=1))
    generate(SynthConfig(out_dir=out, num_scenes=1, seed=1, overwrite=True))
    (out / "mine.txt").write_text("x")
    with pytest.raises(ConfigError, match="did not write"):
        generate(SynthConfig(out_dir=out, num_scenes=1, seed=1, overwrite=True))

"""The built-in sample: made once in the cache folder, atomically, and reused."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from cgtp_data import sample_data
from cgtp_data.datasets.synthetic.sidecar import DATA_DIR, MAP_DIR, SIDECAR_NAME, SYNTH_MAP_FILE


@pytest.mark.integration
def test_builtin_sample_is_made_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CGTP_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(sample_data, "SAMPLE_SCENES", 6)
    results: list[Path] = []
    threads = [threading.Thread(target=lambda: results.append(sample_data.builtin_sample_dir())) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 2 and results[0] == results[1] == tmp_path / "cache" / sample_data.SAMPLE_VERSION
    root = results[0]
    assert (root / MAP_DIR / SYNTH_MAP_FILE).is_file() and (root / SIDECAR_NAME).is_file()
    files = sample_data.builtin_sample_files()
    assert [p.stem for p in files] == [str(i) for i in range(1, 7)]
    stamp = (root / DATA_DIR / "1.csv").stat().st_mtime_ns
    assert sample_data.builtin_sample_dir() == root  # reused, not regenerated
    assert (root / DATA_DIR / "1.csv").stat().st_mtime_ns == stamp
    leftovers = [p.name for p in (tmp_path / "cache").iterdir() if p.name != sample_data.SAMPLE_VERSION]
    assert leftovers == []

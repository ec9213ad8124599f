"""The scene CSVs and the sidecar, read with pandas / pyarrow only: the exact Argoverse 1 format."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from cgtp_data.datasets.synthetic.sidecar import DATA_DIR, SIDECAR_NAME, SIDECAR_SCHEMA

HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"
TRACK_ID = re.compile(r"^00000000-0000-0000-0000-0000000\d{5}$")


def _csvs(synth_dir: Path) -> list[Path]:
    return sorted((synth_dir / DATA_DIR).glob("*.csv"), key=lambda p: int(p.stem))


@pytest.mark.unit
def test_csv_format(synth_dir: Path) -> None:
    files = _csvs(synth_dir)
    assert [p.stem for p in files] == [str(i) for i in range(1, 17)]
    for path in files:
        assert path.read_text(encoding="utf-8").split("\n", 1)[0] == HEADER
        df = pd.read_csv(path)
        assert list(df.columns) == HEADER.split(",")
        assert df["TIMESTAMP"].dtype == np.float64 and df["X"].dtype == np.float64
        assert set(df["CITY_NAME"]) == {"SYN"}
        assert set(df["OBJECT_TYPE"]) == {"AGENT", "AV", "OTHERS"}
        assert df["TRACK_ID"].map(lambda s: bool(TRACK_ID.match(s))).all()
        stamps = np.sort(df["TIMESTAMP"].unique())
        assert len(stamps) == 50
        assert np.allclose(np.diff(stamps), 0.1, atol=0.005)
        # sorted by timestamp, then track id
        key = list(zip(df["TIMESTAMP"], df["TRACK_ID"], strict=True))
        assert key == sorted(key)
        assert not df.duplicated(["TIMESTAMP", "TRACK_ID"]).any()
        for role in ("AGENT", "AV"):
            track = df[df["OBJECT_TYPE"] == role]
            assert track["TRACK_ID"].nunique() == 1
            assert len(track) == 50  # complete
        others = df[df["OBJECT_TYPE"] == "OTHERS"].groupby("TRACK_ID").size()
        assert len(others) >= 1 and (others <= 50).all()


@pytest.mark.unit
def test_background_tracks_enter_leave_and_drop(synth_dir: Path) -> None:
    partial = 0
    gaps = 0
    for path in _csvs(synth_dir):
        df = pd.read_csv(path)
        stamps = np.sort(df["TIMESTAMP"].unique())
        for _, track in df[df["OBJECT_TYPE"] == "OTHERS"].groupby("TRACK_ID"):
            steps = np.searchsorted(stamps, track["TIMESTAMP"].to_numpy())
            partial += int(len(steps) < 50)
            gaps += int(np.any(np.diff(steps) > 1))
    assert partial > 0 and gaps > 0


@pytest.mark.unit
def test_tracking_noise_is_realistic(synth_dir: Path) -> None:
    """Second differences of A's track: a few centimetres, well below 0.3 m (AV: about a centimetre)."""
    for path in _csvs(synth_dir):
        df = pd.read_csv(path)
        for role, hi in (("AGENT", 0.3), ("AV", 0.1)):
            xy = df[df["OBJECT_TYPE"] == role][["X", "Y"]].to_numpy()
            jitter = np.abs(np.diff(xy, n=2, axis=0))
            assert 0.001 < float(np.median(jitter)) < hi


@pytest.mark.unit
def test_sidecar(synth_dir: Path) -> None:
    table = pq.read_table(synth_dir / SIDECAR_NAME)
    assert table.schema.equals(SIDECAR_SCHEMA)
    rows = table.to_pylist()
    assert [r["scene_id"] for r in rows] == [p.stem for p in _csvs(synth_dir)]
    assert {r["interaction"] for r in rows} <= {"cut-in", "yield", "merge", "left-turn"}
    for r in rows:
        assert 3.5 < r["agent_length_m"] < 7.0 and 1.5 < r["agent_width_m"] < 2.5
        assert 3.5 < r["av_length_m"] < 7.0 and 1.5 < r["av_width_m"] < 2.5
        if r["interaction"] == "left-turn":
            assert r["is_junction"]

"""Synthetic adapter: Argoverse 1 files plus the sidecar's interaction, junction flag and boxes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cgtp_data.datasets.base import AdapterOptions, adapter_class
from cgtp_data.datasets.synthetic import adapter as synthetic_module
from cgtp_data.datasets.synthetic.adapter import SidecarRow, SyntheticAdapter
from cgtp_data.datasets.synthetic.sidecar import SIDECAR_NAME, SYNTH_MAP_FILE
from cgtp_data.errors import MissingMapError, RawDataError, SceneError
from cgtp_data.scene import DatasetName
from tests.cgtp_data.datasets.argoverse.av1_files import sequence_rows, write_csv, write_fork_map

SCENES = ["syn_000001", "syn_000002"]


def _sidecar_rows(scene_ids: list[str]) -> dict[str, list[Any]]:
    n = len(scene_ids)
    return {
        "scene_id": scene_ids,
        "interaction": ["cut-in", "yield"][:n] + ["merge"] * max(0, n - 2),
        "is_junction": [False, True][:n] + [False] * max(0, n - 2),
        "near_miss": [True] + [False] * (n - 1),
        "agent_length_m": [4.6] * n,
        "agent_width_m": [1.9] * n,
        "av_length_m": [5.2] * n,
        "av_width_m": [2.1] * n,
        "seed": list(range(n)),
    }


def _write_synth(root: Path, sidecar: dict[str, list[Any]] | None = None, with_map: bool = True) -> Path:
    for scene_id in SCENES:
        write_csv(root / "data" / f"{scene_id}.csv", sequence_rows(city="SYN"))
    if with_map:
        write_fork_map(root / "map", "SYN", "10001")
        assert (root / "map" / SYNTH_MAP_FILE).is_file()
    table = pa.table(sidecar if sidecar is not None else _sidecar_rows(SCENES))
    pq.write_table(table, root / SIDECAR_NAME)
    return root


def _options(raw_dir: Path, **kw: object) -> AdapterOptions:
    base: dict[str, object] = dict(raw_dir=raw_dir, map_dir=None, use_map=True, split="train", t_obs=20, t_fut=30)
    base.update(kw)
    return AdapterOptions(**base)  # type: ignore[arg-type]


@pytest.mark.unit
def test_registry_gives_the_synthetic_adapter() -> None:
    assert adapter_class(DatasetName.SYNTHETIC) is SyntheticAdapter


@pytest.mark.unit
def test_scenes_carry_sidecar_facts_and_the_default_map(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = _write_synth(tmp_path)
    (root / "stray.csv").write_text("not a scene")  # outside data/: not listed
    reads: list[Path] = []
    real = synthetic_module.read_sidecar

    def counting(path: Path) -> dict[str, SidecarRow]:
        reads.append(path)
        return real(path)

    monkeypatch.setattr(synthetic_module, "read_sidecar", counting)
    adapter = SyntheticAdapter(_options(root))
    sources = adapter.list_sources()
    assert [s.relative for s in sources] == [f"data/{s}.csv" for s in SCENES]
    first, second = (adapter.load_scene(s) for s in sources)
    assert len(reads) == 1  # the sidecar is read once
    assert first.dataset is DatasetName.SYNTHETIC and first.city == "SYN" and first.scene_id == SCENES[0]
    assert (first.interaction, first.is_junction) == ("cut-in", False)
    assert (second.interaction, second.is_junction) == ("yield", True)
    assert first.extra == {"near_miss": "true", "seed": "0"}
    assert first.track_a.box_length_width_m == (4.6, 1.9)
    assert first.track_b.box_length_width_m == (5.2, 2.1)
    assert all(t.box_length_width_m is None for t in first.tracks if t.dataset_type == "OTHERS")
    assert first.lane_graph is not None and first.lane_graph is second.lane_graph
    assert first.sample_id == f"synthetic/{SCENES[0]}/agent/av"


@pytest.mark.unit
def test_no_map_and_explicit_map_dir(tmp_path: Path) -> None:
    root = _write_synth(tmp_path / "synth", with_map=False)
    adapter = SyntheticAdapter(_options(root, use_map=False))
    assert adapter.load_scene(adapter.list_sources()[0]).lane_graph is None
    with pytest.raises(MissingMapError) as info:
        SyntheticAdapter(_options(root)).load_scene(adapter.list_sources()[0])
    assert SYNTH_MAP_FILE in str(info.value) and "--no-map" in str(info.value)
    write_fork_map(tmp_path / "elsewhere", "SYN", "10001")
    other = SyntheticAdapter(_options(root, map_dir=tmp_path / "elsewhere"))
    assert other.load_scene(other.list_sources()[0]).lane_graph is not None


def _sidecar_without(column: str) -> dict[str, list[Any]]:
    rows = _sidecar_rows(SCENES)
    del rows[column]
    return rows


def _sidecar_with(column: str, values: list[object]) -> dict[str, list[Any]]:
    rows = _sidecar_rows(SCENES)
    rows[column] = values
    return rows


BAD_SIDECARS = [
    ("scene-missing-from-sidecar", _sidecar_rows(SCENES[:1]), SceneError, "has no row in"),
    ("missing-column", _sidecar_without("av_width_m"), RawDataError, "lacks column(s) ['av_width_m']"),
    ("duplicate-scene", _sidecar_with("scene_id", [SCENES[0], SCENES[0]]), RawDataError, "more than once"),
    ("null-value", _sidecar_with("interaction", ["cut-in", None]), RawDataError, "null values"),
    ("zero-box", _sidecar_with("agent_length_m", [0.0, 4.5]), RawDataError, "non-positive or non-finite box"),
    ("wrong-type", _sidecar_with("is_junction", ["maybe", "no"]), RawDataError, "does not match its schema"),
]


@pytest.mark.unit
@pytest.mark.parametrize(("sidecar", "error", "words"), [c[1:] for c in BAD_SIDECARS], ids=[c[0] for c in BAD_SIDECARS])
def test_bad_sidecar(tmp_path: Path, sidecar: dict[str, list[Any]], error: type[Exception], words: str) -> None:
    root = _write_synth(tmp_path, sidecar=sidecar)
    adapter = SyntheticAdapter(_options(root))
    sources = adapter.list_sources()
    with pytest.raises(error) as info:
        for source in sources:
            adapter.load_scene(source)
    assert SIDECAR_NAME in str(info.value) and words in str(info.value)


@pytest.mark.unit
def test_absent_sidecar(tmp_path: Path) -> None:
    root = _write_synth(tmp_path)
    (root / SIDECAR_NAME).unlink()
    adapter = SyntheticAdapter(_options(root))
    with pytest.raises(RawDataError, match="sidecar table not found"):
        adapter.load_scene(adapter.list_sources()[0])


def _hidden_sidecar(**override: list[Any]) -> dict[str, list[Any]]:
    """Scene 1 with hidden-intention labels (B goes, p 0.3), scene 2 a classic scene (nulls)."""
    rows: dict[str, list[Any]] = _sidecar_rows(SCENES)
    ends = [[[1.0, 2.0], [3.0, 4.0]], [[5.0, 6.0], [7.0, 8.0]]]
    rows.update(latent_decision=[True, None], decision_probability=[0.3, None], joint_mode=["b-cuts-in", None],
                decision_step=[25, None], mode_endpoints_xy=[ends, None], twin_scene_id=[None, None])
    rows.update(override)
    return rows


@pytest.mark.unit
def test_hidden_intention_labels_reach_the_scene(tmp_path: Path) -> None:
    root = _write_synth(tmp_path, sidecar=_hidden_sidecar())
    adapter = SyntheticAdapter(_options(root))
    first, second = (adapter.load_scene(s) for s in adapter.list_sources())
    assert first.intention is not None and second.intention is None
    assert (first.intention.latent_decision, first.intention.decision_probability, first.intention.joint_mode) == (
        True, 0.3, "b-cuts-in")
    assert first.intention.mode_endpoints_xy.tolist() == [[[1.0, 2.0], [3.0, 4.0]], [[5.0, 6.0], [7.0, 8.0]]]
    # labels are labels: a test split has none
    test = SyntheticAdapter(_options(root, split="test"))
    assert test.load_scene(test.list_sources()[0]).intention is None


BAD_HIDDEN = [
    ("decision-without-probability", {"decision_probability": [None, None]}, "has a latent decision but no"),
    ("probability-one", {"decision_probability": [1.0, None]}, "outside (0, 1)"),
    ("endpoints-nan", {"mode_endpoints_xy": [[[[1.0, float("nan")], [3.0, 4.0]], [[5.0, 6.0], [7.0, 8.0]]], None]},
     "non-finite values"),
    ("endpoints-bad-shape", {"mode_endpoints_xy": [[[[1.0, 2.0]], [[3.0, 4.0]]], None]}, "does not match its schema"),
]


@pytest.mark.unit
@pytest.mark.parametrize(("override", "words"), [c[1:] for c in BAD_HIDDEN], ids=[c[0] for c in BAD_HIDDEN])
def test_bad_hidden_labels(tmp_path: Path, override: dict[str, list[Any]], words: str) -> None:
    root = _write_synth(tmp_path, sidecar=_hidden_sidecar(**override))
    adapter = SyntheticAdapter(_options(root))
    with pytest.raises(RawDataError) as info:
        adapter.load_scene(adapter.list_sources()[0])
    assert SIDECAR_NAME in str(info.value) and words in str(info.value)

"""`cgtp-preprocess`: bad inputs end in the error table, exit codes, usage errors, the built-in sample."""

from __future__ import annotations

from pathlib import Path

import pytest

from cgtp_data.cli.preprocess import main
from cgtp_data.store.manifest import read_manifest
from cgtp_data.store.reader import FeatureStore
from tests.cgtp_data.store.fakes import AV1_HEADER, av1_rows, write_av1_csv, write_av1_map

T_FIRST_FUTURE = 20


def _drop_agent_points(rows: list[list[str]], keep_last: int) -> list[list[str]]:
    """AGENT observed only at the last ``keep_last`` observed steps (its future kept)."""
    t0 = sorted({float(r[0]) for r in rows})
    first_kept = t0[T_FIRST_FUTURE - keep_last]
    return [r for r in rows if r[2] != "AGENT" or float(r[0]) >= first_kept]


def _bad_cases() -> dict[str, tuple[str, list[list[str]] | None, str]]:
    """name -> (header, rows or None for an empty file, expected stage)."""
    good = av1_rows(7)
    nan = [list(r) for r in good]
    next(r for r in nan if r[2] == "AGENT")[3] = "nan"
    text = [list(r) for r in good]
    next(r for r in text if r[2] == "AV")[4] = "north"
    dup = [list(r) for r in good]
    agent_row = next(r for r in dup if r[2] == "AGENT")
    dup.append([agent_row[0], agent_row[1], "AGENT", "1001.0", "2000.0", "PIT"])
    return {
        "missing_column": (AV1_HEADER.replace(",Y", ""), [r[:4] + r[5:] for r in good], "read"),
        "misspelled_column": (AV1_HEADER.replace("OBJECT_TYPE", "OBJECT_TYP"), good, "read"),
        "nan_coordinates": (AV1_HEADER, nan, "read"),
        "non_numeric_coordinates": (AV1_HEADER, text, "read"),
        "no_agent": (AV1_HEADER, [r for r in good if r[2] != "AGENT"], "scene"),
        "no_av": (AV1_HEADER, [r for r in good if r[2] != "AV"], "scene"),
        "too_few_observed": (AV1_HEADER, _drop_agent_points(good, 1), "scene"),
        "duplicate_timestamps": (AV1_HEADER, dup, "read"),
        "empty_file": ("", None, "read"),
        "city_without_map": (AV1_HEADER, [[*r[:5], "MIA"] for r in good], "map"),
    }


@pytest.fixture(scope="module")
def bad_raw(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, str]]:
    root = tmp_path_factory.mktemp("bad")
    raw, maps = root / "data", root / "maps"
    write_av1_map(maps)  # PIT only
    for i in range(5):
        write_av1_csv(raw / f"good_{i}.csv", av1_rows(100 + i))
    stages = {}
    for name, (header, rows, stage) in _bad_cases().items():
        path = raw / f"bad_{name}.csv"
        if rows is None:
            path.write_text("")
        else:
            write_av1_csv(path, rows, header)
        stages[f"bad_{name}.csv"] = stage
    return raw, maps, stages


def _args(raw: Path, maps: Path, out: Path, *extra: str) -> list[str]:
    return ["--dataset", "argoverse", "--raw-dir", str(raw), "--map-dir", str(maps), "--out", str(out),
            "--no-progress", *extra]


@pytest.mark.integration
def test_every_bad_input_is_recorded_and_the_run_finishes(
    bad_raw: tuple[Path, Path, dict[str, str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw, maps, stages = bad_raw
    out = tmp_path / "store"
    assert main(_args(raw, maps, out)) == 0
    printed = capsys.readouterr().out
    assert "failures    10 in store" in printed and "KiB/sample" in printed and str(out) in printed
    store = FeatureStore(out)
    assert len(store) == 5
    errors = {e["source_file"]: e for e in store.read_errors().to_pylist()}
    assert sorted(errors) == sorted(stages)
    for name, stage in stages.items():
        error = errors[name]
        assert error["stage"] == stage, (name, error)
        assert name in error["reason"] and error["error_type"] and error["source_key"] == name
    assert "MIA" in errors["bad_city_without_map.csv"]["reason"]
    assert read_manifest(out).num_errors == 10


@pytest.mark.integration
def test_exit_1_beyond_max_failures(bad_raw: tuple[Path, Path, dict[str, str]], tmp_path: Path) -> None:
    raw, maps, _ = bad_raw
    assert main(_args(raw, maps, tmp_path / "a", "--max-failures", "9")) == 1
    assert main(_args(raw, maps, tmp_path / "b", "--max-failures", "10")) == 0


@pytest.mark.unit
def test_usage_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--dataset", "argoverse", "--out", str(tmp_path), "--frobnicate"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["--dataset", "nuscenes", "--out", str(tmp_path)])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["--dataset", "argoverse", "--out", str(tmp_path), "-j", "0"])
    assert exc.value.code == 2
    assert main(["--dataset", "waymo", "--out", str(tmp_path / "w"), "--no-progress"]) == 2
    assert "--raw-dir is required" in capsys.readouterr().err
    assert main(["--dataset", "argoverse", "--raw-dir", str(tmp_path / "missing"), "--out", str(tmp_path / "o"),
                 "--no-progress"]) == 2


@pytest.mark.unit
def test_help_documents_every_flag(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--dataset", "--raw-dir", "--map-dir", "--split", "--out", "-j", "--config", "--limit",
                 "--overwrite", "--no-map", "--max-failures", "--no-progress", "--json", "--version", "-q",
                 "--pair-types"):
        assert flag in text


@pytest.mark.integration
def test_other_config_refused_then_overwritten(bad_raw: tuple[Path, Path, dict[str, str]], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    raw, maps, _ = bad_raw
    out = tmp_path / "store"
    assert main(_args(raw, maps, out)) == 0
    assert main(_args(raw, maps, out, "--no-map")) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(_args(raw, maps, out, "--no-map", "--overwrite")) == 0
    assert read_manifest(out).config["features"]["use_map"] is False


@pytest.mark.integration
def test_builtin_sample_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("cgtp_data.sample_data")
    for dataset in ("argoverse", "synthetic"):
        out = tmp_path / dataset
        assert main(["--dataset", dataset, "--out", str(out), "--no-progress", "--limit", "20"]) == 0, dataset
        store = FeatureStore(out)
        assert len(store) > 0 and store.verify() == []
        assert store.manifest.dataset == dataset
        batch = next(store.iter_decoded())
        assert batch["agent_a.goal_xy"].shape[1:] == (1200, 2)
    assert "samples" in capsys.readouterr().out


@pytest.mark.integration
def test_pair_types_flag_overrides_the_config_and_is_hashed(shared_data: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    raw = shared_data / "waymo"
    base = ["--dataset", "waymo", "--raw-dir", str(raw), "--no-progress"]
    # default: vehicle pairs only. Both real pairs are pedestrian-vehicle, so nothing is written: exit 1.
    assert main([*base, "--out", str(tmp_path / "v")]) == 1
    captured = capsys.readouterr()
    assert "filtered    2 pairs left out" in captured.out and "left out by the pair-type filter" in captured.err
    manifest = read_manifest(tmp_path / "v")
    assert manifest.num_filtered == 2 and manifest.num_samples == 0 and manifest.config["pairs"]["types"] == ["vehicle"]
    assert main([*base, "--out", str(tmp_path / "all"), "--pair-types", "all"]) == 0
    everything = read_manifest(tmp_path / "all")
    assert everything.num_samples == 2 and everything.num_filtered == 0 and everything.config["pairs"]["types"] == []
    assert everything.config_hash != manifest.config_hash
    assert main([*base, "--out", str(tmp_path / "vp"), "--pair-types", "pedestrian, vehicle"]) == 0
    assert read_manifest(tmp_path / "vp").num_samples == 2  # both real pairs are a pedestrian and a vehicle
    assert main([*base, "--out", str(tmp_path / "x"), "--pair-types", "truck"]) == 2
    assert "unknown object type(s) ['truck']" in capsys.readouterr().err

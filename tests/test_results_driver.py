"""The results driver's notion of "the same run": which code and which order (benchmarks/results_table.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[1]


def _driver() -> ModuleType:
    spec = importlib.util.spec_from_file_location("results_table", REPO / "benchmarks" / "results_table.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["results_table"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.unit
def test_a_run_depends_on_the_loader_but_not_on_the_preprocessing_code() -> None:
    paths = _driver().training_code_paths()
    assert {"cgtp_model", "pipelines", "cgtp_data/store/reader.py", "cgtp_data/store/schema.py"} <= set(paths)
    assert not [p for p in paths if p.startswith(("cgtp_data/features", "cgtp_data/datasets", "cgtp_data/synth",
                                                  "cgtp_data/pipeline"))]
    assert all((REPO / p).exists() for p in paths)


@pytest.mark.unit
def test_seed_zero_of_the_compared_methods_trains_first() -> None:
    rt = _driver()
    names = [r.name for r in rt.training_order([*rt.RUNS, *rt.VARIANTS])]
    assert names[:2] == ["CGTP-s0", "TNT-s0"]
    assert set(names[2:4]) == {v.name for v in rt.VARIANTS}
    assert names[4:8] == ["CGTP-s1", "CGTP-s2", "TNT-s1", "TNT-s2"]
    assert sorted(names) == sorted(r.name for r in (*rt.RUNS, *rt.VARIANTS))


@pytest.mark.unit
def test_run_names_are_plain_distinct_file_names() -> None:
    import re

    rt = _driver()
    runs = [*rt.RUNS, *rt.VARIANTS]
    names = [r.name for r in runs]
    # recorded runs are committed under these names: no comma, quote, bracket or space in a repository path
    assert all(re.fullmatch(r"[A-Za-z0-9._-]+", n) for n in names), names
    assert len(set(names)) == len(names)
    assert {r.name for r in rt.VARIANTS} == {"CGTP_B_on_A_s_predicted_goals-s0", "CGTP_paper_normalisation-s0"}
    assert "VectorNet_noGNN-s0" in names and "VectorNet-s0" in names


def _finished_run(work: Path, name: str, identity: dict[str, object], eval_identity: dict[str, object]) -> None:
    import json

    out = work / "runs" / name
    out.mkdir(parents=True)
    (out / "run_identity.json").write_text(json.dumps(identity))
    (out / "metrics.csv").write_text("epoch,budget_used_s,val_MR6\n0,1800.0,0.4\n")
    (out / "train_done.json").write_text(json.dumps({"run": name, "identity": identity}))
    (work / "eval").mkdir(parents=True, exist_ok=True)
    (work / "eval" / f"{name}.json").write_text(json.dumps({"run": name, "identity": eval_identity}))


@pytest.mark.unit
def test_a_finished_run_is_recorded_and_restored_on_a_fresh_workdir_only_for_its_identity(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    rt = _driver()
    run = next(r for r in rt.RUNS if r.name == "TNT-s1")
    ours = {"budget_min": 30.0, "code": "c0de", "data": "da7a", "cpu": "X", "precision": "float32"}
    records = tmp_path / "records"
    _finished_run(tmp_path / "a", run.name, ours, eval_identity={**ours, "budget_min": 20.0})
    assert not rt.record_run(tmp_path / "a", run, records)  # its evaluation is of an older training
    best = tmp_path / "a" / "runs" / run.name / "checkpoints" / "best.pt"
    (tmp_path / "a" / "eval" / f"{run.name}.json").write_text(
        json.dumps({"run": run.name, "identity": ours, "checkpoint": str(best)}))
    assert rt.record_run(tmp_path / "a", run, records)
    assert sorted(p.name for p in (records / run.name).iterdir()) == [
        "eval.json", "metrics.csv", "run_identity.json", "train_done.json"]
    # no absolute path of this machine in the record (it is committed, and read on other machines)
    assert json.loads((records / run.name / "eval.json").read_text())["checkpoint"] == (
        f"runs/{run.name}/checkpoints/best.pt")

    fresh = tmp_path / "b"
    (fresh / "runs" / run.name / "checkpoints").mkdir(parents=True)  # a partial run the record supersedes
    monkeypatch.setattr(rt, "run_identity", lambda r, budget, stores: {**ours, "code": "other"})
    assert rt.restore_records(fresh, {}, [run], 30.0, records) == []
    assert not (fresh / "runs" / run.name / "train_done.json").exists()
    monkeypatch.setattr(rt, "run_identity", lambda r, budget, stores: dict(ours))
    assert rt.restore_records(fresh, {}, [run], 30.0, records) == [run.name]
    assert json.loads((fresh / "runs" / run.name / "train_done.json").read_text())["identity"] == ours
    assert json.loads((fresh / "eval" / f"{run.name}.json").read_text())["identity"] == ours
    assert [p.name for p in (fresh / "runs").iterdir() if "before-record" in p.name]
    assert rt._validation_value(fresh, run) == 0.4
    assert rt.restore_records(fresh, {}, [run], 30.0, records) == []  # already there

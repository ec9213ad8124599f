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

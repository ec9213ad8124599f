"""The results table of issue 12, built from nothing and resumable: benchmark, stores, trainings, evaluations, table.

    python benchmarks/results_table.py --workdir /tmp/cgtp-results               # everything, resumes
    python benchmarks/results_table.py --workdir /tmp/cgtp-results --write-docs  # also update the docs tables

Stages (each is skipped when its output is already complete, so a killed run resumes where it stopped):

1. **benchmark**: ``cgtp-synth --kind mixed-hidden`` (the four hidden-intention kinds, half at junctions) on the
   small map: ``--train-scenes`` (20,000) for training, ``--eval-scenes`` (2,000) each for validation and
   test, with disjoint seeds and disjoint scene ids.
2. **stores**: ``cgtp-preprocess --dataset synthetic`` of each (the test store keeps its labels: split "val").
3. **train**: every run of :data:`RUNS` and :data:`VARIANTS` with ``cgtp-train --max-minutes BUDGET
   --budget-clock cpu`` at one thread (``OMP_NUM_THREADS=1``), the shipped ``pipelines/train_*.toml`` unchanged
   (``amp = "auto"``: the precision this machine suits), ``--parallel`` runs at a time. The budget is CPU time of
   the training process (validation excluded), so runs that share the machine get the same compute. ``best.pt``
   is chosen on the validation store by joint minFDE at K = 6. Then the best of CGTP and its variants on
   validation joint MR@6 gets seeds 1 and 2 too. Seed 0 of CGTP, TNT and the variants trains first, then CGTP's
   and TNT's other seeds, then the other baselines (:func:`training_order`); a checkpoint every
   :data:`SAVE_EVERY_STEPS` steps bounds what a killed driver loses. Each run records its identity
   (``run_identity.json``: budget, the code the run executes, the stores' content, CPU, native bf16, precision,
   threads). Rerunning with a larger ``--budget-minutes`` resumes every
   run from its checkpoint to the new budget; a run made by other code or on another CPU is skipped (or, with
   ``--restart-stale``, moved aside and started again), never resumed into a mix.
4. **eval**: each run's ``best.pt`` (and constant velocity) on the test store, one inference at K = 25, then
   joint minADE / minFDE / MR at K = 1, 6 (NMS) and 25, OR, CR, mode coverage and coherent top pair, over the
   whole test set and per kind and junction flag: ``WORKDIR/eval/<run>.json``, redone whenever the run's training
   changed (a larger budget) since.
5. **table**: mean and range over the seeds that finished, only of runs whose budget, code, CPU and precision
   match this invocation's, with the real seed counts, plus the oracle row from the known mode probabilities:
   ``WORKDIR/table.md`` and ``WORKDIR/learning_curve.png`` (validation joint MR@6 against CPU-minutes, every seed
   of CGTP and TNT); with ``--write-docs``, between the ``results-table`` markers of ``benchmarks/README.md`` and
   ``docs/results.md``, and ``docs/results_learning_curve.png``.

Every run that finished and was evaluated is also **recorded in the repository**
(``benchmarks/results_runs/<run>/``: its identity, ``train_done.json``, ``metrics.csv`` and the test evaluation,
a few kB, no checkpoint), and a later invocation on a fresh machine restores the records whose identity it
matches before it trains anything. A session's machine and its workdir do not outlive the session, so this is how
a table that needs more CPU-hours than one session has grows across sessions: each finishes some runs and commits
their records; a run still training when its session ends starts again from nothing in the next. Records of
another code, data or CPU stay in the folder and are left out, as in the workdir.

The test split is never used to choose anything: no hyper-parameter here was set by looking at it.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

REPO = Path(__file__).resolve().parents[1]
KS = (1, 6, 25)
MARK_BEGIN = "<!-- results-table:begin (benchmarks/results_table.py --write-docs) -->"
MARK_END = "<!-- results-table:end -->"


@dataclass(frozen=True)
class Run:
    """One training run: a row name, the model, the shipped config and a seed."""

    row: str
    model: str
    config: str
    seed: int

    @property
    def name(self) -> str:
        """A file name that any shell and file system takes: the row's letters, digits, dots and hyphens, every
        other run of characters one underscore, and the seed (``CGTP, B on A's predicted goals`` seed 0:
        ``CGTP_B_on_A_s_predicted_goals-s0``)."""
        return f"{re.sub(r'[^A-Za-z0-9.-]+', '_', self.row).strip('_')}-s{self.seed}"


RUNS: tuple[Run, ...] = (
    *(Run("CGTP", "cgtp", "pipelines/train_cgtp.toml", s) for s in (0, 1, 2)),
    *(Run("TNT", "tnt", "pipelines/train_tnt.toml", s) for s in (0, 1, 2)),
    Run("CGTP w/o interactive loss", "cgtp", "pipelines/train_cgtp_nointer.toml", 0),
    Run("VectorNet", "vectornet", "pipelines/train_vectornet.toml", 0),
    Run("VectorNet(noGNN)", "vectornet-nognn", "pipelines/train_vectornet_nognn.toml", 0),
    Run("LSTM-ED", "lstm-ed", "pipelines/train_lstm_ed.toml", 0),
)
VARIANTS: tuple[Run, ...] = (
    Run("CGTP, B on A's predicted goals", "cgtp", "pipelines/train_cgtp_bquery.toml", 0),
    Run("CGTP, paper normalisation", "cgtp", "pipelines/train_cgtp_papernorm.toml", 0),
)
"""CGTP variants of issue 18 (points 3 and 4); the best of CGTP and these on validation joint MR@6 gets 3 seeds.
A variant whose config is not in the checkout is left out (and said so)."""
VARIANT_SEEDS: Final = (1, 2)
ROW_ORDER = ("CGTP", *(v.row for v in VARIANTS), "CGTP w/o interactive loss", "TNT", "VectorNet", "VectorNet(noGNN)",
             "LSTM-ED", "constant velocity", "ground truth", "oracle")
SAVE_EVERY_STEPS: Final = 40
"""Mid-epoch checkpoints (a few CPU-minutes apart): a driver killed with its session loses at most that much, and
the resume continues the same data order (``tests/cgtp_model`` checks a mid-epoch resume against an unbroken run)."""
SELECTION_METRIC: Final = "val_MR6"
"""What picks the best CGTP variant: joint MR@6 on the validation store (never the test store)."""
WHOLE_TREES: Final = ("cgtp_model", "pipelines")
"""Trees a run depends on as a whole: the model package (its lazy imports included) and the shipped configs."""
DATA_SIDE: Final = "cgtp_data"
"""Of this package a run depends only on the modules the model package imports (the store reader, its schema and
errors), found by :func:`training_code_paths`; the preprocessing code reaches a run only through the stores,
whose shard checksums are part of a run's identity (:func:`data_identity`). So a change to the readers or the
feature code (issue 22) leaves finished runs valid, while a change to the loader does not."""


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _run(cmd: Sequence[str], env: dict[str, str] | None = None, log: Path | None = None) -> None:
    _log(" ".join(str(c) for c in cmd))
    full_env = {**os.environ, **(env or {})}
    if log is None:
        subprocess.run([str(c) for c in cmd], check=True, env=full_env, cwd=REPO)
        return
    with open(log, "a") as fh:
        subprocess.run([str(c) for c in cmd], check=True, env=full_env, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT)


def _bin(name: str) -> str:
    """A console script of the venv that runs this driver."""
    return str(Path(sys.executable).with_name(name))


# ============================================================================ 1-2: benchmark and stores
def build_data(work: Path, train_scenes: int, eval_scenes: int, jobs: int) -> dict[str, Path]:
    plan = {"train": (train_scenes, 101, 1), "val": (eval_scenes, 202, 1_000_001),
            "test": (eval_scenes, 303, 2_000_001)}
    stores = {}
    for split, (scenes, seed, first_id) in plan.items():
        raw, store = work / f"raw_{split}", work / f"store_{split}"
        done = raw / ".generated"
        if not done.exists():
            _run([_bin("cgtp-synth"), "--out", raw, "--scenes", scenes, "--seed", seed, "--kind", "mixed-hidden",
                  "--first-id", first_id, "-j", jobs, "--overwrite", "--no-progress"])
            done.write_text(json.dumps({"scenes": scenes, "seed": seed, "first_id": first_id}))
        manifest = store / "manifest.json"
        if not (manifest.exists() and json.loads(manifest.read_text()).get("complete")):
            # The test store keeps its labels (split "val"): the test split of the datasets has none.
            _run([_bin("cgtp-preprocess"), "--dataset", "synthetic", "--raw-dir", raw, "--out", store,
                  "--split", "train" if split == "train" else "val", "-j", jobs, "--no-progress"])
        stores[split] = store
    return stores


# ============================================================================ identity of a run
def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, check=True, capture_output=True, text=True).stdout.strip()


@functools.lru_cache(maxsize=1)
def training_code_paths() -> tuple[str, ...]:
    """Repository paths of the code a training or evaluation run executes: :data:`WHOLE_TREES`, and each module
    of :data:`DATA_SIDE` that importing every module of ``cgtp_model`` loads (found in a fresh interpreter)."""
    probe = (
        "import importlib, pkgutil, sys\n"
        "import cgtp_model\n"
        "for m in pkgutil.walk_packages(cgtp_model.__path__, 'cgtp_model.'):\n"
        "    importlib.import_module(m.name)\n"
        f"print('\\n'.join(sorted(v.__file__ for k, v in sys.modules.items() if k.split('.')[0] == {DATA_SIDE!r} "
        "and getattr(v, '__file__', None))))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, check=True, capture_output=True, text=True).stdout
    data_files = sorted(str(Path(f).resolve().relative_to(REPO)) for f in out.split())
    return (*WHOLE_TREES, *data_files)


@functools.lru_cache(maxsize=1)
def code_identity() -> dict[str, Any]:
    """The checkout's commit and the content hash of the code a run executes (:func:`training_code_paths`).

    ``code`` hashes the git objects of those paths at HEAD, so a commit that touches only docs, benchmarks or the
    preprocessing code keeps it and a run may resume across such commits; ``dirty`` says those paths differ from
    HEAD (such runs are never mixed with committed ones).
    """
    import hashlib

    paths = training_code_paths()
    objects = [f"{path}:{_git('rev-parse', f'HEAD:{path}')}" for path in paths]
    dirty = bool(_git("status", "--porcelain", "--", *paths))
    digest = hashlib.sha1("\n".join(objects).encode()).hexdigest()[:16]
    return {"commit": _git("rev-parse", "--short", "HEAD"), "code": digest, "dirty": dirty}


def data_identity(stores: dict[str, Path]) -> str:
    """A digest of the training, validation and test stores' content: every shard's sha256 from the manifests."""
    import hashlib

    from cgtp_data.store.manifest import read_manifest

    h = hashlib.sha1()
    for split in sorted(stores):
        for shard in read_manifest(stores[split]).shards:
            h.update(f"{split}/{shard.path}:{shard.sha256}\n".encode())
    return h.hexdigest()[:16]


def run_identity(run: Run, budget_min: float, stores: dict[str, Path]) -> dict[str, Any]:
    """What two runs must share to sit in one table: budget, code, data, machine, precision and threads.

    The precision is what the run's shipped config (``amp = "auto"``) resolves to on this machine, at the one
    thread every run trains with.
    """
    from cgtp_model.config import load_run_config
    from cgtp_model.precision import cpu_model, cpu_native_bf16, resolve_precision

    code = code_identity()
    config = load_run_config(REPO / run.config)
    precision = resolve_precision(config.train.amp, "cpu")
    return {"budget_min": budget_min, "code": code["code"], "dirty": code["dirty"], "data": data_identity(stores),
            "cpu": cpu_model(),
            "cpu_native_bf16": cpu_native_bf16().native, "precision": precision.name, "threads": 1}


def _same_but_budget(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return {k: v for k, v in a.items() if k != "budget_min"} == {k: v for k, v in b.items() if k != "budget_min"}


def _read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


# ============================================================================ records of finished runs
RECORD_DIR: Final = REPO / "benchmarks" / "results_runs"
RECORD_FILES: Final = ("run_identity.json", "train_done.json", "metrics.csv")
"""What a record keeps of a finished run (besides its test evaluation ``eval.json``): enough for the table, the
learning curve and the variant choice, nothing to resume from."""


def _write_atomic(dst: Path, data: bytes) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, dst)


def _copy_atomic(src: Path, dst: Path) -> None:
    _write_atomic(dst, src.read_bytes())


def _portable_evaluation(evaluation: dict[str, Any], work: Path) -> bytes:
    """A run's evaluation as a record keeps it: the checkpoint's path relative to the workdir (a machine's absolute
    path means nothing on the next one, and does not belong in the repository)."""
    ckpt = evaluation.get("checkpoint")
    if ckpt is not None and Path(ckpt).is_absolute():
        try:
            ckpt = str(Path(ckpt).relative_to(work))
        except ValueError:
            ckpt = Path(ckpt).name
    return json.dumps({**evaluation, "checkpoint": ckpt}, indent=1, default=float).encode()


def record_run(work: Path, run: Run, record_dir: Path) -> bool:
    """Copy a finished, evaluated run's small files into ``record_dir/<run>/``; False (nothing written) if the run
    has not finished or its evaluation is not of this very training."""
    out = work / "runs" / run.name
    done = _read_json(out / "train_done.json")
    evaluation = _read_json(work / "eval" / f"{run.name}.json")
    if done is None or evaluation is None or evaluation.get("identity") != done["identity"]:
        return False
    if any(not (out / name).exists() for name in RECORD_FILES):
        return False
    target = record_dir / run.name
    # train_done.json last: a record is complete once it is there (a half-copied one is not restored)
    (target / "train_done.json").unlink(missing_ok=True)
    _write_atomic(target / "eval.json", _portable_evaluation(evaluation, work))
    for name in (*(n for n in RECORD_FILES if n != "train_done.json"), "train_done.json"):
        _copy_atomic(out / name, target / name)
    _log(f"recorded {run.name} in {target}")
    return True


def restore_records(work: Path, stores: dict[str, Path], runs: Sequence[Run], budget_min: float,
                    record_dir: Path) -> list[str]:
    """Put into ``work`` each recorded run of ``runs`` whose identity is this invocation's (same budget, code,
    data, CPU and precision) and which ``work`` does not hold finished: a partial run of the same name there is
    moved aside. Returns the names restored."""
    restored = []
    for run in runs:
        source = record_dir / run.name
        record = _read_json(source / "train_done.json")
        if record is None or not (source / "eval.json").exists():
            continue
        if record["identity"] != run_identity(run, budget_min, stores):
            _log(f"record {run.name} left out: made for {record['identity']}")
            continue
        out = work / "runs" / run.name
        done = _read_json(out / "train_done.json")
        if done is not None and done["identity"] == record["identity"]:
            continue
        if out.exists():
            aside = out.with_name(f"{out.name}.before-record-{int(time.time())}")
            out.rename(aside)
            _log(f"moved {out} aside to {aside}: the repository records this run finished")
        for name in (*(n for n in RECORD_FILES if n != "train_done.json"), "train_done.json"):
            _copy_atomic(source / name, out / name)
        _copy_atomic(source / "eval.json", work / "eval" / f"{run.name}.json")
        restored.append(run.name)
    if restored:
        _log(f"restored {len(restored)} finished run(s) from {record_dir}: {', '.join(restored)}")
    return restored


# ============================================================================ 3: training
def _train_one(run: Run, work: Path, stores: dict[str, Path], budget_min: float, restart_stale: bool) -> None:
    """Train ``run`` to ``budget_min`` CPU-minutes; a run trained to a smaller budget by the same code on this
    machine resumes from its checkpoint (the budget already used is kept in ``last.pt``). A run of other code or
    another machine is left alone (and said so) unless ``restart_stale``, which moves it aside."""
    out = work / "runs" / run.name
    ident = run_identity(run, budget_min, stores)
    started = _read_json(out / "run_identity.json")
    done = _read_json(out / "train_done.json")
    if started is not None and not _same_but_budget(started, ident):
        if not restart_stale:
            _log(f"skip {run.name}: its run was made by other code or on another machine ({started}); "
                 "pass --restart-stale to start it again")
            return
        stale = out.with_name(f"{out.name}.stale-{int(time.time())}")
        out.rename(stale)
        _log(f"moved the stale run {run.name} to {stale}")
        started = done = None
    if done is not None and done["identity"] == ident:
        return
    if done is not None and done["identity"]["budget_min"] > budget_min:
        _log(f"skip {run.name}: already trained to {done['identity']['budget_min']} CPU-minutes, more than "
             f"{budget_min}; use another --workdir for a smaller budget")
        return
    cmd = [_bin("cgtp-train"), "--shards", stores["train"], "--val-shards", stores["val"], "--config",
           REPO / run.config, "--model", run.model, "--seed", run.seed, "--out", out,
           "--max-minutes", budget_min, "--budget-clock", "cpu", "--no-progress",
           "--save-every-steps", SAVE_EVERY_STEPS]
    if (out / "checkpoints" / "last.pt").exists():
        cmd.append("--resume")
    out.mkdir(parents=True, exist_ok=True)
    (out / "run_identity.json").write_text(json.dumps(ident, indent=1))
    (out / "train_done.json").unlink(missing_ok=True)  # a larger budget: not done until this call returns
    start = time.time()
    _run(cmd, env={"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}, log=out.parent / f"{run.name}.log")
    (out / "train_done.json").write_text(json.dumps({"run": run.name, "wall_s": time.time() - start,
                                                      "identity": ident}))
    _log(f"trained {run.name} to {budget_min} CPU-minutes")


def train_all(work: Path, stores: dict[str, Path], budget_min: float, parallel: int, runs: Sequence[Run],
              restart_stale: bool = False, record_dir: Path | None = None) -> None:
    """Train ``runs``, ``parallel`` at a time; each run that finishes is evaluated at once and, with
    ``record_dir``, recorded there (so a session that ends mid-table keeps every run it finished)."""
    (work / "runs").mkdir(parents=True, exist_ok=True)
    eval_lock = threading.Lock()  # one evaluation at a time: each uses every core

    def train_evaluate_record(run: Run) -> None:
        _train_one(run, work, stores, budget_min, restart_stale)
        with eval_lock:
            evaluate_all(work, stores, [run], baseline=False)
            if record_dir is not None:
                record_run(work, run, record_dir)

    with ThreadPoolExecutor(max_workers=parallel) as pool:
        for f in [pool.submit(train_evaluate_record, r) for r in runs]:
            f.result()


def available_variants() -> list[Run]:
    """The CGTP variants whose shipped config exists in this checkout."""
    out = []
    for v in VARIANTS:
        if (REPO / v.config).exists():
            out.append(v)
        else:
            _log(f"variant {v.row!r} left out: {v.config} is not in this checkout")
    return out


def _validation_value(work: Path, run: Run, metric: str = SELECTION_METRIC) -> float | None:
    """The lowest ``metric`` over a finished run's validations (``metrics.csv``), None if it has none."""
    import csv

    path = work / "runs" / run.name / "metrics.csv"
    if not path.exists() or not (work / "runs" / run.name / "train_done.json").exists():
        return None
    values = [float(r[metric]) for r in csv.DictReader(path.open()) if r.get(metric) not in (None, "", "nan")]
    return min(values) if values else None


def best_cgtp_variant(work: Path, variants: Sequence[Run]) -> Run | None:
    """The CGTP variant (seed 0) with the lowest validation joint MR@6, once CGTP's and every variant's seed 0
    finished; None while one is missing or when plain CGTP is the best (it has 3 seeds already)."""
    cgtp = next(r for r in RUNS if r.row == "CGTP" and r.seed == 0)
    scored = [(_validation_value(work, r), r) for r in (cgtp, *variants)]
    if any(v is None for v, _ in scored):
        return None
    value, best = min(scored, key=lambda vr: float(vr[0]))  # type: ignore[arg-type]
    _log(f"best CGTP variant on validation {SELECTION_METRIC}: {best.row} ({value:.3f}); "
         + ", ".join(f"{r.row} {v:.3f}" for v, r in scored))
    return None if best.row == "CGTP" else best


def training_order(runs: Sequence[Run]) -> list[Run]:
    """The order runs are trained in, so that a table cut short by a session's end says the most: seed 0 of CGTP,
    TNT and the variants first (the variant choice needs them), then CGTP's and TNT's other seeds, then the rest."""
    first = {"CGTP", "TNT", *(v.row for v in VARIANTS)}

    def rank(run: Run) -> int:
        if run.row in first and run.seed == 0:
            return 0
        return 1 if run.row in ("CGTP", "TNT") else 2

    return sorted(runs, key=rank)  # stable: RUNS order within a rank


def seeds_of(run: Run, seeds: Sequence[int]) -> list[Run]:
    return [Run(run.row, run.model, run.config, s) for s in seeds]


# ============================================================================ 4: evaluation
def _store_groups(store: Path) -> tuple[dict[str, str], dict[str, str]]:
    """Each sample id's kind (``interaction``) and ``junction`` / ``non-junction``, read from the store."""
    from cgtp_data.store.reader import FeatureStore

    fs = FeatureStore(store)
    kind: dict[str, str] = {}
    junction: dict[str, str] = {}
    for ref in fs.row_groups():
        t = fs.read_row_group(ref, columns=["sample_id", "interaction", "is_junction"]).to_pydict()
        for sid, k, j in zip(t["sample_id"], t["interaction"], t["is_junction"], strict=True):
            kind[sid] = str(k)
            junction[sid] = "junction" if j else "non-junction"
    return kind, junction


def _group_labels(store: Path, sample_ids: list[str]) -> tuple[list[str], list[str]]:
    kind, junction = _store_groups(store)
    return [kind[s] for s in sample_ids], [junction[s] for s in sample_ids]


def _metrics_of(arrays: dict[str, np.ndarray], sample_ids: list[str], labels: Any, nms_m: float) -> dict[str, Any]:
    """Joint metrics at K = 1, 6, 25, OR, CR, mode coverage and coherent top pair of one set of samples."""
    from cgtp_model.eval_intention import intention_metrics
    from cgtp_model.infer import compute_metrics, select_pairs

    out: dict[str, Any] = {"num_samples": len(sample_ids)}
    num_pairs = arrays["score"].shape[1]
    for k in KS:
        sel = arrays if k >= num_pairs else select_pairs(arrays, k, nms_m)
        m = compute_metrics(sel)
        entry: dict[str, Any] = {"joint": m.get("joint"), "OR": m.get("OR"), "CR": m.get("CR"),
                                 "CR_ground_truth": m.get("CR_ground_truth"), "num_pairs": int(sel["score"].shape[1])}
        kept = int(sel["score"].shape[1])
        hidden = intention_metrics(sample_ids, sel["traj_a"], sel["traj_b"], sel["score"], labels, ks=(kept,))
        if hidden is not None:
            entry["mode_coverage"] = hidden["mode_coverage"][f"K={kept}"]
            entry["coherent_top_pair"] = hidden["coherent_top_pair"]
        out[str(k)] = entry
    return out


def evaluate_all(work: Path, stores: dict[str, Path], runs: Sequence[Run], baseline: bool = True) -> None:
    """Evaluate each finished run of ``runs`` (and, with ``baseline``, constant velocity) on the test store, unless
    ``WORKDIR/eval/<run>.json`` already holds the evaluation of its latest training."""
    import torch

    from cgtp_model.baselines.constant_velocity import ConstantVelocity
    from cgtp_model.config import InferConfig
    from cgtp_model.data import open_store
    from cgtp_model.eval_intention import read_intention_labels
    from cgtp_model.infer import run_inference
    from cgtp_model.precision import machine_record, resolve_precision
    from cgtp_model.train import load_checkpoint, model_from_checkpoint

    torch.set_num_threads(max(1, (os.cpu_count() or 1)))
    test = stores["test"]
    labels = read_intention_labels(test)
    (work / "eval").mkdir(exist_ok=True)
    jobs: list[tuple[str, str, Path | None]] = [(r.name, r.row, work / "runs" / r.name / "checkpoints" / "best.pt")
                                                 for r in runs]
    if baseline:
        jobs.append(("constant-velocity", "constant velocity", None))
    device = torch.device("cpu")
    for name, row, ckpt in jobs:
        out = work / "eval" / f"{name}.json"
        if ckpt is None:
            identity: dict[str, Any] | None = {"code": code_identity()["code"], "data": data_identity(stores)}
        else:
            done = _read_json(ckpt.parent.parent / "train_done.json")
            identity = None if done is None else done["identity"]
        previous = _read_json(out)
        if previous is not None and previous.get("identity") == identity:
            continue  # evaluated after this very training
        if ckpt is None:
            predictor: Any = ConstantVelocity(open_store(test).dims.t_fut)
            config = InferConfig()
        else:
            if identity is None or not ckpt.exists():
                _log(f"skip {name}: training not finished")
                continue
            state = load_checkpoint(ckpt, device)
            predictor = model_from_checkpoint(state, device)
            config = InferConfig(**state["config"]["infer"])
        start = time.time()
        acc = run_inference(predictor, test, config, device, progress=False)
        arrays, ids = acc.arrays(), list(acc.sample_ids)
        kinds, junctions = _group_labels(test, ids)
        machine = machine_record(resolve_precision(config.amp, device))
        result: dict[str, Any] = {"run": name, "row": row, "checkpoint": str(ckpt) if ckpt else None,
                                  "identity": identity, "machine": machine,
                                  "all": _metrics_of(arrays, ids, labels, config.nms_threshold_m), "groups": {}}
        for group_name, values in (("kind", kinds), ("junction", junctions)):
            for value in sorted(set(values)):
                rows = np.asarray([v == value for v in values])
                sub = {k: v[rows] for k, v in arrays.items()}
                result["groups"][f"{group_name}={value}"] = _metrics_of(
                    sub, [i for i, r in zip(ids, rows, strict=True) if r], labels, config.nms_threshold_m)
        if ckpt is not None:
            result["train"] = {"epoch": state.get("epoch"), "step": state.get("step"),
                               "budget_used_s": state.get("budget_used_s")}
        result["eval_s"] = time.time() - start
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps(result, indent=1, default=float))
        os.replace(tmp, out)
        _log(f"evaluated {name}")


# ============================================================================ 5: the table
def _oracle(test: Path, kinds: dict[str, str], junctions: dict[str, str]) -> dict[str, Any]:
    """The best any predictor can do, from the known mode probabilities (``cgtp_model.metrics.modes``)."""
    from cgtp_model.eval_intention import read_intention_labels
    from cgtp_model.metrics.modes import mode_oracle

    labels = read_intention_labels(test)
    ids = list(labels.sample_id)
    groups: dict[str, np.ndarray] = {"all": np.ones(len(ids), dtype=bool)}
    for key, mapping in (("kind", kinds), ("junction", junctions)):
        for value in sorted(set(mapping.values())):
            groups[f"{key}={value}"] = np.asarray([mapping.get(i) == value for i in ids])
    out = {}
    for name, rows in groups.items():
        o = mode_oracle(labels.decision_probability[rows], ks=(1, 6), mode_endpoint_xy=labels.mode_endpoint_xy[rows])
        out[name] = o
    return out


def _fmt(values: list[float], digits: int = 3) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "n/a"
    mean = float(np.mean(vals))
    if len(vals) == 1:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ({min(vals):.{digits}f}-{max(vals):.{digits}f})"


def _cell(results: list[dict[str, Any]], group: str, k: str, *path: str) -> list[float]:
    out = []
    for r in results:
        node: Any = r["all"] if group == "all" else r["groups"].get(group)
        if node is None:
            continue
        node = node[k]
        for p in path:
            node = None if node is None else node.get(p)
        if isinstance(node, int | float):
            out.append(float(node))
    return out


def matching_results(work: Path, stores: dict[str, Path], runs: Sequence[Run],
                     budget_min: float) -> dict[str, list[dict[str, Any]]]:
    """Each row's evaluations of runs that finished at ``budget_min`` with today's code, machine and precision.

    Anything else in ``work/eval`` (another budget, other code, another CPU, a run still training) is left out and
    logged: a table mixes none of them.
    """
    results: dict[str, list[dict[str, Any]]] = {}
    wanted = {r.name: run_identity(r, budget_min, stores) for r in runs}
    wanted["constant-velocity"] = {"code": code_identity()["code"], "data": data_identity(stores)}
    for path in sorted((work / "eval").glob("*.json")):
        r = json.loads(path.read_text())
        expected = wanted.get(r["run"])
        if expected is None:
            continue
        if r.get("identity") != expected:
            _log(f"table: {path.name} left out: evaluated for {r.get('identity')}, the table is for {expected}")
            continue
        results.setdefault(r["row"], []).append(r)
    return results


def build_table(work: Path, stores: dict[str, Path], budget_min: float, runs: Sequence[Run]) -> str:
    results = matching_results(work, stores, runs, budget_min)
    if not results:
        raise SystemExit(f"no finished, evaluated run in {work} matches budget {budget_min} CPU-minutes, this code "
                         "and this machine: nothing to tabulate")
    any_result = next(iter(results.values()))[0]
    groups = ["all", *sorted(any_result["groups"])]
    test = stores["test"]
    kinds, junctions = _store_groups(test)
    oracle = _oracle(test, kinds, junctions)
    ident = run_identity(runs[0], budget_min, stores)  # what every row of the table matched
    seeds = ", ".join(f"{row} {len(rs)}" for row, rs in results.items() if row != "constant velocity")
    lines = [f"Budget: {budget_min:g} CPU-minutes of training per run at one thread, precision "
             f"{ident['precision']} (`amp = \"auto\"` on {ident['cpu']}, native bf16: {ident['cpu_native_bf16']}), "
             f"the shipped `pipelines/train_*.toml`, code {ident['code']}"
             f"{' (uncommitted changes)' if ident['dirty'] else ''}. Mean (range) over the seeds that finished: "
             f"{seeds or 'none'}. Test set: {any_result['all']['num_samples']} hidden-intention pairs.", ""]
    for group in groups:
        title = "all test pairs" if group == "all" else group.replace("=", ": ")
        n = any_result["all"]["num_samples"] if group == "all" else any_result["groups"][group]["num_samples"]
        lines += [f"**{title}** ({n} pairs)", "",
                  "| method | minADE@1 | minFDE@1 | MR@1 | minADE@6 | minFDE@6 | MR@6 | minADE@25 | minFDE@25 | "
                  "MR@25 | OR | CR | mode cov.@1 | mode cov.@6 | coherent top |",
                  "|---|" + "---:|" * 14]
        for row in ROW_ORDER:
            if row == "oracle":
                o = oracle.get(group)
                if o is None:
                    continue
                lines.append(f"| oracle (known mode probabilities) | | | >= {o.miss_rate_at_1_lower_bound:.3f} | | | "
                             f"| | | | | | <= {o.coverage_at[1]:.3f} | <= {o.coverage_at[6]:.3f} | "
                             f"<= {o.coherent_top_pair:.3f} |")
                continue
            if row == "ground truth":  # the truth's own cut-in rate, through the same lane matching as CR
                truth = _cell(results.get("constant velocity") or next(iter(results.values())), group, "1",
                              "CR_ground_truth")
                if truth:
                    lines.append("| ground truth (its own CR) |" + " |" * 10 + f" {truth[0]:.3f} |" + " |" * 3)
                continue
            rs = results.get(row)
            if not rs:
                continue
            cells = []
            for k in ("1", "6", "25"):
                cells += [_fmt(_cell(rs, group, k, "joint", "minADE")), _fmt(_cell(rs, group, k, "joint", "minFDE")),
                          _fmt(_cell(rs, group, k, "joint", "MR"))]
            cells += [_fmt(_cell(rs, group, "1", "OR"), 4), _fmt(_cell(rs, group, "1", "CR"))]
            cells += [_fmt(_cell(rs, group, "1", "mode_coverage")), _fmt(_cell(rs, group, "6", "mode_coverage")),
                      _fmt(_cell(rs, group, "1", "coherent_top_pair"))]
            label = row if row == "constant velocity" else f"{row} ({len(rs)} seed{'s' if len(rs) > 1 else ''})"
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_docs(table: str) -> None:
    for rel in ("benchmarks/README.md", "docs/results.md"):
        path = REPO / rel
        text = path.read_text() if path.exists() else ""
        block = f"{MARK_BEGIN}\n{table}\n{MARK_END}"
        if MARK_BEGIN in text and MARK_END in text:
            text = text[: text.index(MARK_BEGIN)] + block + text[text.index(MARK_END) + len(MARK_END):]
        else:
            text = text.rstrip() + "\n\n" + block + "\n"
        path.write_text(text)


CURVE_ROWS: Final = ("CGTP", "TNT")


def learning_curve(work: Path, stores: dict[str, Path], runs: Sequence[Run], budget_min: float,
                   path: Path) -> Path | None:
    """Validation joint MR@6 against training CPU-minutes, every seed of CGTP and TNT that finished at
    ``budget_min`` (``metrics.csv`` rows: each epoch's validation and the final one at the budget)."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colours = {"CGTP": "tab:red", "TNT": "tab:blue"}
    drawn = 0
    for run in runs:
        if run.row not in CURVE_ROWS:
            continue
        done = _read_json(work / "runs" / run.name / "train_done.json")
        if done is None or done["identity"] != run_identity(run, budget_min, stores):
            continue
        rows = list(csv.DictReader((work / "runs" / run.name / "metrics.csv").open()))
        pts = [(float(r["budget_used_s"]) / 60.0, float(r[SELECTION_METRIC])) for r in rows
               if r.get("budget_used_s") and r.get(SELECTION_METRIC) not in (None, "", "nan")]
        if not pts:
            continue
        xs, ys = zip(*sorted(pts), strict=True)
        ax.plot(xs, ys, marker="o", color=colours[run.row], alpha=0.8,
                label=f"{run.row} seed {run.seed}")
        drawn += 1
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("training CPU-minutes (one thread)")
    ax.set_ylabel("validation joint MR@6")
    ax.set_title(f"Learning curves, budget {budget_min:g} CPU-minutes per run")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    p.add_argument("--workdir", type=Path, required=True, help="where data, stores, runs and results go")
    p.add_argument("--train-scenes", type=int, default=20_000)
    p.add_argument("--eval-scenes", type=int, default=2_000, help="validation and test scenes, each")
    p.add_argument("--budget-minutes", type=float, default=30.0,
                   help="CPU-minutes of training per run; a larger one than a finished run's resumes it")
    p.add_argument("--parallel", type=int, default=2, help="training runs at a time (one thread each)")
    p.add_argument("-j", "--jobs", type=int, default=2, help="workers of cgtp-synth and cgtp-preprocess")
    p.add_argument("--only", nargs="*", default=None, help="run names to train/evaluate (default: all)")
    p.add_argument("--stage", choices=("all", "data", "train", "eval", "table"), default="all")
    p.add_argument("--restart-stale", action="store_true",
                   help="move aside and restart runs made by other code or on another machine (default: skip them)")
    p.add_argument("--record-dir", type=Path, default=RECORD_DIR,
                   help="where finished runs are recorded and restored from (default: benchmarks/results_runs of "
                        "this checkout)")
    p.add_argument("--no-record", action="store_true", help="neither restore nor write records")
    p.add_argument("--write-docs", action="store_true", help="put the table into benchmarks/README.md and "
                                                             "docs/results.md, the learning curves into docs/")
    args = p.parse_args(argv)
    work = args.workdir.resolve()
    work.mkdir(parents=True, exist_ok=True)
    runs = training_order([r for r in (*RUNS, *available_variants()) if args.only is None or r.name in args.only])
    stores = build_data(work, args.train_scenes, args.eval_scenes, args.jobs)
    record_dir = None if args.no_record else args.record_dir.resolve()
    if record_dir is not None:
        restore_records(work, stores, [*runs, *(r for v in runs if v in VARIANTS for r in seeds_of(v, VARIANT_SEEDS))],
                        args.budget_minutes, record_dir)
    if args.stage in ("all", "train"):
        train_all(work, stores, args.budget_minutes, args.parallel, runs, args.restart_stale, record_dir)
    best = best_cgtp_variant(work, [r for r in runs if r in VARIANTS])
    if best is not None:
        extra = [r for r in seeds_of(best, VARIANT_SEEDS) if args.only is None or r.name in args.only]
        if args.stage in ("all", "train"):
            train_all(work, stores, args.budget_minutes, args.parallel, extra, args.restart_stale, record_dir)
        runs += extra
    if args.stage in ("all", "eval"):
        evaluate_all(work, stores, runs)
    if args.stage in ("all", "table"):
        table = build_table(work, stores, args.budget_minutes, runs)
        (work / "table.md").write_text(table)
        print(table)
        curve = learning_curve(work, stores, runs, args.budget_minutes, work / "learning_curve.png")
        if args.write_docs:
            write_docs(table)
            if curve is not None:
                learning_curve(work, stores, runs, args.budget_minutes, REPO / "docs" / "results_learning_curve.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

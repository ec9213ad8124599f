"""DDP with two real ranks on CPU (gloo, loopback): disjoint halves, equal to one process at twice the batch, resume.

- two ranks spawned with ``torch.multiprocessing`` (rendezvous on 127.0.0.1) train one epoch at batch
  B per rank; each records the sample ids it trained on: the halves are disjoint and cover the store;
- the parameters equal those of one process trained at batch 2B (within float tolerance): every unit
  is B rows and there is no row shuffle across units, so the union of the ranks' k-th batches is the
  single process's k-th batch, and the losses are per-sample means;
- ``torchrun --nproc_per_node 2 cgtp-train --max-steps 2``, then ``--resume``: the result equals the
  uninterrupted two-rank run.

The runs are float32 (``amp = false``): under the ``auto`` default an avx512_bf16 CPU would train in bf16, whose
rounding (about 1e-4 on these weights) differs between a batch of 2B and two of B, so the test would hold on one
kind of CPU only. The optimiser is SGD with momentum in these runs, not the trainer's Adam. The gradients of the
two set-ups agree to rounding (about 1e-7), but some gradients are zero in exact arithmetic (the
attention's key bias and the score heads' output biases: a softmax does not see a constant shift),
and Adam divides each gradient by its own magnitude, turning that rounding noise into full +-lr
steps of random sign. SGD keeps updates proportional to the gradients, so the comparison is exact
to float tolerance, and its momentum buffers still make resume depend on the optimiser state.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cgtp_model.config import load_run_config
from cgtp_model.train import TrainRequest, load_checkpoint, train
from tests.cgtp_model.store_builder import TINY_DIMS, build_store

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO_ROOT = Path(__file__).resolve().parents[2]
B = 4
NUM_SAMPLES = 32  # 8 units of B rows: 4 steps per rank, 4 steps of 2B for one process

CONFIG = f"""model_name = "cgtp"
[model]
d_h = 4
num_graph_layers = 1
mlp_hidden = 16
gru_hidden = 16
gru_layers = 1
[train]
epochs = 1
batch_size = {B}
shuffle_buffer = 0
lr = 1e-3
seed = 3
amp = false
"""


def _sgd(params, lr, weight_decay=0.0):  # type: ignore[no-untyped-def]
    """Stands in for ``torch.optim.Adam(params, lr=..., weight_decay=...)`` as the trainer calls it."""
    return torch.optim.SGD(params, lr=lr, momentum=0.9, weight_decay=weight_decay)


def use_sgd() -> None:
    """Make ``torch.optim.Adam`` build SGD with momentum 0.9, in this process (see the module docstring)."""
    torch.optim.Adam = _sgd  # type: ignore[assignment,misc]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _rank(rank: int, world: int, port: int, store: str, out: str, config_path: str, seen_dir: str) -> None:
    """One DDP rank (spawned): train and write the sample ids it trained on to ``seen_dir/rank<r>.json``."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    use_sgd()
    from cgtp_model import train as train_module

    real = train_module._batches
    seen: list[str] = []

    def recording(loader, skip, stop=None):  # type: ignore[no-untyped-def]
        for i, batch in real(loader, skip, stop):
            seen.extend(batch.sample_id)
            yield i, batch

    train_module._batches = recording  # type: ignore[assignment]
    try:
        train(TrainRequest(shards=Path(store), out_dir=Path(out), config=load_run_config(Path(config_path)),
                           progress=False))
    finally:
        Path(seen_dir, f"rank{rank}.json").write_text(json.dumps(seen))
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(run / "checkpoints" / "last.pt")["model"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("ddp")
    store = build_store(root / "store", NUM_SAMPLES, TINY_DIMS, rows_per_shard=16, rows_per_row_group=B, seed=5)
    config = root / "run.toml"
    config.write_text(CONFIG)
    ddp, seen = root / "ddp", root / "seen"
    seen.mkdir()
    torch.multiprocessing.spawn(_rank, args=(2, _free_port(), str(store), str(ddp), str(config), str(seen)),
                                nprocs=2, join=True)
    return {"root": root, "store": store, "config": config, "ddp": ddp, "seen": seen}


def test_ranks_see_disjoint_halves(setup: dict[str, Path]) -> None:
    from cgtp_data.store.reader import FeatureStore

    r0 = json.loads((setup["seen"] / "rank0.json").read_text())
    r1 = json.loads((setup["seen"] / "rank1.json").read_text())
    assert len(r0) == len(r1) == NUM_SAMPLES // 2
    assert not set(r0) & set(r1)
    assert sorted(r0 + r1) == sorted(FeatureStore(setup["store"]).sample_ids())


def test_two_ranks_equal_one_process_at_twice_the_batch(setup: dict[str, Path], tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.optim, "Adam", _sgd)
    config = load_run_config(setup["config"])
    double = config.replace(train=config.train.__class__(**{**config.train.__dict__, "batch_size": 2 * B}))
    single = train(TrainRequest(shards=setup["store"], out_dir=tmp_path, config=double, progress=False))
    assert single.global_step == NUM_SAMPLES // (2 * B)
    ddp_state = load_checkpoint(setup["ddp"] / "checkpoints" / "last.pt")
    assert ddp_state["global_step"] == NUM_SAMPLES // (2 * B)  # per rank: 16 samples at batch B
    a, b = _weights(setup["ddp"]), _weights(tmp_path)
    init = _initial_weights(config)
    assert a.keys() == b.keys()
    moved = max(float((a[k] - init[k]).abs().max()) for k in a)
    diff = max(float((a[k] - b[k]).abs().max()) for k in a)
    assert moved > 1e-3  # training changed the weights ...
    assert diff < 1e-5, f"DDP and single-process weights differ by {diff} (moved {moved})"  # ... the same way


def _initial_weights(config):  # type: ignore[no-untyped-def]
    from cgtp_model.registry import build_model
    from cgtp_model.train import seed_everything

    seed_everything(config.train.seed)
    return build_model(config.model_name, TINY_DIMS, config.model, config.loss).state_dict()


_TORCHRUN_SCRIPT = """
import sys
from tests.cgtp_model.test_ddp import use_sgd
use_sgd()
from cgtp_model.cli.train import main
sys.exit(main(sys.argv[1:]))
"""


def test_torchrun_stop_and_resume_equals_the_uninterrupted_run(setup: dict[str, Path], tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]),
               OMP_NUM_THREADS="1")
    out = tmp_path / "run"
    script = tmp_path / "cgtp_train_sgd.py"
    script.write_text(_TORCHRUN_SCRIPT)
    base = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--nnodes", "1",
            "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), str(script),
            "--shards", str(setup["store"]), "--config", str(setup["config"]), "--out", str(out), "--no-progress"]
    first = subprocess.run([*base, "--max-steps", "2"], env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    state = load_checkpoint(out / "checkpoints" / "last.pt")
    assert (state["epoch"], state["step_in_epoch"], state["global_step"]) == (0, 2, 2)
    base[base.index("--master_port") + 1] = str(_free_port())
    second = subprocess.run([*base, "--resume"], env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    resumed, reference = _weights(out), _weights(setup["ddp"])
    assert resumed.keys() == reference.keys()
    diff = max(float((resumed[k] - reference[k]).abs().max()) for k in resumed)
    assert diff < 1e-6, f"resumed DDP run differs from the uninterrupted one by {diff}"
    assert load_checkpoint(out / "checkpoints" / "last.pt")["global_step"] == NUM_SAMPLES // (2 * B)

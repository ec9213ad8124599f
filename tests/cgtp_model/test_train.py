"""Training: determinism, exact resume after a stop or a kill, checkpoints, and CLI smoke runs."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from cgtp_data.store.schema import SCHEMA_VERSION
from cgtp_model.cli import eval as eval_cli
from cgtp_model.cli import train as train_cli
from cgtp_model.config import RunConfig, TrainConfig
from cgtp_model.train import TrainRequest, load_checkpoint, train

FAST = RunConfig(train=TrainConfig(epochs=2, batch_size=8, shuffle_buffer=16, seed=1))


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(run / "checkpoints" / "last.pt")["model"]


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def reference_run(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref")
    train(TrainRequest(shards=tiny_store, out_dir=out, config=FAST, progress=False, limit_units=4))
    return out


@pytest.fixture(scope="module")
def cli_reference_run(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The uninterrupted run of the subprocess tests, in a subprocess too: a fresh process like theirs, so no
    state an earlier test left in this one (threads, allocator, library flags) can tell the two apart."""
    root = tmp_path_factory.mktemp("cliref")
    cfg = root / "fast.toml"
    cfg.write_text("[train]\nepochs = 2\nbatch_size = 8\nshuffle_buffer = 16\nseed = 1\n")
    done = subprocess.run([sys.executable, "-m", "cgtp_model.cli.train", "--shards", str(tiny_store), "--config",
                           str(cfg), "--out", str(root / "run"), "--no-progress", "--limit-row-groups", "4"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return root / "run"


@pytest.mark.integration
def test_seeded_runs_are_identical(tiny_store: Path, reference_run: Path, tmp_path: Path) -> None:
    train(TrainRequest(shards=tiny_store, out_dir=tmp_path, config=FAST, progress=False, limit_units=4))
    assert _same(_weights(reference_run), _weights(tmp_path))


@pytest.mark.integration
def test_resume_after_a_stop_mid_epoch_equals_an_uninterrupted_run(tiny_store: Path, reference_run: Path,
                                                                   tmp_path: Path) -> None:
    first = train(TrainRequest(shards=tiny_store, out_dir=tmp_path, config=FAST, progress=False, limit_units=4,
                               max_steps=3))
    assert first.stopped_early and first.epochs_done == 0
    state = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert state["epoch"] == 0 and state["step_in_epoch"] == 3
    train(TrainRequest(shards=tiny_store, out_dir=tmp_path, config=FAST, progress=False, limit_units=4, resume=True))
    assert _same(_weights(reference_run), _weights(tmp_path))
    ref_hist = load_checkpoint(reference_run / "checkpoints" / "last.pt")["history"]
    hist = load_checkpoint(tmp_path / "checkpoints" / "last.pt")["history"]
    assert [h["train_loss"] for h in hist] == [h["train_loss"] for h in ref_hist]
    assert len((tmp_path / "metrics.csv").read_text().strip().splitlines()) == 1 + FAST.train.epochs


@pytest.mark.unit
def test_checkpoint_holds_everything_and_loads_weights_only(reference_run: Path) -> None:
    path = reference_run / "checkpoints" / "last.pt"
    state = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("model", "optimizer", "scheduler", "epoch", "rng", "config", "store", "history"):
        assert key in state
    assert state["store"]["schema_version"] == SCHEMA_VERSION and state["store"]["config_hash"]
    assert RunConfig.from_dict(state["config"]) == FAST
    assert not path.with_name("last.pt.tmp").exists()


@pytest.mark.integration
def test_resume_refuses_a_different_config(tiny_store: Path, reference_run: Path, tmp_path: Path) -> None:
    import shutil

    from cgtp_data.errors import ConfigMismatchError

    shutil.copytree(reference_run, tmp_path / "run")
    other = replace(FAST, train=replace(FAST.train, lr=1e-3))
    with pytest.raises(ConfigMismatchError, match="different config"):
        train(TrainRequest(shards=tiny_store, out_dir=tmp_path / "run", config=other, progress=False, resume=True))


@pytest.mark.integration
def test_cli_train_and_eval_smoke(tiny_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    rc = train_cli.main(["--shards", str(tiny_store), "--val-shards", str(tiny_store), "--epochs", "1",
                         "--batch-size", "8", "--out", str(run), "--no-progress", "--limit-row-groups", "2",
                         "--model", "tnt"])
    assert rc == 0
    assert "samples/s" in capsys.readouterr().out
    header = (run / "metrics.csv").read_text().splitlines()[0]
    assert "val_minFDE" in header and "train_traj" in header
    assert any((run / "tensorboard").iterdir())
    rc = eval_cli.main(["--checkpoint", str(run / "checkpoints" / "last.pt"), "--shards", str(tiny_store),
                        "--k", "6", "--out", str(tmp_path / "eval"), "--no-progress", "--batch-size", "16"])
    assert rc == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["model"] == "tnt" and metrics["num_pairs"] == 6
    rc = eval_cli.main(["--model", "constant-velocity", "--shards", str(tiny_store), "--out",
                        str(tmp_path / "cv"), "--no-progress"])
    assert rc == 0 and (tmp_path / "cv" / "predictions.parquet").is_file()


@pytest.mark.unit
def test_cli_usage_errors() -> None:
    with pytest.raises(SystemExit) as exc:
        train_cli.main(["--no-such-flag"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--shards", "x"])  # no --checkpoint
    assert exc.value.code == 2


@pytest.mark.slow
def test_resume_after_a_real_kill(tiny_store: Path, cli_reference_run: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[train]\nepochs = 2\nbatch_size = 8\nshuffle_buffer = 16\nseed = 1\n")
    args = [sys.executable, "-c", "import sys; from cgtp_model.cli.train import main; sys.exit(main())",
            "--shards", str(tiny_store), "--config", str(cfg), "--out", str(tmp_path), "--no-progress",
            "--limit-row-groups", "4"]
    proc = subprocess.Popen([*args, "--save-every-steps", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = tmp_path / "checkpoints" / "last.pt"
    deadline = time.monotonic() + 120
    while not ckpt.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert ckpt.exists()
    # save_every_steps is part of the config; resume with the same config (the kill came mid-run).
    done = subprocess.run([*args, "--save-every-steps", "1", "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    ref = load_checkpoint(cli_reference_run / "checkpoints" / "last.pt")["model"]
    assert _same(ref, _weights(tmp_path))


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize(("signum", "code", "jobs"), [
    (signal.SIGINT, 130, "0"),
    (signal.SIGTERM, 143, "0"),
    (signal.SIGINT, 130, "1"),  # Ctrl-C at a terminal reaches the DataLoader worker too (the process group)
], ids=["sigint", "sigterm", "ctrl-c-with-a-loader-worker"])
def test_a_signal_saves_a_resumable_checkpoint_and_says_how_to_resume(
        tiny_store: Path, cli_reference_run: Path, tmp_path: Path, signum: int, code: int, jobs: str) -> None:
    """A real signal mid-epoch, with the default save policy (epoch ends only): last.pt inside the epoch,
    one line naming the resume command, exit 130 / 143; running that command ends where an uninterrupted run does."""
    cfg = tmp_path / "fast.toml"
    cfg.write_text("[train]\nepochs = 2\nbatch_size = 8\nshuffle_buffer = 16\nseed = 1\n")
    run = tmp_path / "run"
    head = [sys.executable, "-m", "cgtp_model.cli.train"]
    args = ["--shards", str(tiny_store), "--config", str(cfg), "--out", str(run), "--no-progress",
            "--limit-row-groups", "4", "-j", jobs]
    proc = subprocess.Popen([*head, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while not (run / "config.json").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)  # config.json is written just before the first step
    if jobs == "0":
        os.kill(proc.pid, signum)
    else:
        # Wait for the loader's worker process (started with the first epoch), then signal the whole group.
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        while proc.poll() is None and time.monotonic() < deadline and not children.read_text().split():
            time.sleep(0.005)
        os.killpg(proc.pid, signum)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == code, err
    assert "Traceback" not in err, err
    assert err.count("stopping after this step") == 1, err  # the worker leaves the signal to the main process
    last = err.strip().splitlines()[-1]
    name = signal.Signals(signum).name
    assert last.startswith(f"cgtp-train: interrupted ({name}); saved {run / 'checkpoints' / 'last.pt'} at epoch 1,")
    state = load_checkpoint(run / "checkpoints" / "last.pt")
    assert state["epoch"] == 0 and 1 <= state["step_in_epoch"] < 4, "not a mid-epoch checkpoint"
    rows = (run / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 2 and rows[0].startswith("epoch,epoch_complete,global_step")
    assert rows[1].startswith(f"1,0,{state['global_step']},")  # the unfinished epoch's steps

    resume = last.split("resume with: ", 1)[1]
    argv = shlex.split(resume)
    assert argv[0] == "cgtp-train" and argv[-1] == "--resume" and argv[1:-1] == args
    done = subprocess.run([*head, *argv[1:]], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    if jobs == "0":  # the reference run loaded in the main process (num_workers is part of the config)
        assert _same(_weights(cli_reference_run), _weights(run))
    assert len((run / "metrics.csv").read_text().strip().splitlines()) == 1 + FAST.train.epochs

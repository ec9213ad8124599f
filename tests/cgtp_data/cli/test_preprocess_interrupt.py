"""Ctrl-C and SIGTERM on a real `cgtp-preprocess` process: one line, exit 130 / 143, and the rerun resumes."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from cgtp_data.store.manifest import read_manifest
from cgtp_data.store.reader import FeatureStore
from tests.cgtp_data.cli.test_preprocess_kill import CONFIG, _command
from tests.cgtp_data.store.fakes import av1_rows, write_av1_csv, write_av1_map

NUM_SCENES = 600


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("interrupt")
    write_av1_map(root / "maps")
    for i in range(NUM_SCENES):
        write_av1_csv(root / "data" / f"{i:06d}.csv", av1_rows(i))
    config = root / "small_shards.toml"
    config.write_text(CONFIG)
    return root / "data", root / "maps", config


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize(("signum", "whole_group", "jobs", "code"), [
    (signal.SIGINT, True, "2", 130),   # Ctrl-C at a terminal: the parent and the joblib workers get SIGINT
    (signal.SIGTERM, False, "2", 143),  # kill PID: only the parent
    (signal.SIGTERM, False, "1", 143),
], ids=["ctrl-c-j2", "sigterm-j2", "sigterm-j1"])
def test_interrupt_says_one_line_and_the_rerun_resumes(raw: tuple[Path, Path, Path], tmp_path: Path, signum: int,
                                                       whole_group: bool, jobs: str, code: int) -> None:
    data, maps, config = raw
    out = tmp_path / "store"
    command = [*_command(data, maps, out, config)[:-3], "-j", jobs, "--no-progress"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    trigger = out / "progress" / "c00001.json"  # the run is under way: a shard of chunk 1 is committed
    deadline = time.monotonic() + 120
    while not trigger.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    if whole_group:
        os.killpg(proc.pid, signum)
    else:
        os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    name = signal.Signals(signum).name
    assert err.strip().splitlines()[-1] == f"cgtp-preprocess: interrupted ({name}); rerun the same command to resume"
    assert not read_manifest(out).complete
    assert not (out / ".cgtp-writer.lock").read_text(), "the writer lock was not released"

    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert "already done (resumed)" in rerun.stdout
    ids = FeatureStore(out).sample_ids()
    assert len(ids) == len(set(ids)) == NUM_SCENES
    assert read_manifest(out).complete


@pytest.mark.unit
def test_run_cli_maps_signals_to_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    from cgtp_data.cli._common import Terminated, run_cli

    def interrupted() -> int:
        raise KeyboardInterrupt

    def terminated() -> int:
        raise Terminated(signal.SIGTERM)

    assert run_cli("prog", interrupted, hint="do X") == 130
    assert run_cli("prog", terminated) == 143
    assert capsys.readouterr().err.strip().splitlines() == ["prog: interrupted (SIGINT); do X",
                                                            "prog: interrupted (SIGTERM)"]
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the handler is removed afterwards

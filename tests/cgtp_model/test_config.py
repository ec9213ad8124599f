"""Run config: TOML loading, validation, round trip."""

from __future__ import annotations

from pathlib import Path

import pytest

from cgtp_data.errors import ConfigError
from cgtp_model.config import DEFAULT_TRAIN_CONFIG, PIPELINES_DIR, RunConfig, load_run_config


@pytest.mark.unit
@pytest.mark.parametrize("name", ["train_cgtp.toml", "train_tnt.toml", "train_cgtp_nointer.toml"])
def test_shipped_configs_load(name: str) -> None:
    config = load_run_config(PIPELINES_DIR / name)
    assert config.train.lr == 5e-3 and config.train.batch_size == 64 and config.train.lr_step_epochs == 30


@pytest.mark.unit
def test_defaults_are_the_papers() -> None:
    c = load_run_config(DEFAULT_TRAIN_CONFIG)
    assert c == RunConfig()
    assert c.model.d_big_h == 96 and c.model.top_k == 5 and c.model.mlp_hidden == 128


@pytest.mark.unit
def test_round_trip_through_dict() -> None:
    c = RunConfig()
    assert RunConfig.from_dict(c.to_dict()) == c
    assert RunConfig.from_dict(c.to_dict()).config_hash() == c.config_hash()


@pytest.mark.unit
@pytest.mark.parametrize(
    ("text", "match"),
    [("[train]\nlr_typo = 1\n", "unknown keys"), ("[loss]\njoint = 1\n", "true or false"),
     ('model_name = "nope"\n', "unknown model"), ("[train]\nepochs = 0\n", "epochs"),
     ("[wat]\nx = 1\n", "unknown keys")],
    ids=["unknown-key", "bool-type", "model-name", "bad-value", "unknown-section"],
)
def test_bad_configs_are_refused(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_run_config(path)

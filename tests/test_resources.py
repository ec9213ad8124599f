"""Default configs and schema snapshots are package resources, so a wheel install finds them (issue 10, bug 1)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cgtp_data.config import default_config_path, load_preprocess_config
from cgtp_data.resources import data_schemas_dir, pipelines_dir
from cgtp_data.store.schema import SCHEMA_VERSION
from cgtp_data.store.validate import DEFAULT_SCHEMA_DIR
from cgtp_model.config import DEFAULT_TRAIN_CONFIG
from tests.conftest import REPO_ROOT

SHIPPED = {"pipelines": "*.toml", "data_schemas": "*.json"}


def _files(folder: Path, pattern: str) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob(pattern))}


@pytest.mark.unit
@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_packaged_folder_is_the_top_level_folder(name: str) -> None:
    """The package's copy holds exactly the user-facing files, byte for byte (one canonical copy)."""
    packaged = {"pipelines": pipelines_dir(), "data_schemas": data_schemas_dir()}[name]
    top = _files(REPO_ROOT / name, SHIPPED[name])
    assert top, f"{REPO_ROOT / name} holds no {SHIPPED[name]}"
    assert _files(packaged, SHIPPED[name]) == top, (
        f"{packaged} differs from {REPO_ROOT / name}: cgtp_data/resources/{name} must stay a symlink to ../../{name}")


@pytest.mark.unit
def test_defaults_resolve_inside_the_package() -> None:
    package = (REPO_ROOT / "cgtp_data" / "resources").absolute()
    for path in (default_config_path("argoverse"), DEFAULT_TRAIN_CONFIG, DEFAULT_SCHEMA_DIR):
        assert Path(path).absolute().is_relative_to(package), path
    assert load_preprocess_config(default_config_path("waymo")).features.goal_spacing_m == 1.0


@pytest.mark.slow
@pytest.mark.integration
def test_a_built_wheel_carries_the_resources_and_runs_from_elsewhere(tmp_path: Path) -> None:
    """Build the wheel, unpack it away from the checkout, and load configs and snapshots from it."""
    from importlib.metadata import version

    if int(version("setuptools").split(".")[0]) < 77:
        pytest.skip(f"setuptools {version('setuptools')} here; building without isolation needs >= 77 "
                    "(.ci/run installs it)")
    src = tmp_path / "src"  # a clean copy: no stale build/ of the checkout can leak files into the wheel
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO_ROOT / name, src / name)
    for name in ("cgtp_data", "cgtp_model", *SHIPPED):
        shutil.copytree(REPO_ROOT / name, src / name, symlinks=True,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    dist = tmp_path / "dist"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                            "-w", str(dist), str(src)], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    (wheel,) = dist.glob("cgtp-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        site = tmp_path / "site"
        zf.extractall(site)
    for name, pattern in SHIPPED.items():
        for path in sorted((REPO_ROOT / name).glob(pattern)):
            assert f"cgtp_data/resources/{name}/{path.name}" in names, f"{path.name} is not in {wheel.name}"
    assert not any(n.endswith("regenerate.py") for n in names)
    probe = (
        "from cgtp_data.config import default_config_path, load_preprocess_config\n"
        "from cgtp_data.store.validate import load_schema_reference\n"
        "from cgtp_model.config import DEFAULT_TRAIN_CONFIG, load_run_config\n"
        "cfg = load_preprocess_config(default_config_path('argoverse'))\n"
        "print(default_config_path('argoverse'))\n"
        "print(load_run_config(DEFAULT_TRAIN_CONFIG).model_name)\n"
        "print(load_schema_reference(cfg.features.store_dims(), dataset='argoverse').source)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    run = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    config_path, model_name, schema_source = run.stdout.splitlines()
    assert Path(config_path).is_relative_to(site) and model_name == "cgtp"
    assert schema_source.startswith(str(site)) and schema_source.endswith(f"sample_v{SCHEMA_VERSION}_argoverse.json")

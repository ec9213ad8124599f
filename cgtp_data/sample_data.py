"""The built-in sample: a small fixed-seed synthetic dataset in the Argoverse 1 layout.

``cgtp-preprocess --dataset argoverse`` with no ``--raw-dir`` reads it, so a fresh machine can
run the whole pipeline. It is generated at first use (a few seconds) into
``$CGTP_CACHE_DIR/builtin-sample-v1`` (default ``~/.cache/cgtp/builtin-sample-v1``) and reused
afterwards. Generation goes into a private temporary folder that is renamed into place, so a
reader never sees a half-written sample and two processes racing to make it are both safe.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from pathlib import Path
from typing import Final

from cgtp_data.datasets.synthetic.sidecar import DATA_DIR, MAP_DIR, SIDECAR_NAME, SYNTH_MAP_FILE
from cgtp_data.errors import CgtpError

log = logging.getLogger(__name__)

SAMPLE_VERSION: Final = "builtin-sample-v1"
SAMPLE_SCENES: Final = 300
SAMPLE_SEED: Final = 20240601
CACHE_ENV: Final = "CGTP_CACHE_DIR"
_COMPLETE_MARK: Final = ".complete"


class SampleDataError(CgtpError, RuntimeError):
    """The built-in sample could not be created (for example, the cache folder is not writable)."""


def cache_dir() -> Path:
    """``$CGTP_CACHE_DIR``, else ``~/.cache/cgtp``."""
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "cgtp"


def _is_complete(path: Path) -> bool:
    return (path / _COMPLETE_MARK).is_file() and (path / SIDECAR_NAME).is_file() and (
        path / MAP_DIR / SYNTH_MAP_FILE
    ).is_file()


def builtin_sample_dir() -> Path:
    """Folder of the built-in sample (made on first use): ``data/``, ``map/`` and the sidecar table.

    Holds ``SAMPLE_SCENES`` mixed scenes (half at junctions) on the ``small`` map, seed
    ``SAMPLE_SEED``; the same bytes on every machine.
    """
    target = cache_dir() / SAMPLE_VERSION
    if _is_complete(target):
        return target
    from cgtp_data.synth.config import KindChoice, SynthConfig
    from cgtp_data.synth.generator import generate
    from cgtp_data.synth.road_network import MapSize

    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{SAMPLE_VERSION}.", dir=target.parent))
    try:
        log.info("generating the built-in sample (%d scenes) into %s", SAMPLE_SCENES, target)
        summary = generate(
            SynthConfig(out_dir=tmp, num_scenes=SAMPLE_SCENES, seed=SAMPLE_SEED, kind=KindChoice.MIXED,
                        map_size=MapSize.SMALL)
        )
        if summary.failed:
            log.warning("built-in sample: %d scenes could not be generated", len(summary.failed))
        (tmp / _COMPLETE_MARK).write_text(f"{SAMPLE_VERSION} {summary.num_scenes} scenes\n", encoding="utf-8")
        try:
            os.rename(tmp, target)  # atomic; fails if another process got there first
        except OSError:
            if not _is_complete(target):
                # a stale, incomplete folder (e.g. from a crash before this scheme): replace it
                shutil.rmtree(target, ignore_errors=True)
                os.rename(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    if not _is_complete(target):
        raise SampleDataError(f"{target}: the built-in sample could not be created; check that {CACHE_ENV} "
                              "(or ~/.cache) is writable")
    return target


def builtin_sample_files() -> list[Path]:
    """The sample's scene CSVs, sorted by scene id."""
    data = builtin_sample_dir() / DATA_DIR
    return sorted(data.glob("*.csv"), key=lambda p: int(p.stem))

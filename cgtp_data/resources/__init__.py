"""The files an installation needs at run time: default configs and schema snapshots.

``cgtp_data/resources/pipelines`` and ``cgtp_data/resources/data_schemas`` are symbolic links to the
top-level ``pipelines/`` and ``data_schemas/`` folders of the checkout, the user-facing copies that
people read and edit. A wheel build follows the links and ships the files themselves as package data
(``*.toml`` and ``*.json``; ``data_schemas/regenerate.py`` is a checkout tool and is not shipped), so
one canonical copy serves both a source checkout and a wheel install. Everything here is found
through :mod:`importlib.resources`, never relative to ``__file__``.
"""

from __future__ import annotations

from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Final

PIPELINES: Final = "pipelines"
"""Subfolder of the default TOML configs (``<dataset>.toml``, ``train_<model>.toml``)."""
DATA_SCHEMAS: Final = "data_schemas"
"""Subfolder of the versioned shard-schema snapshots (``sample_v<version>_<dataset>.json``)."""


def resource_dir(name: str) -> Path:
    """The installed folder ``name`` (``PIPELINES`` or ``DATA_SCHEMAS``) as a filesystem path.

    The path is returned whether or not it exists; the loaders say what is missing, naming the file.

    Raises:
        FileNotFoundError: the package is not installed on a filesystem (a zip import).
    """
    folder: Traversable = files(__name__).joinpath(name)
    if not isinstance(folder, Path):
        raise FileNotFoundError(f"cgtp_data resources {name!r} are not on a filesystem ({folder}); "
                                "install cgtp from its wheel or a checkout, not a zip")
    return folder


def pipelines_dir() -> Path:
    """The default configs' folder of this installation (``pipelines/`` of a checkout)."""
    return resource_dir(PIPELINES)


def data_schemas_dir() -> Path:
    """The schema snapshots' folder of this installation (``data_schemas/`` of a checkout)."""
    return resource_dir(DATA_SCHEMAS)

"""The adapter interface every dataset implements, and the registry keyed by ``DatasetName``.

An adapter turns one *scene source* (a file, or one record of a file) into a ``Scene`` with its
pair chosen. It knows nothing about features or Parquet. One adapter instance lives in each
worker and caches maps there (parsed once per worker).
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Final

from cgtp_data.errors import ConfigError
from cgtp_data.scene import DatasetName, Scene


@dataclass(frozen=True, slots=True)  # 205,942 of them in a driver: no __dict__ each
class SceneSource:
    """Where one scene lives.

    Attributes:
        path: absolute path of the raw file.
        relative: path relative to ``--raw-dir`` (the ``source_file`` column).
        record: index of the record inside the file (TFRecord), 0 for one-scene files.
        offset: byte offset of that record, for messages; 0 for one-scene files.
    """

    path: Path
    relative: str
    record: int = 0
    offset: int = 0

    @property
    def key(self) -> str:
        """Stable identity of the source (used by resume and the error table)."""
        return self.relative if self.record == 0 and self.offset == 0 else f"{self.relative}#{self.record}"


@dataclass(frozen=True)
class AdapterOptions:
    """What an adapter needs besides the source.

    Attributes:
        raw_dir: dataset root. map_dir: where maps live (None: next to the data, or none).
        use_map: False for ``--no-map``: scenes carry no lane graph.
        split: ``train``/``val``/``test``; ``test`` means no future labels.
        t_obs, t_fut: the time windows of the config.
        min_history_points: observed points A and B need (besides being valid at step
            ``t_obs - 1``); ``FeatureConfig.min_history_points``. Adapters reject a scene below it.
        relation_oracle: Waymo only (``PairConfig.relation_oracle``): order validation pairs by the
            future-based influencer rule too. Off by default: only training pairs may be ordered by the
            future; validation and test pairs are ordered from the observed window.
    """

    raw_dir: Path
    map_dir: Path | None
    use_map: bool
    split: str
    t_obs: int
    t_fut: int
    min_history_points: int = 2
    relation_oracle: bool = False


class DatasetAdapter(ABC):
    """Raw format to ``Scene``. Subclasses set ``dataset`` and implement the two methods."""

    dataset: ClassVar[DatasetName]

    def __init__(self, options: AdapterOptions) -> None:
        self.options = options

    @abstractmethod
    def list_sources(self) -> list[SceneSource]:
        """Every scene source under ``raw_dir``, sorted (stable across machines)."""

    @abstractmethod
    def load_scene(self, source: SceneSource) -> Scene:
        """Read one scene and choose its pair.

        Raises:
            RawDataError, SceneError, MissingMapError, MapFormatError: with the file named.
        """

    def map_warnings(self) -> dict[str, int]:
        """Problems tolerated in the maps read so far, per map file (e.g. degenerate lanes skipped).

        The pipeline adds them to the chunk journals; the run summary counts each map file once.
        """
        return {}


_REGISTRY: Final = {
    DatasetName.ARGOVERSE: "cgtp_data.datasets.argoverse.adapter:ArgoverseAdapter",
    DatasetName.SYNTHETIC: "cgtp_data.datasets.synthetic.adapter:SyntheticAdapter",
    DatasetName.ARGOVERSE2: "cgtp_data.datasets.argoverse2.adapter:Argoverse2Adapter",
    DatasetName.WAYMO: "cgtp_data.datasets.waymo.adapter:WaymoAdapter",
}


def adapter_class(name: DatasetName | str) -> type[DatasetAdapter]:
    """The adapter class of a dataset, imported on demand (Waymo's protobuf only when asked).

    Raises:
        ConfigError: unknown dataset name.
    """
    try:
        key = DatasetName(name) if isinstance(name, str) else name
    except ValueError as exc:
        known = ", ".join(d.value for d in DatasetName)
        raise ConfigError(f"unknown dataset {name!r}; known: {known}") from exc
    module_name, _, cls_name = _REGISTRY[key].partition(":")
    cls: type[DatasetAdapter] = getattr(importlib.import_module(module_name), cls_name)
    return cls

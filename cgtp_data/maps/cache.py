"""On-disk cache of parsed lane graphs, keyed by the map file's content.

Parsing a city-scale vector map (the 7.5k-segment Argoverse 1 XML of ``cgtp-synth --map-size city``,
or a real Argoverse 1 city) costs most of a worker's start-up. The first worker that parses a map
stores the graph here; the others (and later runs) load it instead.

* **Key.** The BLAKE2b digest of the file's bytes, with the parser's name and version and this
  module's :data:`FORMAT_VERSION` mixed in: an edited map, a changed parser or a changed layout
  gets a new entry (old ones are simply never read again).
* **Where.** ``$CGTP_CACHE_DIR/maps/`` (default ``~/.cache/cgtp/maps/``; see
  :func:`cgtp_data.sample_data.cache_dir`), or the folder ``$CGTP_MAP_CACHE`` names;
  ``CGTP_MAP_CACHE=0`` (or ``off``) turns the cache off.
* **Format.** One uncompressed ``.npz`` per map (numpy arrays only, ``allow_pickle=False``: nothing
  in it is executed): lane ids, stacked centerlines, links, neighbours and flags, plus the
  parser's notes (e.g. the degenerate lanes it skipped).
* **Safety.** Written to a private temporary file and renamed into place (readers never see a
  half-written file; racing workers both succeed). A file that does not load (truncated, a bad
  CRC inside the zip, wrong arrays or shapes, another format) is reported with a warning naming
  it, and the map is parsed and the entry rewritten. A cache folder that cannot be written is
  warned about once; parsing then goes on without a cache.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from cgtp_data.maps.lane_graph import LaneColumns, LaneGraph, TurnDirection

logger = logging.getLogger(__name__)

FORMAT_VERSION: Final = 1
"""Layout of the cached arrays; bump it when :func:`graph_to_arrays` changes."""
CACHE_ENV: Final = "CGTP_MAP_CACHE"
"""``CGTP_MAP_CACHE=0`` (or ``off``, ``false``, ``no``) disables the cache; any other value is its folder."""
_OFF: Final = ("0", "off", "false", "no")
_SUBDIR: Final = "maps"
_READ_CHUNK: Final = 1 << 20
_TURN_OF_CODE: Final = {-1: TurnDirection.RIGHT, 0: TurnDirection.NONE, 1: TurnDirection.LEFT}
_ARRAYS: Final = (
    "format", "lane_ids", "num_points", "points", "num_successors", "successors", "num_predecessors",
    "predecessors", "left", "has_left", "right", "has_right", "is_intersection", "has_traffic_control", "turn",
    "notes",
)
_unwritable_warned: set[str] = set()


@dataclass(frozen=True)
class ParsedMap:
    """A parsed map and what its parser noted about it.

    Attributes:
        graph: the lane graph. notes: one message per problem the parser tolerated (e.g. a skipped lane).
    """

    graph: LaneGraph
    notes: tuple[str, ...] = ()


def cache_enabled() -> bool:
    return os.environ.get(CACHE_ENV, "").strip().lower() not in _OFF


def default_cache_dir() -> Path:
    """``$CGTP_MAP_CACHE`` if it names a folder, else ``$CGTP_CACHE_DIR/maps`` (default ``~/.cache/cgtp/maps``)."""
    named = os.environ.get(CACHE_ENV, "").strip()
    if named and named.lower() not in _OFF and named.lower() not in ("1", "on", "true", "yes"):
        return Path(named).expanduser()
    from cgtp_data.sample_data import cache_dir

    return cache_dir() / _SUBDIR


def content_key(path: Path, parser: str, parser_version: int) -> str:
    """Hex digest naming the cache entry of ``path`` as parsed by ``parser`` (version ``parser_version``).

    Raises:
        OSError: the file cannot be read.
    """
    digest = hashlib.blake2b(digest_size=16)
    digest.update(f"{parser}:{parser_version}:{FORMAT_VERSION}\n".encode())
    with open(path, "rb") as handle:
        while chunk := handle.read(_READ_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def graph_to_arrays(parsed: ParsedMap) -> dict[str, np.ndarray]:
    """The arrays of one cache entry (see the module docstring); lanes in id order."""
    lanes = parsed.graph.lanes()
    ids = np.array([lane.lane_id for lane in lanes], dtype=np.int64)
    num_points = np.array([len(lane.centerline) for lane in lanes], dtype=np.int64)
    points = (
        np.concatenate([np.asarray(lane.centerline, dtype=np.float64) for lane in lanes])
        if lanes
        else np.zeros((0, 2), dtype=np.float64)
    )

    def flat(links: Sequence[tuple[int, ...]]) -> tuple[np.ndarray, np.ndarray]:
        counts = np.array([len(x) for x in links], dtype=np.int64)
        values = np.array([i for x in links for i in x], dtype=np.int64)
        return counts, values

    num_succ, succ = flat([lane.successors for lane in lanes])
    num_pred, pred = flat([lane.predecessors for lane in lanes])
    return {
        "format": np.array([FORMAT_VERSION], dtype=np.int64),
        "lane_ids": ids,
        "num_points": num_points,
        "points": points,
        "num_successors": num_succ,
        "successors": succ,
        "num_predecessors": num_pred,
        "predecessors": pred,
        "left": np.array([lane.left_neighbor or 0 for lane in lanes], dtype=np.int64),
        "has_left": np.array([lane.left_neighbor is not None for lane in lanes], dtype=bool),
        "right": np.array([lane.right_neighbor or 0 for lane in lanes], dtype=np.int64),
        "has_right": np.array([lane.right_neighbor is not None for lane in lanes], dtype=bool),
        "is_intersection": np.array([lane.is_intersection for lane in lanes], dtype=bool),
        "has_traffic_control": np.array([lane.has_traffic_control for lane in lanes], dtype=bool),
        "turn": np.array([lane.turn_direction.code for lane in lanes], dtype=np.int8),
        "notes": np.array(parsed.notes, dtype=np.str_) if parsed.notes else np.zeros(0, dtype="<U1"),
    }


def graph_from_arrays(arrays: dict[str, np.ndarray], map_id: str) -> ParsedMap:
    """Rebuild a :class:`ParsedMap` from :func:`graph_to_arrays` output.

    Raises:
        ValueError: inconsistent arrays (another format, wrong sizes).
    """
    missing = [name for name in _ARRAYS if name not in arrays]
    if missing:
        raise ValueError(f"missing arrays {missing}")
    if arrays["format"].tolist() != [FORMAT_VERSION]:
        raise ValueError(f"format {arrays['format'].tolist()}, this code reads format {FORMAT_VERSION}")
    ids = arrays["lane_ids"].tolist()
    num_points = arrays["num_points"]
    points = arrays["points"]
    n = len(ids)
    per_lane = ("num_points", "num_successors", "num_predecessors", "left", "has_left", "right", "has_right",
                "is_intersection", "has_traffic_control", "turn")
    if any(arrays[name].shape != (n,) for name in per_lane):
        raise ValueError("per-lane arrays of different lengths")
    if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] != int(num_points.sum()):
        raise ValueError(f"points of shape {points.shape} for {int(num_points.sum())} centerline points")
    for count, values in (("num_successors", "successors"), ("num_predecessors", "predecessors")):
        if arrays[values].shape != (int(arrays[count].sum()),):
            raise ValueError(f"{values} do not match {count}")
    if not set(arrays["turn"].tolist()) <= set(_TURN_OF_CODE):
        raise ValueError("unknown turn code")
    succ, pred = arrays["successors"].tolist(), arrays["predecessors"].tolist()
    succ_end = np.cumsum(arrays["num_successors"])
    succ_start, succ_end_list = (succ_end - arrays["num_successors"]).tolist(), succ_end.tolist()
    pred_end = np.cumsum(arrays["num_predecessors"])
    pred_start, pred_end_list = (pred_end - arrays["num_predecessors"]).tolist(), pred_end.tolist()
    left = [v if ok else None for v, ok in zip(arrays["left"].tolist(), arrays["has_left"].tolist(), strict=True)]
    right = [v if ok else None for v, ok in zip(arrays["right"].tolist(), arrays["has_right"].tolist(), strict=True)]
    inter, control = arrays["is_intersection"].tolist(), arrays["has_traffic_control"].tolist()
    turn = [_TURN_OF_CODE[c] for c in arrays["turn"].tolist()]
    columns = LaneColumns(
        lane_ids=ids,
        points=points,
        num_points=num_points,
        successors=[tuple(succ[a:b]) for a, b in zip(succ_start, succ_end_list, strict=True)],
        predecessors=[tuple(pred[a:b]) for a, b in zip(pred_start, pred_end_list, strict=True)],
        left_neighbor=left,
        right_neighbor=right,
        is_intersection=inter,
        has_traffic_control=control,
        turn_direction=turn,
    )
    return ParsedMap(LaneGraph.from_columns(columns, map_id=map_id), tuple(str(s) for s in arrays["notes"].tolist()))


def _entry_path(cache_dir: Path, parser: str, key: str) -> Path:
    return cache_dir / f"{parser}-v{FORMAT_VERSION}-{key}.npz"


def _load(path: Path, map_id: str) -> ParsedMap | None:
    """The cached map at ``path``, or None (absent, or unusable: then a warning names the file)."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
        return graph_from_arrays(arrays, map_id)
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        logger.warning("%s: unusable map cache entry (%s: %s); parsing the map again and rewriting it",
                       path, type(exc).__name__, exc)
        return None


def _store(path: Path, parsed: ParsedMap) -> None:
    """Write the entry atomically (private temporary file in the same folder, then rename)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        if str(path.parent) not in _unwritable_warned:
            _unwritable_warned.add(str(path.parent))
            logger.warning("%s: cannot write the map cache (%s); maps are parsed without it", path.parent, exc)
        return
    try:
        with os.fdopen(fd, "wb") as handle:
            arrays: dict[str, Any] = graph_to_arrays(parsed)
            np.savez(handle, **arrays)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        logger.warning("%s: cannot write the map cache entry (%s)", path, exc)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def cached_parse(
    path: Path,
    parse: Callable[[Path], ParsedMap],
    parser: str,
    parser_version: int,
    cache_dir: Path | None = None,
) -> ParsedMap:
    """``parse(path)``, through the cache (module docstring).

    Args:
        path: the map file. parse: the parser (its errors propagate; failures are not cached).
        parser, parser_version: name and version of the parser, part of the key.
        cache_dir: the cache folder (default :func:`default_cache_dir`).

    The graph's ``map_id`` is ``str(path)`` whether it was parsed or loaded.
    """
    if not cache_enabled():
        return parse(path)
    try:
        key = content_key(path, parser, parser_version)
    except OSError:
        return parse(path)  # the parser reports the unreadable file in its own words
    entry = _entry_path(cache_dir if cache_dir is not None else default_cache_dir(), parser, key)
    cached = _load(entry, str(path))
    if cached is not None:
        logger.debug("%s: lane graph loaded from the map cache %s", path, entry)
        for note in cached.notes:
            logger.warning("%s (noted when the map was parsed into the cache)", note)
        return cached
    parsed = parse(path)
    _store(entry, parsed)
    return parsed

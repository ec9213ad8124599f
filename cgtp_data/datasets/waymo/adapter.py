"""Waymo Open Motion adapter: TFRecord files of ``Scenario`` protos to ``Scene``.

One scene source per TFRecord record. Tracks go onto the scene's time grid of
``t_obs + t_fut`` steps (11 + 80 at 10 Hz by default), the current step being the proto's
``current_time_index``. The pair is the influencer / reactor of the 2 ``objects_of_interest``
(see :mod:`cgtp_data.datasets.waymo.relation`), or else the first track to predict and the SDC.
Lanes come from the ``LaneCenter`` map features, one ``LaneGraph`` per scenario.
See ``docs/waymo.md`` for every rule.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Final

import numpy as np
from google.protobuf.message import DecodeError

from cgtp_data.datasets.base import AdapterOptions, DatasetAdapter, SceneSource
from cgtp_data.datasets.waymo import proto, wire
from cgtp_data.datasets.waymo.relation import AgentPath, PairRelation, classify_pair
from cgtp_data.datasets.waymo.states import STATE_COLUMNS, state_array, state_array_lite, state_array_protobuf
from cgtp_data.datasets.waymo.tfrecord import read_record, scan_records
from cgtp_data.errors import MapFormatError, RawDataError, SceneError
from cgtp_data.maps.lane_graph import LaneColumns, LaneGraph
from cgtp_data.maps.lane_topology import lane_flags
from cgtp_data.scene import DatasetName, ObjectType, Scene, Track
from cgtp_data.types import NDArrayBool, NDArrayF64, NDArrayI64

logger = logging.getLogger(__name__)

TFRECORD_GLOB: Final = "*.tfrecord*"
"""Files listed under ``raw_dir`` (recursively): ``training.tfrecord-00000-of-01000`` and the like."""

STEP_S: Final = 0.1
"""Waymo's sampling period (10 Hz); used only to extend timestamps past the end of a short record."""

_OBJECT_TYPES: Final = {
    1: ObjectType.VEHICLE,
    2: ObjectType.PEDESTRIAN,
    3: ObjectType.CYCLIST,
    4: ObjectType.OTHER,
}

_TRACK_TYPES: Final = {
    code: (_OBJECT_TYPES.get(code, ObjectType.OTHER), name) for code, name in proto.TRACK_TYPE_NAMES.items()
}
"""``Track.object_type`` code -> (object type, dataset type name) for the codes the proto declares (others:
:func:`_other_track_type`)."""

# Columns of the state array (cgtp_data.datasets.waymo.states.STATE_COLUMNS).
_X, _Y, _HEADING, _VX, _VY, _LENGTH, _WIDTH, _VALID = range(len(STATE_COLUMNS))


class WaymoAdapter(DatasetAdapter):
    """Waymo Open Motion ``Scenario`` TFRecords (no TensorFlow)."""

    dataset: ClassVar[DatasetName] = DatasetName.WAYMO

    def __init__(self, options: AdapterOptions) -> None:
        super().__init__(options)

    # ------------------------------------------------------------------------------ listing
    def list_sources(self) -> list[SceneSource]:
        """One source per record of every ``*.tfrecord*`` file under ``raw_dir``, sorted.

        A file whose framing breaks at some record still lists the records before it, plus one
        source at the bad record's offset, so that its failure reaches the error table.

        Raises:
            RawDataError: ``raw_dir`` is not a directory.
        """
        raw_dir = Path(self.options.raw_dir)
        if not raw_dir.is_dir():
            raise RawDataError(f"{raw_dir}: Waymo raw directory not found (expected TFRecord files of Scenario protos)")
        files = sorted(
            (p for p in raw_dir.rglob(TFRECORD_GLOB) if p.is_file()), key=lambda p: p.relative_to(raw_dir).as_posix()
        )
        sources: list[SceneSource] = []
        for path in files:
            relative = path.relative_to(raw_dir).as_posix()
            try:
                scan = scan_records(path)
            except RawDataError as exc:
                logger.warning("%s", exc)
                sources.append(SceneSource(path=path, relative=relative, record=0, offset=0))
                continue
            sources.extend(
                SceneSource(path=path, relative=relative, record=e.record_index, offset=e.offset) for e in scan.entries
            )
            if scan.error is not None and scan.error_record is not None and scan.error_offset is not None:
                logger.warning("%s (the records before it are kept)", scan.error)
                sources.append(
                    SceneSource(path=path, relative=relative, record=scan.error_record, offset=scan.error_offset)
                )
        return sources

    # ------------------------------------------------------------------------------ loading
    def load_scene(self, source: SceneSource) -> Scene:
        """Read the record of ``source``, build its tracks and map and choose the pair.

        Raises:
            RawDataError: bad framing or CRC, not a Scenario (e.g. the older tf.Example layout).
            SceneError: too short a history, no usable pair.
            MapFormatError: a lane the map cannot hold.
        """
        data = read_record(source.path, source.offset, source.record)
        where = f"{source.path}: record {source.record} at byte offset {source.offset}"
        scenario = parse_scenario(data, where)
        return scenario_to_scene(scenario, self.options, source, where, data)


def parse_scenario(data: bytes, where: str) -> Any:
    """Parse one record as a ``proto.ScenarioLite`` (states and lane points left as bytes); recognise the
    older tf.Example layout with a clear message.

    Raises:
        RawDataError: not a ``Scenario`` record.
    """
    try:
        scenario = proto.ScenarioLite.FromString(data)
    except DecodeError as exc:
        raise RawDataError(_not_a_scenario_message(data, where, f"protobuf: {exc}")) from exc
    if not scenario.scenario_id and len(scenario.tracks) == 0:
        raise RawDataError(_not_a_scenario_message(data, where, "no scenario_id and no tracks"))
    return scenario


def _not_a_scenario_message(data: bytes, where: str, detail: str) -> str:
    keys = _tf_example_keys(data)
    if keys:
        shown = ", ".join(repr(k) for k in keys[:4])
        return (
            f"{where}: this is a tf.Example record ({len(keys)} features such as {shown}), the older tf.Example"
            " layout of the Waymo Open Motion dataset, not a Scenario proto. This adapter reads only the"
            " 'scenario' TFRecords of the dataset: point --raw-dir at those."
        )
    return f"{where}: the record is not a waymo.open_dataset.Scenario ({detail})"


def _tf_example_keys(data: bytes) -> list[str]:
    """Feature keys if ``data`` parses as a tf.Example with features, else []."""
    try:
        example = proto.TfExample.FromString(data)
    except DecodeError:
        return []
    return sorted(entry.key for entry in example.features.feature)


# ---------------------------------------------------------------------------------- scene
def scenario_to_scene(
    scenario: Any, options: AdapterOptions, source: SceneSource, where: str, data: bytes | None = None
) -> Scene:
    """Build the ``Scene`` of a parsed ``ScenarioLite`` or ``Scenario`` (the adapter's pure core).

    ``data``, the record's bytes, enables the vectorised decoders of states and lane points
    (:mod:`.states`, :mod:`.wire`); without it (or where they decline) protobuf reads them.

    Raises:
        RawDataError, SceneError, MapFormatError: see :meth:`WaymoAdapter.load_scene`.
    """
    scene_id = str(scenario.scenario_id)
    where = f"{where} (scenario {scene_id})"
    timestamps_all = np.asarray(scenario.timestamps_seconds, dtype=np.float64)
    num_proto_steps = int(timestamps_all.shape[0])
    tracks_pb = scenario.tracks
    if len(tracks_pb) == 0:
        raise SceneError(f"{where}: the scenario has no tracks")
    # Each track's states container once: the length check, the state decoder and the search bound share them
    # (every access to ``track.states`` builds a new container).
    per_track = [track.states for track in tracks_pb]
    bad = [i for i, states in enumerate(per_track) if len(states) != num_proto_steps]
    if bad:
        raise RawDataError(
            f"{where}: track {bad[0]} has {len(per_track[bad[0]])} states but the scenario has"
            f" {num_proto_steps} timestamps ({len(bad)} tracks disagree)"
        )
    current = int(scenario.current_time_index)
    t_obs, t_fut = options.t_obs, options.t_fut
    if current + 1 < t_obs or current >= num_proto_steps:
        raise SceneError(
            f"{where}: current_time_index {current} with {num_proto_steps} steps leaves fewer than t_obs={t_obs}"
            " observed steps"
        )
    available_future = num_proto_steps - current - 1
    has_future = options.split != "test" and available_future > 0 and t_fut > 0
    if options.split != "test" and available_future == 0 and t_fut > 0:
        logger.warning("%s: no future steps in a %r split; treated as a test scene", where, options.split)
    first = current - t_obs + 1
    num_steps = t_obs + t_fut
    # Proto steps copied onto the grid: [first, first + take). Without a future (test split) only the
    # observed ones; the grid keeps its t_fut future steps, all invalid, so every scene has the same shape.
    take = min(num_steps if has_future else t_obs, num_proto_steps - first)
    timestamps = np.empty(num_steps, dtype=np.float64)
    take_times = min(num_steps, num_proto_steps - first)
    timestamps[:take_times] = timestamps_all[first : first + take_times]
    if take_times < num_steps:
        timestamps[take_times:] = timestamps[take_times - 1] + STEP_S * np.arange(1, num_steps - take_times + 1)

    states_end = _end_of_states(scenario, data, per_track)
    states = _states(scenario, data, num_proto_steps, states_end, per_track)  # (N, S, 8)
    tracks = _make_tracks(tracks_pb, states[:, first : first + take], num_steps, t_obs)
    order_by_future = has_future and (options.split == "train" or options.relation_oracle)
    agent_a, agent_b, relation, pair_extra = choose_pair(
        scenario, tracks, t_obs, has_future, where, order_by_future=order_by_future
    )
    # Bike lanes are start lanes only for a pair with a cyclist (then for both agents: one lane graph).
    cyclist = ObjectType.CYCLIST in (tracks[agent_a].object_type, tracks[agent_b].object_type)
    lane_graph = None
    if options.use_map:
        lane_graph = build_lane_graph(
            scenario, current, scene_id, data, index_bike_lanes=cyclist, points_from=states_end or 0
        )

    extra = {
        "record": str(source.record),
        "offset": str(source.offset),
        "current_time_index": str(current),
        "sdc_track_id": _track_id_at(tracks, int(scenario.sdc_track_index)),
        **pair_extra,
    }
    return Scene(
        dataset=DatasetName.WAYMO,
        split=options.split,
        scene_id=scene_id,
        city=scene_id,
        source_file=source.relative,
        timestamps_s=timestamps,
        t_obs=t_obs,
        tracks=tracks,
        agent_a=agent_a,
        agent_b=agent_b,
        has_future=has_future,
        lane_graph=lane_graph,
        relation=relation,
        extra=extra,
    )


def _end_of_states(scenario: Any, data: bytes | None, per_track: Sequence[Sequence[Any]] | None = None) -> int | None:
    """Byte offset in ``data`` just past the last track's last state of a ``ScenarioLite`` (None if unknown).

    ``per_track``: each track's ``states`` container, if the caller has them already.

    The state decoder's search bound, and a hint for the lane points: writers serialize a ``Scenario``'s
    fields in field-number order, so the map (field 8) follows the tracks (field 2), and the search for the
    first lane point can start there rather than scan the ~0.7 MB of states (:func:`_lane_points` searches
    from byte 0 again when the hint is wrong).
    """
    if data is None or not isinstance(scenario, proto.ScenarioLite) or not len(scenario.tracks):
        return None
    states = scenario.tracks[-1].states if per_track is None else per_track[-1]
    return wire.end_of_last(data, states[-1]) if len(states) else None


def _states(
    scenario: Any,
    data: bytes | None,
    num_steps: int,
    end: int | None = None,
    per_track: Sequence[Sequence[Any]] | None = None,
) -> NDArrayF64:
    """(N, S, 8) states of every track: from the record bytes when possible, else through protobuf.

    ``end``: :func:`_end_of_states` of ``scenario`` (None: unknown). ``per_track``: each track's ``states``
    container of a ``ScenarioLite`` ``scenario``, if the caller has them already.
    """
    if data is not None:
        if isinstance(scenario, proto.ScenarioLite):
            lite_tracks = scenario.tracks
        else:
            lite_tracks, per_track = proto.ScenarioLite.FromString(data).tracks, None
        states = state_array_lite(data, lite_tracks, num_steps, end, per_track)
        if states is None:
            states = state_array(data, len(lite_tracks), num_steps)
        if states is not None:
            return states
    full = scenario if isinstance(scenario, proto.Scenario) else proto.Scenario.FromString(data)
    return state_array_protobuf(full.tracks, num_steps)


def _make_tracks(tracks_pb: Sequence[Any], window: NDArrayF64, num_steps: int, t_obs: int) -> tuple[Track, ...]:
    """The ``Track`` of every proto track on the scene's grid of ``num_steps`` steps.

    Args:
        window: (N, take, 8) states of the grid's first ``take`` steps (the rest are invalid).

    Each track's arrays are views into one contiguous array per quantity, zeros where not valid.
    """
    n, take = window.shape[0], window.shape[1]
    valid = np.zeros((n, num_steps), dtype=bool)
    observed = valid[:, :take]
    np.greater(window[:, :, _VALID], 0.5, out=observed)
    xy = np.zeros((n, num_steps, 2), dtype=np.float64)
    velocity = np.zeros((n, num_steps, 2), dtype=np.float64)
    heading = np.zeros((n, num_steps), dtype=np.float64)
    # Copied where observed into the zeros (np.where without its temporaries: the same values, +0.0 elsewhere).
    for column, out in (
        (_X, xy[:, :take, 0]),
        (_Y, xy[:, :take, 1]),
        (_VX, velocity[:, :take, 0]),
        (_VY, velocity[:, :take, 1]),
        (_HEADING, heading[:, :take]),
    ):
        np.copyto(out, window[:, :, column], where=observed)
    boxes = _boxes(window[:, :, _LENGTH], window[:, :, _WIDTH], observed, t_obs - 1)
    ids, object_types, type_names = [], [], []
    for track_pb in tracks_pb:
        ids.append(str(track_pb.id))  # int32 field: already a Python int
        code = track_pb.object_type
        object_type, type_name = _TRACK_TYPES.get(code) or _other_track_type(code)
        object_types.append(object_type)
        type_names.append(type_name)
    if len(ids) != n:
        raise ValueError(f"{len(ids)} proto tracks but states of {n}")
    # Positional, in Track's field order (keywords cost a quarter more for the hundreds of tracks of a scene).
    # Iterating the arrays yields the same per-track views as indexing them, without an index per track.
    return tuple(map(Track, ids, object_types, xy, valid, heading, velocity, boxes, type_names))


def _other_track_type(type_code: int) -> tuple[ObjectType, str]:
    """``(OTHER, "TYPE_<code>")``: a ``Track.object_type`` code that :data:`_TRACK_TYPES` does not know."""
    return ObjectType.OTHER, f"TYPE_{type_code}"


def _boxes(
    length: NDArrayF64, width: NDArrayF64, valid: NDArrayBool, current: int
) -> list[tuple[float, float] | None]:
    """(length, width) in metres per track: at the current step, else at the nearest valid step with a
    positive size (the earlier one on a tie), else None.

    Args:
        length, width: (N, S) box sizes of the first S grid steps. valid: (N, S) bool.
        current: grid index of the current step.
    """
    num_steps = length.shape[1]
    good = valid & (length > 0) & (width > 0)
    # Steps from the current one where the size is good, past every step (num_steps + 1) where it is not.
    distance = np.where(good, np.abs(np.arange(num_steps, dtype=np.int32) - current), num_steps + 1)
    pick = np.argmin(distance, axis=1)  # the first minimum: the earlier step on a tie
    rows = np.arange(length.shape[0])
    has_box = (distance[rows, pick] <= num_steps).tolist()  # some step is good
    chosen = zip(length[rows, pick].tolist(), width[rows, pick].tolist(), has_box, strict=True)
    return [(box_length, box_width) if has else None for box_length, box_width, has in chosen]


def _track_id_at(tracks: Sequence[Track], index: int) -> str:
    return tracks[index].track_id if 0 <= index < len(tracks) else ""


# ---------------------------------------------------------------------------------- pair
def choose_pair(
    scenario: Any,
    tracks: Sequence[Track],
    t_obs: int,
    has_future: bool,
    where: str,
    order_by_future: bool | None = None,
) -> tuple[int, int, str | None, dict[str, str]]:
    """``(agent_a, agent_b, relation, extra)``: indices into ``tracks`` and the relation label.

    With exactly 2 ``objects_of_interest``: A = influencer, B = reactor. The *order* comes from the
    influencer rule on the futures when ``order_by_future`` (training labels, or the validation
    oracle), else from the rule on the observed window alone (validation and test by default: the
    order is a model input there and must not read the future). The *relation label*, stated for the
    first object of interest, comes from the futures whenever the scene has them (a label, like the
    future positions; it names no role, so it does not tell which agent is A), else from the observed
    window. Otherwise A = first of ``tracks_to_predict``, B = the SDC (or, if that is A, the next track
    to predict) and no relation.

    Args:
        order_by_future: None: the same as ``has_future`` (the rule of training scenes).

    Raises:
        SceneError: an id or index that names no track, or no second agent.
    """
    if order_by_future is None:
        order_by_future = has_future
    if order_by_future and not has_future:
        raise ValueError("order_by_future needs a scene with a future")
    index_of_id = {int(t.track_id): k for k, t in enumerate(tracks)}
    interest = [int(i) for i in scenario.objects_of_interest]
    if len(interest) == 2 and interest[0] != interest[1]:
        missing = [i for i in interest if i not in index_of_id]
        if missing:
            raise SceneError(f"{where}: objects_of_interest id {missing[0]} is not a track id")
        k1, k2 = index_of_id[interest[0]], index_of_id[interest[1]]
        label = pair_relation(tracks[k1], tracks[k2], t_obs, has_future)
        order = label if order_by_future == has_future else pair_relation(tracks[k1], tracks[k2], t_obs, False)
        influencer, reactor = (k1, k2) if order.influencer == 0 else (k2, k1)
        extra = {
            "pair_rule": "objects_of_interest",
            "objects_of_interest": f"{interest[0]},{interest[1]}",
            "pair_order_window": "future" if order_by_future else "observed",
            "relation_window": "future" if has_future else "observed",
            "conflict_steps": "" if label.step_1 is None else f"{label.step_1},{label.step_2}",
            "pair_distance_m": f"{label.distance_m:.3f}",
        }
        return influencer, reactor, label.relation, extra
    if len(interest) not in (0, 2):
        logger.debug("%s: %d objects_of_interest; using tracks_to_predict and the SDC", where, len(interest))
    predict = [int(r.track_index) for r in scenario.tracks_to_predict]
    for index in predict:
        if not 0 <= index < len(tracks):
            raise SceneError(f"{where}: tracks_to_predict index {index} outside the {len(tracks)} tracks")
    if not predict:
        raise SceneError(f"{where}: no tracks_to_predict and not 2 objects_of_interest: no pair to choose")
    agent_a = predict[0]
    sdc = int(scenario.sdc_track_index)
    if 0 <= sdc < len(tracks) and sdc != agent_a:
        agent_b, rule = sdc, "tracks_to_predict+sdc"
    elif len(predict) > 1:
        agent_b, rule = predict[1], "tracks_to_predict"
    else:
        raise SceneError(
            f"{where}: the only track to predict is the SDC (sdc_track_index {sdc}) and there is no other: no pair"
        )
    return agent_a, agent_b, None, {"pair_rule": rule}


def pair_relation(track_1: Track, track_2: Track, t_obs: int, has_future: bool) -> PairRelation:
    """The influencer rule on two tracks: their futures from the current step on, or the observed part.

    With a future: paths run from the current step (index ``t_obs - 1``) to the end, reference
    step 0. Without one (test split): the observed steps, reference step ``t_obs - 1``.
    """
    window = slice(t_obs - 1, None) if has_future else slice(0, t_obs)
    ref_step = 0 if has_future else t_obs - 1
    return classify_pair(_agent_path(track_1, window), _agent_path(track_2, window), ref_step)


def _agent_path(track: Track, window: slice) -> AgentPath:
    heading = track.heading_rad if track.heading_rad is not None else np.zeros(track.valid.shape[0])
    box = track.box_length_width_m or track.object_type.default_box_length_width_m
    return AgentPath(
        xy=track.xy[window], valid=track.valid[window], heading_rad=heading[window], box_length_width_m=box
    )


# ---------------------------------------------------------------------------------- map
_MAP_POINT_FIELDS: Final = {
    1: ("x", wire.WIRE_FIXED64, "<f8"),
    2: ("y", wire.WIRE_FIXED64, "<f8"),
    3: ("z", wire.WIRE_FIXED64, "<f8"),
}
_POLYLINE_TAG: Final = 0x42
"""Tag byte of ``LaneCenter.polyline`` (field 8, length-delimited)."""


def build_lane_graph(
    scenario: Any,
    current: int,
    map_id: str,
    data: bytes | None = None,
    index_bike_lanes: bool = True,
    points_from: int = 0,
) -> LaneGraph:
    """The ``LaneGraph`` of a scenario's ``LaneCenter`` features.

    ``exit_lanes`` are successors, ``entry_lanes`` predecessors, the first left / right neighbour
    is kept. ``is_intersection`` and ``turn_direction`` are derived from the geometry and the links
    (:mod:`cgtp_data.maps.lane_topology`: lanes crossing other lanes, their fork / merge siblings, sharp
    corners; a junction lane turning more than 30 degrees is LEFT / RIGHT); the proto's
    ``interpolating`` flag is not an intersection flag and is not used. ``has_traffic_control``: named
    by a stop sign, or by a traffic signal state at any step up to the current one. Lanes with fewer
    than 2 points are dropped. Bike lanes (``TYPE_BIKE_LANE``) stay in the graph, but with
    ``index_bike_lanes=False`` they are left out of its spatial index, so they are never start lanes.

    Args:
        scenario: a parsed ``proto.ScenarioLite`` (fast: the points are read from ``data``) or
            ``proto.Scenario``.
        data: the record's bytes (needed for the fast path of a ``ScenarioLite``).
        points_from: where in ``data`` the lane points probably start (a hint for the fast path).

    Raises:
        MapFormatError: duplicate lane ids.
    """
    controlled: set[int] = set()
    lane_ids: list[int] = []
    lanes_pb: list[Any] = []
    for feature in scenario.map_features:
        # HasField on the oneof's members: the same test as WhichOneof, without building its name.
        if feature.HasField("lane"):
            lane_ids.append(int(feature.id))
            lanes_pb.append(feature.lane)
        elif feature.HasField("stop_sign"):
            controlled.update(feature.stop_sign.lane)  # repeated int64: Python ints already
    for step in scenario.dynamic_map_states[: current + 1]:
        controlled.update([s.lane for s in step.lane_states])

    polylines, links = _lane_fields(lanes_pb)
    counts = np.fromiter(map(len, polylines), dtype=np.int64, count=len(polylines))
    points = _lane_points(scenario, polylines, counts, data, points_from)
    keep = counts >= 2
    if not keep.all():
        logger.debug("%s: dropped %d lanes with fewer than 2 points", map_id, int((~keep).sum()))
        point_keep = np.repeat(keep, counts)
        points, counts = points[point_keep], counts[keep]
        kept = keep.tolist()
        lane_ids = [i for i, k in zip(lane_ids, kept, strict=True) if k]
        links = [row for row, k in zip(links, kept, strict=True) if k]
    successors, predecessors, left_neighbor, right_neighbor, lane_types = list(zip(*links, strict=True)) or [()] * 5
    index_of = {lane_id: k for k, lane_id in enumerate(lane_ids)}
    junction, turns, _ = lane_flags(
        points,
        counts,
        [[index_of[i] for i in pred if i in index_of] for pred in predecessors],
        [[index_of[i] for i in succ if i in index_of] for succ in successors],
    )
    lanes = LaneColumns(
        lane_ids=lane_ids,
        points=points,
        num_points=counts,
        successors=successors,
        predecessors=predecessors,
        left_neighbor=left_neighbor,
        right_neighbor=right_neighbor,
        is_intersection=junction.tolist(),
        has_traffic_control=[lane_id in controlled for lane_id in lane_ids],
        turn_direction=turns,
    )
    bike = (
        ()
        if index_bike_lanes
        else [i for i, lane_type in zip(lane_ids, lane_types, strict=True) if lane_type == proto.LANE_TYPE_BIKE]
    )
    try:
        return LaneGraph.from_columns(lanes, map_id=map_id, unindexed_lane_ids=bike)
    except MapFormatError as exc:
        raise MapFormatError(f"scenario {map_id}: {exc}") from exc


_LaneLinks = tuple[tuple[int, ...], tuple[int, ...], int | None, int | None, int]
"""A lane's (successors, predecessors, left neighbour or None, right neighbour or None, lane type code)."""


def _lane_fields(lanes_pb: Sequence[Any]) -> tuple[list[Any], list[_LaneLinks]]:
    """Each lane's polyline container and its :data:`_LaneLinks`, in one pass over the lanes.

    Each field is read once (every access builds a new container); the first left / right neighbour is kept.
    """
    polylines: list[Any] = []
    links: list[_LaneLinks] = []
    for lane in lanes_pb:
        polylines.append(lane.polyline)
        left, right = lane.left_neighbors, lane.right_neighbors
        links.append(
            (
                tuple(lane.exit_lanes),  # repeated int64: Python ints already
                tuple(lane.entry_lanes),
                left[0].feature_id if len(left) else None,
                right[0].feature_id if len(right) else None,
                lane.type,
            )
        )
    return polylines, links


def _read_polylines(
    data: bytes,
    layouts: Sequence[wire.Layout],
    counts: Sequence[int],
    firsts: Sequence[bytes],
    lasts: Sequence[bytes],
    search_from: int,
) -> NDArrayF64 | None:
    """(2, P) float64 x, y of every lane point read from the record bytes, searched from ``search_from``, or None.

    One layout (the usual case: every point has x, y and z): one search per lane (:func:`wire.read_fixed_runs`);
    otherwise, or if that declines, the scan of :func:`wire.read_repeated`.
    """
    if len(layouts) == 1:
        xy = wire.read_fixed_runs(data, _POLYLINE_TAG, layouts[0], counts, firsts, lasts, ("x", "y"), search_from)
        if xy is not None:
            return xy
    return wire.read_repeated(
        data, _POLYLINE_TAG, layouts, counts, firsts, lasts[-1], ("x", "y"), search_from=search_from
    )


def _lane_points(
    scenario: Any, polylines: Sequence[Any], counts: NDArrayI64, data: bytes | None, points_from: int = 0
) -> NDArrayF64:
    """(sum(counts), 2) float64 (x, y) of every lane's polyline, lanes in order.

    A ``ScenarioLite`` with the record's bytes: read straight from the bytes (:mod:`.wire`), searched from
    ``points_from`` and then, if that declines, from byte 0; otherwise, or when both decline, point by point
    through protobuf.
    """
    lite = isinstance(scenario, proto.ScenarioLite)
    if lite and data is not None:
        with_points = [polyline for polyline, n in zip(polylines, counts.tolist(), strict=True) if n]
        firsts = [polyline[0] for polyline in with_points]
        lasts = [polyline[-1] for polyline in with_points]
        layouts = wire.sample_layouts([*firsts, *lasts], _MAP_POINT_FIELDS)
        if layouts and all({"x", "y"} <= set(layout.fields) for layout in layouts):
            point_counts = counts.tolist()
            for search_from in dict.fromkeys((points_from, 0)):  # the hint, then byte 0 (once if the same)
                xy = _read_polylines(data, layouts, point_counts, firsts, lasts, search_from)
                if xy is not None:
                    return np.ascontiguousarray(xy.T)
    if lite:
        decoded = (proto.MapPoint.FromString(b) for polyline in polylines for b in polyline)
        coords = [(p.x, p.y) for p in decoded]
    else:
        coords = [(p.x, p.y) for polyline in polylines for p in polyline]
    return np.asarray(coords, dtype=np.float64).reshape(-1, 2)

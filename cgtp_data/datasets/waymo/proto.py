"""The subset of the Waymo Open Motion ``Scenario`` proto this project reads, built at import time.

No generated code and no TensorFlow: the message types are declared here as a
``FileDescriptorProto`` (proto2, the field numbers and types of ``scenario.proto`` and
``map.proto`` of waymo-open-dataset) and turned into classes with
``google.protobuf.message_factory.GetMessageClass``. Fields we do not declare (lidar, camera
tokens, road lines, boundaries...) are kept by protobuf as unknown fields and never decoded,
so this subset parses full records.

The types live in a private descriptor pool under the package ``cgtp.waymo_subset``, so they
never clash with the real ``waymo.open_dataset`` protos if those are imported too.

Also declared: the few fields of ``tensorflow.Example`` needed to recognise the older
tf.Example layout of the motion dataset (so such a file fails with a clear message).
"""

from __future__ import annotations

from typing import Any, Final

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE: Final = "cgtp.waymo_subset"

_F = descriptor_pb2.FieldDescriptorProto
_OPTIONAL: Final = _F.LABEL_OPTIONAL
_REPEATED: Final = _F.LABEL_REPEATED

# (name, number, label, type, type_name or None, packed)
_FieldSpec = tuple[str, int, int, int, str | None, bool]


def _field(
    name: str, number: int, label: int, ftype: int, type_name: str | None = None, packed: bool = False
) -> _FieldSpec:
    return (name, number, label, ftype, type_name, packed)


def _message(
    file_proto: descriptor_pb2.FileDescriptorProto,
    name: str,
    fields: list[_FieldSpec],
    oneofs: dict[str, list[str]] | None = None,
    enums: dict[str, list[tuple[str, int]]] | None = None,
) -> None:
    msg = file_proto.message_type.add()
    msg.name = name
    for enum_name, values in (enums or {}).items():
        enum = msg.enum_type.add()
        enum.name = enum_name
        for value_name, number in values:
            enum.value.add(name=value_name, number=number)
    oneof_of: dict[str, int] = {}
    for k, (oneof_name, members) in enumerate((oneofs or {}).items()):
        msg.oneof_decl.add(name=oneof_name)
        oneof_of.update({m: k for m in members})
    for fname, number, label, ftype, type_name, packed in fields:
        fd = msg.field.add(name=fname, number=number, label=label, type=ftype)
        if type_name is not None:
            fd.type_name = f".{PACKAGE}.{type_name}"
        if packed:
            fd.options.packed = True
        if fname in oneof_of:
            fd.oneof_index = oneof_of[fname]


def _build_file() -> descriptor_pb2.FileDescriptorProto:
    fp = descriptor_pb2.FileDescriptorProto(name="cgtp_waymo_subset.proto", package=PACKAGE, syntax="proto2")
    dbl, flt, i32, i64 = _F.TYPE_DOUBLE, _F.TYPE_FLOAT, _F.TYPE_INT32, _F.TYPE_INT64
    boolean, string = _F.TYPE_BOOL, _F.TYPE_STRING
    msg, enum, byt = _F.TYPE_MESSAGE, _F.TYPE_ENUM, _F.TYPE_BYTES

    # ---- map.proto
    _message(
        fp, "MapPoint", [_field("x", 1, _OPTIONAL, dbl), _field("y", 2, _OPTIONAL, dbl), _field("z", 3, _OPTIONAL, dbl)]
    )
    _message(fp, "LaneNeighbor", [_field("feature_id", 1, _OPTIONAL, i64)])
    _message(
        fp,
        "LaneCenter",
        [
            _field("speed_limit_mph", 1, _OPTIONAL, dbl),
            _field("type", 2, _OPTIONAL, enum, "LaneCenter.LaneType"),
            _field("interpolating", 3, _OPTIONAL, boolean),
            _field("polyline", 8, _REPEATED, msg, "MapPoint"),
            _field("entry_lanes", 9, _REPEATED, i64, packed=True),
            _field("exit_lanes", 10, _REPEATED, i64, packed=True),
            _field("left_neighbors", 11, _REPEATED, msg, "LaneNeighbor"),
            _field("right_neighbors", 12, _REPEATED, msg, "LaneNeighbor"),
        ],
        enums={
            "LaneType": [("TYPE_UNDEFINED", 0), ("TYPE_FREEWAY", 1), ("TYPE_SURFACE_STREET", 2), ("TYPE_BIKE_LANE", 3)]
        },
    )
    _message(fp, "StopSign", [_field("lane", 1, _REPEATED, i64), _field("position", 2, _OPTIONAL, msg, "MapPoint")])
    # Declared as empty messages: we only need to know which kind a feature is.
    for empty in ("RoadLine", "RoadEdge", "Crosswalk", "SpeedBump", "Driveway"):
        _message(fp, empty, [])
    kinds = [
        ("lane", 3, "LaneCenter"),
        ("road_line", 4, "RoadLine"),
        ("road_edge", 5, "RoadEdge"),
        ("stop_sign", 7, "StopSign"),
        ("crosswalk", 8, "Crosswalk"),
        ("speed_bump", 9, "SpeedBump"),
        ("driveway", 10, "Driveway"),
    ]
    _message(
        fp,
        "MapFeature",
        [_field("id", 1, _OPTIONAL, i64)] + [_field(n, k, _OPTIONAL, msg, t) for n, k, t in kinds],
        oneofs={"feature_data": [n for n, _, _ in kinds]},
    )
    _message(fp, "TrafficSignalLaneState", [_field("lane", 1, _OPTIONAL, i64), _field("state", 2, _OPTIONAL, i32)])

    # ---- scenario.proto
    _message(
        fp,
        "ObjectState",
        [
            _field("center_x", 2, _OPTIONAL, dbl),
            _field("center_y", 3, _OPTIONAL, dbl),
            _field("center_z", 4, _OPTIONAL, dbl),
            _field("length", 5, _OPTIONAL, flt),
            _field("width", 6, _OPTIONAL, flt),
            _field("height", 7, _OPTIONAL, flt),
            _field("heading", 8, _OPTIONAL, flt),
            _field("velocity_x", 9, _OPTIONAL, flt),
            _field("velocity_y", 10, _OPTIONAL, flt),
            _field("valid", 11, _OPTIONAL, boolean),
        ],
    )
    _message(
        fp,
        "Track",
        [
            _field("id", 1, _OPTIONAL, i32),
            _field("object_type", 2, _OPTIONAL, enum, "Track.ObjectType"),
            _field("states", 3, _REPEATED, msg, "ObjectState"),
        ],
        enums={
            "ObjectType": [
                ("TYPE_UNSET", 0),
                ("TYPE_VEHICLE", 1),
                ("TYPE_PEDESTRIAN", 2),
                ("TYPE_CYCLIST", 3),
                ("TYPE_OTHER", 4),
            ]
        },
    )
    _message(fp, "DynamicMapState", [_field("lane_states", 1, _REPEATED, msg, "TrafficSignalLaneState")])
    _message(
        fp,
        "RequiredPrediction",
        [_field("track_index", 1, _OPTIONAL, i32), _field("difficulty", 2, _OPTIONAL, i32)],
    )
    _message(
        fp,
        "Scenario",
        [
            _field("scenario_id", 5, _OPTIONAL, string),
            _field("timestamps_seconds", 1, _REPEATED, dbl),
            _field("current_time_index", 10, _OPTIONAL, i32),
            _field("tracks", 2, _REPEATED, msg, "Track"),
            _field("dynamic_map_states", 7, _REPEATED, msg, "DynamicMapState"),
            _field("map_features", 8, _REPEATED, msg, "MapFeature"),
            _field("sdc_track_index", 6, _OPTIONAL, i32),
            _field("objects_of_interest", 4, _REPEATED, i32),
            _field("tracks_to_predict", 11, _REPEATED, msg, "RequiredPrediction"),
        ],
    )

    # ---- "lite" forms, wire-identical: each ObjectState and each MapPoint is left as its serialized bytes
    # (nothing is decoded per state or per point; ``len()`` of the repeated field is still cheap). The
    # adapter reads the values with the vectorised decoders of ``states.py`` and ``wire.py``.
    _message(
        fp,
        "LaneCenterLite",
        [
            _field("speed_limit_mph", 1, _OPTIONAL, dbl),
            _field("type", 2, _OPTIONAL, enum, "LaneCenter.LaneType"),
            _field("interpolating", 3, _OPTIONAL, boolean),
            _field("polyline", 8, _REPEATED, byt),
            _field("entry_lanes", 9, _REPEATED, i64, packed=True),
            _field("exit_lanes", 10, _REPEATED, i64, packed=True),
            _field("left_neighbors", 11, _REPEATED, msg, "LaneNeighbor"),
            _field("right_neighbors", 12, _REPEATED, msg, "LaneNeighbor"),
        ],
    )
    _message(
        fp,
        "MapFeatureLite",
        [_field("id", 1, _OPTIONAL, i64)]
        + [_field(n, k, _OPTIONAL, msg, "LaneCenterLite" if t == "LaneCenter" else t) for n, k, t in kinds],
        oneofs={"feature_data": [n for n, _, _ in kinds]},
    )
    _message(
        fp,
        "TrackLite",
        [
            _field("id", 1, _OPTIONAL, i32),
            _field("object_type", 2, _OPTIONAL, enum, "Track.ObjectType"),
            _field("states", 3, _REPEATED, byt),
        ],
    )
    _message(
        fp,
        "ScenarioLite",
        [
            _field("scenario_id", 5, _OPTIONAL, string),
            _field("timestamps_seconds", 1, _REPEATED, dbl),
            _field("current_time_index", 10, _OPTIONAL, i32),
            _field("tracks", 2, _REPEATED, msg, "TrackLite"),
            _field("dynamic_map_states", 7, _REPEATED, msg, "DynamicMapState"),
            _field("map_features", 8, _REPEATED, msg, "MapFeatureLite"),
            _field("sdc_track_index", 6, _OPTIONAL, i32),
            _field("objects_of_interest", 4, _REPEATED, i32),
            _field("tracks_to_predict", 11, _REPEATED, msg, "RequiredPrediction"),
        ],
    )

    # ---- the same tracks with each ObjectState left as its serialized bytes (wire-identical), for the
    # vectorised state decoder of the adapter.
    _message(fp, "TrackStateBytes", [_field("states", 3, _REPEATED, byt)])
    _message(fp, "ScenarioStateBytes", [_field("tracks", 2, _REPEATED, msg, "TrackStateBytes")])

    # ---- tensorflow.Example (only to recognise the older layout): Example{features=1}
    # Features{map<string, Feature> feature = 1}, written as its wire-identical repeated entry message.
    _message(fp, "BytesList", [_field("value", 1, _REPEATED, byt)])
    _message(fp, "FeatureValue", [_field("bytes_list", 1, _OPTIONAL, msg, "BytesList")])
    _message(
        fp,
        "FeatureEntry",
        [_field("key", 1, _OPTIONAL, string), _field("value", 2, _OPTIONAL, msg, "FeatureValue")],
    )
    _message(fp, "Features", [_field("feature", 1, _REPEATED, msg, "FeatureEntry")])
    _message(fp, "Example", [_field("features", 1, _OPTIONAL, msg, "Features")])
    return fp


_POOL: Final = descriptor_pool.DescriptorPool()
_POOL.Add(_build_file())


def _cls(name: str) -> Any:
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))


Scenario: Final = _cls("Scenario")
"""``waymo.open_dataset.Scenario`` (subset); ``Scenario.FromString(data)`` parses a record."""
ScenarioLite: Final = _cls("ScenarioLite")
"""``Scenario`` with every ``ObjectState`` and lane ``MapPoint`` left as bytes (see ``_build_file``)."""
MapPoint: Final = _cls("MapPoint")
MapFeature: Final = _cls("MapFeature")
LaneCenter: Final = _cls("LaneCenter")
Track: Final = _cls("Track")
ObjectState: Final = _cls("ObjectState")
ScenarioStateBytes: Final = _cls("ScenarioStateBytes")
"""A ``Scenario`` seen as ``tracks[i].states[j]`` = serialized ``ObjectState`` bytes (nothing else decoded)."""
TfExample: Final = _cls("Example")
"""``tensorflow.Example`` (only the feature keys), to recognise the older WOMD layout."""

TRACK_TYPE_NAMES: Final = {0: "TYPE_UNSET", 1: "TYPE_VEHICLE", 2: "TYPE_PEDESTRIAN", 3: "TYPE_CYCLIST", 4: "TYPE_OTHER"}
LANE_TYPE_BIKE: Final = 3

"""The Waymo adapter on the real sample TFRecords (and corrupted copies of them in tmp_path)."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from cgtp_data.datasets.base import AdapterOptions, SceneSource, adapter_class
from cgtp_data.datasets.waymo.adapter import WaymoAdapter, _boxes
from cgtp_data.datasets.waymo.tfrecord import FOOTER_BYTES, HEADER_BYTES, write_record
from cgtp_data.errors import CgtpError, RawDataError, SceneError
from cgtp_data.scene import DatasetName, ObjectType, Scene
from tests.cgtp_data.datasets.waymo.protos import CURRENT, NUM_STEPS, VEHICLE, ScenarioSpec, load, piecewise_path

INTERACTIVE = "womd_scenario_input.tfrecord"
ONE_SCENARIO = "motion_data_one_scenario.tfrecord"
TF_EXAMPLE = "motion_data_one_example.tfrecord"


def _options(raw_dir: Path, split: str = "val", use_map: bool = True) -> AdapterOptions:
    return AdapterOptions(raw_dir=raw_dir, map_dir=None, use_map=use_map, split=split, t_obs=11, t_fut=80)


def _load(raw_dir: Path, name: str, **kw: object) -> Scene:
    adapter = WaymoAdapter(_options(raw_dir, **kw))  # type: ignore[arg-type]
    (source,) = [s for s in adapter.list_sources() if s.relative == name]
    return adapter.load_scene(source)


@pytest.fixture(scope="module")
def waymo_dir(shared_data: Path) -> Path:
    return shared_data / "waymo"


@pytest.fixture(scope="module")
def interactive(waymo_dir: Path) -> Scene:
    return _load(waymo_dir, INTERACTIVE)


@pytest.fixture(scope="module")
def one_scenario(waymo_dir: Path) -> Scene:
    return _load(waymo_dir, ONE_SCENARIO)


@pytest.mark.unit
def test_registry_returns_the_waymo_adapter() -> None:
    assert adapter_class(DatasetName.WAYMO) is WaymoAdapter


@pytest.mark.integration
def test_list_sources_one_per_record_sorted(waymo_dir: Path) -> None:
    sources = WaymoAdapter(_options(waymo_dir)).list_sources()
    assert [s.relative for s in sources] == sorted([INTERACTIVE, ONE_SCENARIO, TF_EXAMPLE])
    assert all(s.record == 0 and s.offset == 0 for s in sources)


@pytest.mark.integration
def test_interactive_scene_pairs_the_vehicle_and_the_pedestrian(interactive: Scene, waymo_dir: Path) -> None:
    scene = interactive
    assert scene.dataset is DatasetName.WAYMO and scene.scene_id == "ee519cf571686d19"
    assert scene.num_steps == 91 and scene.t_obs == 11 and scene.t_fut == 80 and scene.has_future
    assert len(scene.tracks) == 257
    pair = {scene.track_a.track_id, scene.track_b.track_id}
    assert pair == {"625", "2694"}  # the two objects_of_interest
    assert {scene.track_a.object_type, scene.track_b.object_type} == {ObjectType.VEHICLE, ObjectType.PEDESTRIAN}
    assert scene.extra["pair_rule"] == "objects_of_interest"
    assert scene.extra["objects_of_interest"] == "625,2694"
    # The pedestrian (2694) crosses the shared area at future step 37, the car (625) reaches it at step 77:
    # the pedestrian is the influencer A, and the label, stated for the first object of interest (625), is yield.
    assert scene.extra["conflict_steps"] == "77,37"
    assert scene.relation == "yield"
    assert scene.track_a.track_id == "2694" and scene.track_a.object_type is ObjectType.PEDESTRIAN
    # On this validation scene the order comes from the observed window (no conflict there; the pedestrian
    # is further ahead), and it agrees with the future rule of a training scene.
    assert scene.extra["pair_order_window"] == "observed" and scene.extra["relation_window"] == "future"
    assert _load(waymo_dir, INTERACTIVE, split="train").track_a.track_id == "2694"
    # Timestamps: 10 Hz, the current step (proto index 10) is grid index t_obs - 1.
    np.testing.assert_allclose(np.diff(scene.timestamps_s), 0.1, atol=2e-3)


@pytest.mark.integration
def test_interactive_tracks_carry_proto_states(interactive: Scene) -> None:
    for track in (interactive.track_a, interactive.track_b):
        assert track.valid[: interactive.t_obs].all()
        assert track.heading_rad is not None and track.velocity_xy is not None
        assert track.box_length_width_m is not None and min(track.box_length_width_m) > 0
        assert np.isfinite(track.xy).all()
        assert track.dataset_type in {"TYPE_VEHICLE", "TYPE_PEDESTRIAN"}
    ped = interactive.track_a if interactive.track_a.object_type is ObjectType.PEDESTRIAN else interactive.track_b
    car = interactive.track_b if ped is interactive.track_a else interactive.track_a
    assert ped.box_length_width_m is not None and car.box_length_width_m is not None
    assert ped.box_length_width_m[0] < 1.5 < car.box_length_width_m[0]
    # Invalid steps are zeros, never invented.
    for track in interactive.tracks:
        assert (track.xy[~track.valid] == 0).all()


@pytest.mark.integration
def test_scenario_without_objects_of_interest_pairs_first_track_to_predict_with_the_sdc(one_scenario: Scene) -> None:
    scene = one_scenario
    assert scene.scene_id == "637f20cafde22ff8" and scene.relation is None
    assert scene.extra["pair_rule"] == "tracks_to_predict+sdc"
    assert scene.agent_a == 72  # tracks_to_predict[0].track_index
    assert scene.agent_b == 82  # sdc_track_index
    assert scene.track_b.track_id == scene.extra["sdc_track_id"]
    assert scene.agent_a != scene.agent_b


@pytest.mark.integration
def test_lanes_come_from_lane_centers_with_exit_lanes_as_successors(one_scenario: Scene) -> None:
    graph = one_scenario.lane_graph
    assert graph is not None and len(graph) == 198  # 199 LaneCenter features, one has a single point
    with_successors = [lane for lane in graph.lanes() if graph.successors(lane.lane_id)]
    assert len(with_successors) > 100
    # Successor links join the centerlines: each successor starts where its predecessor ends (within a few m),
    # and the successor names the lane as its predecessor (entry_lanes).
    gaps = []
    for lane in with_successors:
        for succ_id in graph.successors(lane.lane_id):
            succ = graph.lane(succ_id)
            gaps.append(float(np.linalg.norm(succ.centerline[0] - lane.centerline[-1])))
            assert lane.lane_id in succ.predecessors
    assert np.median(gaps) < 0.5 and max(gaps) < 5.0
    assert any(lane.left_neighbor is not None for lane in graph.lanes())
    assert any(lane.has_traffic_control for lane in graph.lanes())
    # The agents start near a lane.
    near = graph.lanes_near(one_scenario.track_b.xy[one_scenario.t_obs - 1], 5.0)
    assert near


@pytest.mark.integration
def test_tf_example_layout_is_a_clear_raw_data_error(waymo_dir: Path) -> None:
    with pytest.raises(RawDataError) as err:
        _load(waymo_dir, TF_EXAMPLE)
    message = str(err.value)
    assert TF_EXAMPLE in message and "record 0 at byte offset 0" in message
    assert "tf.Example" in message and "not a Scenario" in message


@pytest.mark.integration
def test_test_split_has_no_future_and_keeps_the_grid(waymo_dir: Path) -> None:
    scene = _load(waymo_dir, INTERACTIVE, split="test")
    assert not scene.has_future and scene.num_steps == 91
    for track in scene.tracks:
        assert not track.valid[scene.t_obs :].any()
    # The relation rule falls back to the observed part.
    assert scene.extra["relation_window"] == "observed"
    assert {scene.track_a.track_id, scene.track_b.track_id} == {"625", "2694"}


@pytest.mark.integration
def test_no_map_option(waymo_dir: Path) -> None:
    assert _load(waymo_dir, ONE_SCENARIO, use_map=False).lane_graph is None


# ------------------------------------------------------------------------ corrupted copies
def _copy(waymo_dir: Path, tmp_path: Path, name: str = INTERACTIVE) -> Path:
    raw = tmp_path / "raw"
    raw.mkdir()
    return Path(shutil.copy(waymo_dir / name, raw / name))


@pytest.mark.integration
def test_flipped_byte_is_a_bad_crc_naming_file_and_offset(waymo_dir: Path, tmp_path: Path) -> None:
    path = _copy(waymo_dir, tmp_path)
    raw = bytearray(path.read_bytes())
    raw[HEADER_BYTES + 5000] ^= 0x01
    path.write_bytes(bytes(raw))
    adapter = WaymoAdapter(_options(path.parent))
    (source,) = adapter.list_sources()
    with pytest.raises(RawDataError) as err:
        adapter.load_scene(source)
    assert str(path) in str(err.value) and "record 0 at byte offset 0" in str(err.value)
    assert "bad CRC of the record data" in str(err.value)


@pytest.mark.integration
def test_truncated_file_lists_the_good_records_and_one_failing_source(waymo_dir: Path, tmp_path: Path) -> None:
    # Two records: the real scenario, then a copy of it cut short.
    raw_dir = tmp_path / "raw"
    raw_dir.mkdir()
    record = (waymo_dir / INTERACTIVE).read_bytes()[HEADER_BYTES:-FOOTER_BYTES]
    path = raw_dir / "two.tfrecord-00000-of-00001"
    with path.open("wb") as fh:
        write_record(fh, record)
        write_record(fh, record)
    second_offset = HEADER_BYTES + len(record) + FOOTER_BYTES
    path.write_bytes(path.read_bytes()[:-1000])
    adapter = WaymoAdapter(_options(raw_dir))
    sources = adapter.list_sources()
    assert [(s.record, s.offset) for s in sources] == [(0, 0), (1, second_offset)]
    assert adapter.load_scene(sources[0]).scene_id == "ee519cf571686d19"
    with pytest.raises(RawDataError) as err:
        adapter.load_scene(sources[1])
    message = str(err.value)
    assert path.name in message and f"record 1 at byte offset {second_offset}" in message and "truncated" in message


@pytest.mark.integration
def test_failures_are_cgtp_errors_a_batch_can_record(waymo_dir: Path, tmp_path: Path) -> None:
    # What the pipeline relies on: every bad source raises a CgtpError (recorded, not a crash) and the
    # good ones still load.
    path = _copy(waymo_dir, tmp_path, TF_EXAMPLE)
    shutil.copy(waymo_dir / ONE_SCENARIO, path.parent / ONE_SCENARIO)
    (path.parent / "broken.tfrecord").write_bytes(b"\x00" * 7)
    adapter = WaymoAdapter(_options(path.parent))
    loaded, failed = [], []
    for source in adapter.list_sources():
        try:
            loaded.append(adapter.load_scene(source).scene_id)
        except CgtpError as exc:
            failed.append((source.key, type(exc).__name__))
    assert loaded == ["637f20cafde22ff8"]
    assert failed == [("broken.tfrecord", "RawDataError"), (TF_EXAMPLE, "RawDataError")]


@pytest.mark.integration
def test_missing_raw_dir(tmp_path: Path) -> None:
    with pytest.raises(RawDataError, match="not found"):
        WaymoAdapter(_options(tmp_path / "absent")).list_sources()


@pytest.mark.integration
def test_record_that_is_not_a_scenario(tmp_path: Path) -> None:
    path = tmp_path / "junk.tfrecord"
    with path.open("wb") as fh:
        write_record(fh, b"\xff\xff\xff\xff")
    adapter = WaymoAdapter(_options(tmp_path))
    with pytest.raises(RawDataError, match="not a waymo.open_dataset.Scenario"):
        adapter.load_scene(SceneSource(path=path, relative=path.name))


@pytest.mark.integration
def test_history_shorter_than_t_obs_is_a_scene_error(waymo_dir: Path) -> None:
    options = AdapterOptions(raw_dir=waymo_dir, map_dir=None, use_map=False, split="val", t_obs=20, t_fut=80)
    adapter = WaymoAdapter(options)
    (source,) = [s for s in adapter.list_sources() if s.relative == ONE_SCENARIO]
    with pytest.raises(SceneError, match="fewer than t_obs=20"):
        adapter.load_scene(source)


@pytest.mark.unit
@pytest.mark.integration
def test_interactive_scene_makes_a_valid_sample(interactive: Scene) -> None:
    sample_module = pytest.importorskip("cgtp_data.features.sample")
    from cgtp_data.config import default_config_path, load_preprocess_config

    cfg = load_preprocess_config(default_config_path("waymo")).features
    sample = sample_module.build_sample(interactive, cfg)
    assert sample.relation == interactive.relation and sample.has_future
    for agent, track in ((sample.agent_a, interactive.track_a), (sample.agent_b, interactive.track_b)):
        assert agent.track_id == track.track_id
        np.testing.assert_allclose(agent.history_xy[-1], [0.0, 0.0], atol=1e-5)
        assert agent.lane_valid.any() and not agent.lane_fallback
        assert agent.goal_valid.any() and agent.goal_target_index >= 0
        assert not agent.box_is_default
        np.testing.assert_allclose(agent.box_length_width, track.box_length_width_m, rtol=1e-6)
        assert agent.future_valid.all()


@pytest.mark.integration
@pytest.mark.parametrize("name", [INTERACTIVE, ONE_SCENARIO])
def test_vectorised_state_decoder_equals_protobuf(waymo_dir: Path, name: str) -> None:
    from cgtp_data.datasets.waymo import proto
    from cgtp_data.datasets.waymo.states import state_array, state_array_protobuf
    from cgtp_data.datasets.waymo.tfrecord import read_record

    data = read_record(waymo_dir / name, 0, 0)
    scenario = proto.Scenario.FromString(data)
    fast = state_array(data, len(scenario.tracks), len(scenario.timestamps_seconds))
    assert fast is not None  # both sample writers use fixed layouts
    np.testing.assert_array_equal(fast, state_array_protobuf(scenario.tracks, len(scenario.timestamps_seconds)))


@pytest.mark.integration
def test_pipeline_records_corrupt_records_in_the_error_table_and_keeps_going(waymo_dir: Path, tmp_path: Path) -> None:
    pipeline = pytest.importorskip("cgtp_data.pipeline")
    import pyarrow.parquet as pq

    from cgtp_data.config import default_config_path, load_preprocess_config

    raw_dir = tmp_path / "raw"
    raw_dir.mkdir()
    for name in (INTERACTIVE, ONE_SCENARIO):
        shutil.copy(waymo_dir / name, raw_dir / name)
    bad = raw_dir / "corrupt.tfrecord"
    data = bytearray((waymo_dir / INTERACTIVE).read_bytes())
    data[HEADER_BYTES + 100] ^= 0x10
    bad.write_bytes(bytes(data))
    cut = raw_dir / "cut.tfrecord"
    cut.write_bytes((waymo_dir / ONE_SCENARIO).read_bytes()[:-10])

    config = load_preprocess_config(default_config_path("waymo"))
    # The default [pairs] types = ["vehicle"] leaves both real pairs out (vehicle-pedestrian and pedestrian-SDC):
    # counted as filtered, not as errors.
    default = pipeline.run_preprocess(pipeline.PreprocessRequest(config=config, raw_dir=raw_dir, out=tmp_path / "v"))
    assert (default.samples, default.errors, default.filtered) == (0, 2, 2)
    config = dataclasses.replace(config, pairs=dataclasses.replace(config.pairs, types=()))
    request = pipeline.PreprocessRequest(config=config, raw_dir=raw_dir, out=tmp_path / "store")
    summary = pipeline.run_preprocess(request)
    assert summary.samples == 2 and summary.errors == 2 and summary.filtered == 0
    rows = sorted(
        (row for path in sorted(summary.errors_dir.glob("*.parquet")) for row in pq.read_table(path).to_pylist()),
        key=lambda row: row["source_file"],
    )
    assert [(r["source_file"], r["error_type"], r["stage"]) for r in rows] == [
        ("corrupt.tfrecord", "RawDataError", "read"),
        ("cut.tfrecord", "RawDataError", "read"),
    ]
    assert "record 0 at byte offset 0: bad CRC of the record data" in rows[0]["reason"]
    assert "record 0 at byte offset 0: truncated" in rows[1]["reason"]


# ------------------------------------------------------------------------ no oracle at evaluation
def _crossing(agent_1_future_speed: float, agent_2_future_speed: float) -> ScenarioSpec:
    """Two cars towards a crossing at the origin: 11 east-bound on y = 0, 22 north-bound on x = 0.

    The observed 11 steps are the same whatever the speeds (both at 10 m/s): at the current step 11 is
    at (-20, 0) and 22 at (0, -15), no conflict in the history, and 22 is further ahead along 11's
    heading (20 m) than 11 along 22's (15 m), so the observed-window rule makes 22 the influencer. The
    future speeds decide who crosses first.
    """
    speeds_1 = [10.0] * (CURRENT + 1) + [agent_1_future_speed] * (NUM_STEPS - CURRENT - 1)
    speeds_2 = [10.0] * (CURRENT + 1) + [agent_2_future_speed] * (NUM_STEPS - CURRENT - 1)
    xy_1 = piecewise_path((-30.0, 0.0), 0.0, speeds_1)
    xy_2 = piecewise_path((0.0, -25.0), math.pi / 2, speeds_2)
    return ScenarioSpec(tracks=[(11, VEHICLE, xy_1), (22, VEHICLE, xy_2)], objects_of_interest=[11, 22],
                        tracks_to_predict=[0, 1])


@pytest.mark.unit
def test_validation_pair_order_does_not_read_the_future() -> None:
    first_11, first_22 = _crossing(20.0, 5.0), _crossing(4.0, 15.0)  # only the futures differ
    # Training labels: the future decides (11 crosses first in one, 22 in the other).
    assert load(first_11, "train").track_a.track_id == "11"
    assert load(first_22, "train").track_a.track_id == "22"
    # Validation: the same A whatever the future: the observed-window rule's influencer, 22.
    val_11, val_22 = load(first_11, "val"), load(first_22, "val")
    assert val_11.track_a.track_id == val_22.track_a.track_id == "22"
    assert val_11.extra["pair_order_window"] == "observed"
    # The relation label still comes from the future (a label, stated for the first object of interest 11).
    assert (val_11.relation, val_22.relation) == ("pass", "yield")
    assert val_11.extra["relation_window"] == "future"
    # The oracle, asked for explicitly, orders validation pairs by the future.
    assert load(first_11, "val", relation_oracle=True).track_a.track_id == "11"
    assert load(first_11, "val", relation_oracle=True).extra["pair_order_window"] == "future"
    # Test split: no future at all; same order as validation.
    assert load(first_11, "test").track_a.track_id == "22" and load(first_11, "test").relation == "none"


@pytest.mark.unit
def test_relation_oracle_is_off_in_every_shipped_config() -> None:
    from cgtp_data.config import default_config_path, load_preprocess_config

    for name in ("waymo", "argoverse", "argoverse2", "synthetic"):
        assert load_preprocess_config(default_config_path(name)).pairs.relation_oracle is False


@pytest.mark.unit
def test_box_is_the_current_steps_else_the_nearest_good_one_earlier_on_a_tie() -> None:
    # Current step 2 of 5. Track 0: good there. Track 1: not valid there; steps 1 and 3 both one away (the earlier
    # wins). Track 2: step 0 not valid, steps 1-3 of zero width: only step 4 is good. Track 3: no positive length.
    length = np.array([[1.0, 2.0, 3.0, 4.0, 5.0], [1.0, 2.0, 3.0, 4.0, 5.0], [1.0, 2.0, 3.0, 4.0, 5.0], [0.0] * 5])
    width = np.array([[0.5] * 5, [0.5, 0.6, 0.7, 0.8, 0.9], [0.5, 0.0, 0.0, 0.0, 0.9], [0.5] * 5])
    valid = np.array(
        [[True] * 5, [True, True, False, True, True], [False, True, True, True, True], [True] * 5], dtype=bool
    )
    assert _boxes(length, width, valid, 2) == [(3.0, 0.5), (2.0, 0.6), (5.0, 0.9), None]

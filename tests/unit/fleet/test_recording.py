"""Recordings: every message on its own schema'd channel plus Foxglove's views, valid against the vendored
Foxglove schemas; read back in order; a killed recorder's file is salvaged and continued; anything else
in its place is one line."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from fleet import foxglove
from fleet.recording import RecordingError, RecordingMeta, RecordingReader, RecordingWriter
from fleet.wire.messages import MapImage, PacketEvent, Plan, PoseGraph, Status, Truth
from tests.unit.fleet.wire.test_codec import samples

META = RecordingMeta(mission="m", mission_id="m-1", fleet_id="f", epoch_wall_s=1000.0, time_scale=10.0,
                     vehicles=("auv1", "auv2"))


def _key(msg: object) -> str:
    return f"fleet/f/x/{type(msg).__name__}"


def _validate(path: Path) -> dict[str, int]:
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with path.open("rb") as f:
        r = make_reader(f, validate_crcs=True)
        validators: dict[int, jsonschema.Draft202012Validator] = {}
        for schema, ch, m in r.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema" and ch.message_encoding == "json"
            v = validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data)))
            v.validate(json.loads(m.data))
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
    return counts


def test_every_message_and_its_foxglove_views_are_valid_and_read_back(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    w = RecordingWriter(path, META, config_text="[mission]\n")
    msgs = samples()
    for m in msgs:
        w.add(_key(m), m, wall_ns=5)
    w.note("agent auv1 joined", t_s=3.0)
    w.close()
    counts = _validate(path)
    for topic in ("/auv1/coverage", "/auv1/pose_graph", "/auv1/trajectory", "/auv1/plan", "/auv1/estimate",
                  "/auv1/truth", "/acoustic/log", "/fleet/log"):
        assert any(t.endswith(topic.split("/", 2)[2]) for t in counts), (topic, sorted(counts))
    r = RecordingReader.open(path)
    assert r.meta == META and r.notes == []
    got = list(r.messages())
    assert sorted(type(m).__name__ for _, _, m in got) == sorted(type(m).__name__ for m in msgs)
    assert [t for t, _, _ in got] == sorted(t for t, _, _ in got)
    for _, key, m in got:
        assert m in msgs and key == _key(m)


def test_the_coverage_grid_is_the_map_image_unflipped(tmp_path: Path) -> None:
    img = np.arange(12, dtype=np.uint8).reshape(3, 4)
    mean = (255 - img).astype(np.uint8)
    msg = MapImage(vehicle="auv1", t_s=1.0, origin_east_m=50.0, origin_north_m=-60.0, cell_m=1.0, image=img,
                   mean_image=mean)
    g = foxglove.grid(msg, 10)
    jsonschema.validate(g, foxglove.schema("Grid"))
    import base64

    cells = np.frombuffer(base64.b64decode(g["data"]), dtype=np.uint8).reshape(3, 4, 2)
    assert np.array_equal(cells[:, :, 0], img) and np.array_equal(cells[:, :, 1], mean)
    assert g["pose"]["position"] == {"x": 50.0, "y": -60.0, "z": 0.0} and g["row_stride"] == 8


def test_views_of_every_telemetry_message_match_foxglove_s_schemas() -> None:
    for m in samples():
        t = 123
        if isinstance(m, PoseGraph):
            jsonschema.validate(foxglove.poses(m, t), foxglove.schema("PosesInFrame"))
            jsonschema.validate(foxglove.pose_graph_scene(m, t), foxglove.schema("SceneUpdate"))
        elif isinstance(m, Plan):
            jsonschema.validate(foxglove.plan_scene(m, t), foxglove.schema("SceneUpdate"))
        elif isinstance(m, Status):
            jsonschema.validate(foxglove.status_pose(m, t), foxglove.schema("PoseInFrame"))
        elif isinstance(m, Truth):
            jsonschema.validate(foxglove.truth_pose(m, t), foxglove.schema("PoseInFrame"))
        elif isinstance(m, PacketEvent):
            jsonschema.validate(foxglove.packet_log(m, t), foxglove.schema("Log"))


def test_a_killed_recorder_s_file_is_read_to_its_last_flush_and_continued(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    w = RecordingWriter(path, META, flush_s=1e9)
    msgs = samples()
    for m in msgs:
        w.add(_key(m), m)
    w.flush()
    w._file.close()  # killed: no footer, no summary
    r = RecordingReader.open(path)
    assert len(r) == len(msgs) and r.notes and "not finished" in r.notes[0]
    w2 = RecordingWriter(path, META)  # started again on its own file: it continues it
    assert w2.continued > len(msgs)  # every message, and its Foxglove views
    w2.add(_key(msgs[0]), msgs[0])
    w2.close()
    assert len(RecordingReader.open(path)) == len(msgs) + 1
    _validate(path)


def test_a_file_of_another_mission_or_not_a_recording_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    RecordingWriter(path, META).close()
    other = RecordingMeta(mission="m", mission_id="m-2", fleet_id="f", epoch_wall_s=1000.0, time_scale=10.0,
                          vehicles=("auv1",))
    with pytest.raises(RecordingError, match="not a recording of this mission"):
        RecordingWriter(path, other)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, not an mcap")
    with pytest.raises(RecordingError, match="not an MCAP recording"):
        RecordingReader.open(junk)
    with pytest.raises(RecordingError, match="not a file"):
        RecordingReader.open(tmp_path / "missing.mcap")


def test_garbage_in_a_message_is_counted_never_fatal(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "g.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("fleet.recording", META.as_metadata())
        sid = w.register_schema("fleet.Status", "jsonschema", b"{}")
        cid = w.register_channel("/fleet/f/vehicle/auv1/telemetry/status", "json", sid)
        w.add_message(cid, log_time=1, data=b"{not json", publish_time=1)
        w.add_message(cid, log_time=2, data=b'{"vehicle": 3}', publish_time=2)
        w.finish()
    r = RecordingReader.open(path)
    assert list(r.messages()) == [] and sum(r.rejected.values()) == 2

"""The flight log's Foxglove channels (companion.foxglove_msgs, companion.log): an MCAP
reader finds the well-known schemas by name and encoding, the transforms decode to the
logged estimate, the scene holds the fence box and the task's path, and every message
parses field by field against the Foxglove SDK's own protobuf descriptors."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from mcap.reader import make_reader

from companion import foxglove_msgs as fm
from companion import frames
from companion.foxglove_live import parse_namespaces
from companion.log.reader import read_flight_log
from companion.log.writer import FlightLogWriter
from companion.planning.references import FigureEight
from companion.service.mission import Task

pytestmark = pytest.mark.unit

FENCE_LO = [-3.0, -2.5, -0.2]
FENCE_HI = [3.0, 2.5, 3.0]
T0 = 1000.0
EST_HZ, MOCAP_HZ = 100, 120


def _q_yaw(yaw: float) -> np.ndarray:
    return frames.matrix_to_quat(frames.R_from_euler_zyx(0.05, -0.02, yaw))


def _p(t: float) -> np.ndarray:
    return np.array([0.3 * math.cos(t - T0), 0.3 * math.sin(t - T0), 1.0 + 0.01 * (t - T0)])


def _write_flight(path: Path) -> tuple[FigureEight, float]:
    """A session (with its fence), a hover, a 4 s figure-eight and idle: estimates at
    100 Hz, mocap at 120 Hz, references at 100 Hz (the service's record payloads)."""
    w = FlightLogWriter(
        path,
        flush_interval_s=0.2,
        metadata={
            "namespace": "quad1",
            "fence_min_enu_m": json.dumps(FENCE_LO),
            "fence_max_enu_m": json.dumps(FENCE_HI),
            "arm_length_m": "0.3",
        },
    )
    w.start()
    w.write("/session", T0, dict(w.metadata))
    w.write(
        "/task", T0 + 0.5, Task("hover", T0 + 0.5, np.array([0.0, 0.0, 1.0])).log_record().as_dict()
    )
    eight = FigureEight(1.2, (0.0, 0.0, 1.2), start_time_s=T0 + 2.0, duration_s=4.0)
    w.write("/task", T0 + 2.0, Task("path", T0 + 2.0, None, 0.0, eight).log_record().as_dict())
    t_end = T0 + 6.0
    for k in range(int(6.0 * EST_HZ)):
        t = T0 + k / EST_HZ
        w.write(
            "/estimate",
            t,
            {
                "p_enu_m": _p(t),
                "v_enu_m_s": np.zeros(3),
                "q_enu_flu": _q_yaw(0.1 * (t - T0)),
                "omega_flu_rad_s": np.zeros(3),
                "a_enu_m_s2": np.zeros(3),
            },
        )
        w.write("/reference", t, {"p_enu_m": eight.position(t), "yaw_enu_rad": 0.25})
    for k in range(int(6.0 * MOCAP_HZ)):
        t = T0 + k / MOCAP_HZ
        w.write("/mocap", t, {"p_enu_m": _p(t), "q_enu_flu": _q_yaw(0.0), "used": True})
    w.write("/task", t_end, Task("idle", t_end).log_record().as_dict())
    w.close()
    return eight, t_end


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FigureEight]:
    path = tmp_path_factory.mktemp("fg") / "flight.mcap"
    eight, _ = _write_flight(path)
    return path, eight


def _messages(path: Path, topic: str) -> list[tuple[int, dict[str, Any]]]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return [
            (m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages(topics=[topic])
        ]


def test_an_mcap_reader_finds_the_well_known_schemas(flight: tuple[Path, FigureEight]) -> None:
    path, _ = flight
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    by_topic = {ch.topic: ch for ch in summary.channels.values()}
    for topic, name in fm.LOG_TOPICS.items():
        ch = by_topic[topic]
        schema = summary.schemas[ch.schema_id]
        assert (schema.name, schema.encoding, ch.message_encoding) == (name, "jsonschema", "json")
        assert json.loads(schema.data)["title"] == name
        assert json.loads(schema.data)["type"] == "object"  # Foxglove needs an object schema
    # the plots' own JSON channels are still there
    assert by_topic["/estimate"].message_encoding == "json"
    assert summary.schemas[by_topic["/estimate"].schema_id].name == "companion.Estimate"
    assert summary.statistics is not None
    counts = summary.statistics.channel_message_counts
    assert counts[by_topic["/estimate"].id] == 6 * EST_HZ


def test_transforms_decode_to_the_estimate_at_30_hz(flight: tuple[Path, FigureEight]) -> None:
    path, _ = flight
    tfs = _messages(path, "/tf")
    # 6 s at 30 Hz from 100 Hz records: one per 1/30 s slot
    assert abs(len(tfs) - 6 * fm.POSE_RATE_HZ) <= 1, len(tfs)
    est = read_flight_log(path).topic("/estimate")
    by_t = {round(m["t_s"], 6): m for m in est}
    offset_ns = None
    for log_time, m in tfs:
        assert m["parent_frame_id"] == "world" and m["child_frame_id"] == "base_link"
        assert m["timestamp"]["sec"] * 10**9 + m["timestamp"]["nsec"] == log_time
        if offset_ns is None:
            offset_ns = log_time - int(T0 * 1e9)
        t = round((log_time - offset_ns) / 1e9, 6)
        rec = by_t[t]
        tr, rot = m["translation"], m["rotation"]
        assert [tr["x"], tr["y"], tr["z"]] == pytest.approx(rec["p_enu_m"], abs=1e-12)
        q_wxyz = [rot["w"], rot["x"], rot["y"], rot["z"]]
        assert q_wxyz == pytest.approx(rec["q_enu_flu"], abs=1e-9)
    gaps = np.diff([lt for lt, _ in tfs]) / 1e9
    assert gaps.min() >= 0.02 and gaps.max() <= 0.041  # 30 Hz on a 100 Hz grid
    assert abs(len(_messages(path, "/pose/mocap")) - 6 * fm.POSE_RATE_HZ) <= 1
    refs = _messages(path, "/pose/reference")
    q = refs[0][1]["pose"]["orientation"]
    assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(0.25)  # level, at the yaw
    assert refs[0][1]["frame_id"] == "world"


def test_the_scene_has_the_fence_box_and_the_tasks_path(
    flight: tuple[Path, FigureEight],
) -> None:
    path, eight = flight
    [(_, fence)] = _messages(path, "/scene/fence")
    [box] = fence["entities"]
    assert box["frame_id"] == "world" and box["id"] == "fence"
    [cube] = box["cubes"]
    c, s = cube["pose"]["position"], cube["size"]
    assert [c["x"], c["y"], c["z"]] == pytest.approx(0.5 * (np.add(FENCE_LO, FENCE_HI)))
    assert [s["x"], s["y"], s["z"]] == pytest.approx(np.subtract(FENCE_HI, FENCE_LO))
    [edges] = box["lines"]
    assert edges["type"] == 2 and len(edges["points"]) == 24  # 12 edges, a LINE_LIST
    paths = _messages(path, "/scene/path")
    assert len(paths) == 3  # hover, path, idle
    hover, eight_msg, idle = (m for _, m in paths)
    assert hover["entities"][0]["spheres"][0]["pose"]["position"]["z"] == 1.0
    [line] = eight_msg["entities"][0]["lines"]
    pts = np.array([[p["x"], p["y"], p["z"]] for p in line["points"]])
    want = eight.positions(eight.start_time_s + np.linspace(0.0, 4.0, fm.PATH_POINTS))
    assert line["type"] == 0 and np.allclose(pts, want, atol=1e-12)
    assert idle["entities"] == [] and idle["deletions"][0]["id"] == "path"
    [(_, veh)] = _messages(path, "/scene/vehicle")
    body = veh["entities"][0]
    assert body["frame_id"] == "base_link" and body["frame_locked"] is True
    tip = body["cylinders"][0]["pose"]["position"]
    assert math.hypot(tip["x"], tip["y"]) == pytest.approx(0.3)  # the arm length


# --- against the SDK's definitions -------------------------------------------------------


def _proto_class(name: str) -> Any:
    import foxglove.messages as sdk

    schema = getattr(sdk, name.split(".")[1]).get_schema()
    assert schema.name == name and schema.encoding == "protobuf"
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _to_proto_json(value: Any, desc: Any) -> Any:
    """Our JSON in protobuf's JSON mapping: times as RFC 3339 / "Ns" strings; every key
    must be a field of ``desc`` (the SDK's message descriptor)."""
    out = {}
    for key, v in value.items():
        f = desc.fields_by_name.get(key)
        assert f is not None, f"{desc.full_name} has no field {key!r}"
        sub = f.message_type
        if sub is not None and sub.full_name == "google.protobuf.Timestamp":
            t = v["sec"] + v["nsec"] / 1e9
            out[key] = np.datetime_as_string(np.datetime64(int(t * 1e9), "ns"), unit="ns") + "Z"
        elif sub is not None and sub.full_name == "google.protobuf.Duration":
            out[key] = f"{v['sec'] + v['nsec'] / 1e9:.9f}s"
        elif sub is not None and isinstance(v, list):
            out[key] = [_to_proto_json(x, sub) for x in v]
        elif sub is not None:
            out[key] = _to_proto_json(v, sub)
        else:
            out[key] = v
    return out


def _schema_fields_match(schema: dict[str, Any], desc: Any) -> None:
    """Every JSON Schema object we declare has the SDK message's fields, no more, no less."""
    props = schema.get("properties")
    if props is None:
        return
    assert set(props) == {f.name for f in desc.fields}, desc.full_name
    for f in desc.fields:
        sub = f.message_type
        if sub is None or sub.full_name.startswith("google.protobuf."):
            continue
        node = props[f.name]
        _schema_fields_match(node["items"] if node.get("type") == "array" else node, sub)


@pytest.mark.parametrize("name", sorted(fm.SCHEMAS))
def test_our_schemas_have_the_sdks_field_names(name: str) -> None:
    cls = _proto_class(name)
    _schema_fields_match(fm.SCHEMAS[name], cls.DESCRIPTOR)
    assert fm.SCHEMAS[name]["title"] == name


def test_every_logged_foxglove_message_parses_as_the_sdks_message(
    flight: tuple[Path, FigureEight],
) -> None:
    path, _ = flight
    n = 0
    for topic, name in fm.LOG_TOPICS.items():
        cls = _proto_class(name)
        for _, m in _messages(path, topic):
            json_format.ParseDict(_to_proto_json(m, cls.DESCRIPTOR), cls())
            n += 1
    assert n > 500
    # and a labelled fleet body (the live server's)
    cls = _proto_class("foxglove.SceneUpdate")
    body = fm.vehicle_entity(1, 0.25, frame_id="quad2/base_link", entity_id="q", label="quad2")
    msg = cls()
    json_format.ParseDict(_to_proto_json(fm.scene_update([body]), cls.DESCRIPTOR), msg)
    assert msg.entities[0].texts[0].text == "quad2"
    assert msg.entities[0].frame_id == "quad2/base_link"


# --- bad records ----------------------------------------------------------------------------


def test_bad_records_are_skipped_and_the_log_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    w = FlightLogWriter(path, flush_interval_s=0.2, metadata={"fence_min_enu_m": "[1, 2]"})
    w.start()
    w.write("/session", 1.0, dict(w.metadata))  # a fence that is not 3 numbers: no box
    w.write("/task", 1.0, {"kind": "path", "name": "figure8", "speed_m_s": "fast"})
    nan = np.full(3, math.nan)
    w.write("/estimate", 1.0, {"p_enu_m": nan, "q_enu_flu": np.array([1.0, 0, 0, 0])})
    w.write("/estimate", 1.1, {"p_enu_m": np.ones(3), "q_enu_flu": np.zeros(4)})  # no direction
    w.write("/estimate", 1.2, {"p_enu_m": np.ones(3), "q_enu_flu": np.array([2.0, 0, 0, 0])})
    w.write("/mocap", 1.3, {"p_enu_m": None, "q_enu_flu": None})
    w.close()
    data = read_flight_log(path)
    assert not data.truncated and len(data.topic("/estimate")) == 3
    [tf] = data.topic("/tf")  # the one finite pose; its quaternion normalised
    assert tf["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    assert data.topic("/scene/fence") == [] and data.topic("/pose/mocap") == []
    assert data.topic("/scene/path")[0]["deletions"][0]["id"] == "path"  # unparsable: none


def test_a_derivation_bug_never_stops_the_log() -> None:
    d = fm.LogDeriver()
    assert d.derive("/estimate", 1.0, {"p_enu_m": object()}, 0) == []  # type: ignore[dict-item]
    assert d.derive("/task", 1.0, None, 0) == []  # type: ignore[arg-type]
    assert d.errors == 1
    ok = d.derive("/estimate", 2.0, {"p_enu_m": np.zeros(3), "q_enu_flu": [1, 0, 0, 0]}, 5)
    assert [t for t, _ in ok] == ["/tf", "/pose/estimate"]


def test_live_namespaces_are_checked_where_they_enter() -> None:
    assert parse_namespaces("quad1, quad2") == ["quad1", "quad2"]
    assert parse_namespaces(["quad1,quad2", "quad1", "lab/quad3"]) == [
        "quad1",
        "quad2",
        "lab/quad3",
    ]
    assert parse_namespaces(None) == ["*"] and parse_namespaces("*") == ["*"]
    for bad in ("quad*", "quad1,**", "a b", "/quad1"):
        with pytest.raises(ValueError, match="not a vehicle namespace"):
            parse_namespaces(bad)


def test_the_scene_renders_from_the_logs_foxglove_channels_alone(
    flight: tuple[Path, FigureEight], tmp_path: Path
) -> None:
    from companion.foxglove_render import main, render

    path, _ = flight
    drawn = render(path, tmp_path / "scene.png", bodies=4)
    assert drawn == {
        "transforms": 180, "fence_edges": 12, "paths": 1, "bodies": 4,
    }  # fmt: skip
    assert (tmp_path / "scene.png").stat().st_size > 10_000
    old = tmp_path / "old.mcap"  # a log written before the Foxglove channels: refused
    w = FlightLogWriter(old, flush_interval_s=0.2)
    w.start()
    w.write("/timing", 1.0, {"lateness_s": 0.0, "compute_s": 0.0, "missed": 0})
    w.close()
    assert main([str(old), "--out", str(tmp_path / "x.png")]) == 1
    assert not (tmp_path / "x.png").exists()


def test_companion_foxglove_refuses_a_bad_namespace_with_exit_64(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from companion.cli import EXIT_USAGE, main

    assert main(["foxglove", "--ns", "quad1,quad*"]) == EXIT_USAGE
    assert "'quad*' is not a vehicle namespace" in capsys.readouterr().err
    assert main(["foxglove", "--ns", "quad1", "--port", "70000"]) == EXIT_USAGE


def test_every_rotated_file_shows_the_fence_path_and_vehicle_on_its_own(tmp_path: Path) -> None:
    from companion.log.writer import MIN_FILE_BYTES, LogLimits

    meta = {"fence_min_enu_m": json.dumps(FENCE_LO), "fence_max_enu_m": json.dumps(FENCE_HI)}
    w = FlightLogWriter(
        tmp_path / "r.mcap",
        flush_interval_s=0.05,
        metadata=meta,
        limits=LogLimits(max_file_bytes=MIN_FILE_BYTES, max_total_bytes=0),
    )
    w.start()
    w.write("/session", T0, dict(meta))
    w.write("/task", T0, Task("goto", T0, np.array([1.0, 0.0, 1.0])).log_record().as_dict())
    rng = np.random.default_rng(3)
    k = 0
    # random data compresses badly: a few thousand records fill a file; each batch is
    # written (and synced) before the next, so the rotation sees the file grow
    more = 5  # batches after the rotation: the new file has poses of its own
    while (len(w.files) < 2 or (more := more - 1) > 0) and k < 60_000:
        for _ in range(200):
            t = T0 + 1e-3 * k
            k += 1
            p = rng.normal(size=3)
            w.write("/estimate", t, {"p_enu_m": p, "q_enu_flu": np.array([1.0, 0, 0, 0])})
            w.write("/timing", t, {"lateness_s": rng.normal(), "compute_s": 0.0, "missed": 0})
        queued = w.stats.queued
        t_wait = time.monotonic() + 10.0
        while w.stats.written < queued - 2 and time.monotonic() < t_wait:
            time.sleep(0.01)
    w.close()
    assert len(w.files) >= 2, w.files
    for f in w.files:
        data = read_flight_log(f)
        assert not data.truncated, (f, data.error)
        [box] = data.topic("/scene/fence")[-1]["entities"]
        assert box["cubes"][0]["size"] == {"x": 6.0, "y": 5.0, "z": 3.2}
        goto = data.topic("/scene/path")[-1]["entities"][0]
        assert goto["spheres"][0]["pose"]["position"] == {"x": 1.0, "y": 0.0, "z": 1.0}
        assert data.topic("/scene/vehicle") and len(data.topic("/tf")) > 10

"""The Foxglove MCAP exporter: read back with the official ``mcap`` reader, every message validated
against the JSON Schema stored in the file, and the geometry of the map → base_link transform."""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from topotraj.toolkit.export.foxglove import (
    ExportFrame,
    FoxgloveExport,
    ego_to_base_link,
    frame_transform,
    model_topic,
)
from topotraj.toolkit.version import TOOL_VERSION

ORIGIN = np.array([690_000.0, 5_334_000.0])
T0 = 1_317_000_000_123_456_789
MODELS = {"Lite-v2": 3, "const vel": 1}


def make_frames(n: int = 5, seed: int = 3) -> list[ExportFrame]:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        route = np.full((30, 2), np.nan)
        route[:24] = np.stack([np.zeros(24), np.linspace(-10.0, 40.0, 24)], -1)  # straight ahead, NaN padded
        predictions = {}
        for name, k in MODELS.items():
            modes = np.cumsum(rng.uniform(0.5, 2.0, size=(k, 10, 2)), axis=1) * [0.2, 1.0]
            probs = rng.dirichlet(np.ones(k))
            predictions[name] = (modes.astype(np.float32), probs.astype(np.float32))
        past = np.full((6, 2), np.nan)
        past[: min(i, 6)] = np.stack([np.zeros(6), -2.0 * np.arange(1, 7)], -1)[: min(i, 6)]
        frames.append(
            ExportFrame(
                t_ns=T0 + i * 100_000_000,
                pose=np.array([ORIGIN[0] + 3.0 * i, ORIGIN[1] + 1.0 * i, 0.1 * i]),
                route=route,
                predictions=predictions,
                bev=rng.integers(0, 256, size=(3, 64, 48), dtype=np.uint8),
                future=np.stack([0.1 * np.arange(1, 11), 2.0 * np.arange(1, 11)], -1),
                past=past,
                points=rng.uniform([-40, -40, -2, 0], [40, 40, 2, 1], size=(200 + i, 4)).astype(np.float32)
                if i % 2 == 0
                else None,
                label=f"sample {i}",
            )
        )
    return frames


def read_back(path: Path) -> tuple[list[tuple], object]:
    """[(schema, channel, message, decoded dict)] in file order, and the summary. JSON messages are validated
    against the JSON Schema the file carries; protobuf ones decoded through the descriptors the file carries
    (mcap-protobuf-support) and given as protobuf's JSON mapping (bytes as base64, field names as in the schema)."""
    from google.protobuf.json_format import MessageToDict
    from mcap_protobuf.decoder import DecoderFactory

    out = []
    validators = {}
    protobuf = DecoderFactory()
    decoders: dict = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.encoding == "protobuf":
                if schema.id not in decoders:
                    decoders[schema.id] = protobuf.decoder_for(channel.message_encoding, schema)
                proto = decoders[schema.id](message.data)
                out.append((schema, channel, message, MessageToDict(proto, preserving_proto_field_name=True)))
                continue
            if schema.id not in validators:
                doc = json.loads(schema.data)
                cls = jsonschema.validators.validator_for(doc)
                cls.check_schema(doc)
                validators[schema.id] = cls(doc)
            decoded = json.loads(message.data)
            validators[schema.id].validate(decoded)
            out.append((schema, channel, message, decoded))
    return out, summary


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple[Path, list[ExportFrame], dict[str, int]]:
    path = tmp_path_factory.mktemp("fx") / "out" / "drive.mcap"
    frames = make_frames()
    with FoxgloveExport(path, origin=ORIGIN, metadata={"recording": "synthetic", "utm_crs": "EPSG:32632"}, encoding="json") as ex:
        for fr in frames:
            ex.write(fr)
    counts = ex.close()  # idempotent: the second close reports the same counts
    return path, frames, counts


def test_file_reads_back_and_every_message_validates(exported):
    path, frames, counts = exported
    messages, summary = read_back(path)
    n = len(frames)
    with_points = sum(f.points is not None for f in frames)
    expected = {"/tf": n, "/topotraj/bev": n, "/topotraj/route": n, "/topotraj/ground_truth": n}
    expected["/topotraj/lidar"] = with_points
    expected.update({model_topic(m): n for m in MODELS})
    assert counts == expected
    assert set(model_topic(m) for m in MODELS) == {"/topotraj/prediction/lite_v2", "/topotraj/prediction/const_vel"}

    per_topic: dict[str, list] = {}
    for schema, channel, message, decoded in messages:
        assert schema.encoding == "jsonschema"
        assert channel.message_encoding == "json"
        assert schema.name == json.loads(schema.data)["title"]
        per_topic.setdefault(channel.topic, []).append((message, decoded))
    assert {t: len(v) for t, v in per_topic.items()} == expected
    assert {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()} == {
        "/tf": "foxglove.FrameTransform",
        "/topotraj/bev": "foxglove.CompressedImage",
        "/topotraj/route": "foxglove.SceneUpdate",
        "/topotraj/ground_truth": "foxglove.SceneUpdate",
        "/topotraj/prediction/lite_v2": "foxglove.SceneUpdate",
        "/topotraj/prediction/const_vel": "foxglove.SceneUpdate",
        "/topotraj/lidar": "foxglove.PointCloud",
    }
    assert summary.statistics.message_count == sum(expected.values())

    # log time = publish time = the frame's time, in order, and each message's own timestamp agrees
    for topic, items in per_topic.items():
        times = [f.t_ns for f in frames if topic != "/topotraj/lidar" or f.points is not None]
        assert [m.log_time for m, _ in items] == times
        assert [m.publish_time for m, _ in items] == times
        for (_, d), t in zip(items, times):
            ts = d["timestamp"] if "timestamp" in d else d["entities"][0]["timestamp"]
            assert ts["sec"] * 1_000_000_000 + ts["nsec"] == t

    # BEV: a PNG of the project's picture (B = density, G = height, R = intensity)
    for (_, d), fr in zip(per_topic["/topotraj/bev"], frames):
        assert d["format"] == "png" and d["frame_id"] == "base_link"
        img = cv2.imdecode(np.frombuffer(base64.b64decode(d["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == (64, 48, 3)
        np.testing.assert_array_equal(img, np.stack([fr.bev[2], fr.bev[1], fr.bev[0]], -1))

    # LiDAR: N·16 bytes of float32 x, y, z, intensity in base_link
    for (_, d), fr in zip(per_topic["/topotraj/lidar"], [f for f in frames if f.points is not None]):
        raw = base64.b64decode(d["data"])
        assert d["point_stride"] == 16 and len(raw) == len(fr.points) * 16
        assert [(f["name"], f["offset"], f["type"]) for f in d["fields"]] == [
            ("x", 0, 7),
            ("y", 4, 7),
            ("z", 8, 7),
            ("intensity", 12, 7),
        ]
        got = np.frombuffer(raw, "<f4").reshape(-1, 4)
        want = np.column_stack([fr.points[:, 1], -fr.points[:, 0], fr.points[:, 2], fr.points[:, 3]])
        np.testing.assert_array_equal(got, want)

    # route: one blue 0.3 m line strip without the NaN padding, same entity id every frame, the label as text
    for (_, d), fr in zip(per_topic["/topotraj/route"], frames):
        (entity,) = d["entities"]
        assert entity["id"] == "route" and entity["frame_id"] == "base_link"
        (line,) = entity["lines"]
        assert line["type"] == 0 and line["thickness"] == 0.3 and line["scale_invariant"] is False
        assert line["color"]["b"] > 0.9 > line["color"]["r"]
        pts = np.array([[p["x"], p["y"], p["z"]] for p in line["points"]])
        valid = fr.route[~np.isnan(fr.route).any(1)]
        np.testing.assert_allclose(pts[:, :2], ego_to_base_link(valid))
        assert (pts[:, 2] == 0.05).all()
        assert [t["text"] for t in entity["texts"]] == [fr.label]

    # ground truth: red future, grey past (NaN rows dropped)
    for (_, d), fr in zip(per_topic["/topotraj/ground_truth"], frames):
        future, past = d["entities"][0]["lines"]
        assert future["color"]["r"] > 0.8 > future["color"]["g"]
        np.testing.assert_allclose([[p["x"], p["y"]] for p in future["points"]], ego_to_base_link(fr.future))
        assert len(past["points"]) == int((~np.isnan(fr.past).any(1)).sum())

    # the metadata record: origin, tool version, and the caller's own keys
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().library == f"topotraj {TOOL_VERSION}"
        assert reader.get_header().profile == ""
        (record,) = list(reader.iter_metadata())
    assert record.name == "topotraj"
    assert float(record.metadata["origin_utm_x_m"]) == ORIGIN[0]
    assert float(record.metadata["origin_utm_y_m"]) == ORIGIN[1]
    assert record.metadata["recording"] == "synthetic" and record.metadata["utm_crs"] == "EPSG:32632"

    # /tf: the pose minus the origin
    for (_, d), fr in zip(per_topic["/tf"], frames):
        assert d["parent_frame_id"] == "map" and d["child_frame_id"] == "base_link"
        assert d["translation"]["x"] == pytest.approx(fr.pose[0] - ORIGIN[0])
        assert d["translation"]["y"] == pytest.approx(fr.pose[1] - ORIGIN[1])


def test_modes_and_probabilities_round_trip(exported):
    path, frames, _ = exported
    messages, _ = read_back(path)
    for model, k in MODELS.items():
        topic = model_topic(model)
        updates = [d for _, ch, _, d in messages if ch.topic == topic]
        for d, fr in zip(updates, frames):
            modes, probs = fr.predictions[model]
            (entity,) = d["entities"]
            assert entity["id"] == "prediction"
            assert {kv["key"]: kv["value"] for kv in entity["metadata"]} == {"model": model, "label": fr.label, "modes": str(k)}
            assert len(entity["lines"]) == len(entity["texts"]) == k
            assert [t["text"] for t in entity["texts"]] == [f"{p:.2f}" for p in probs]
            for line, text, mode, p in zip(entity["lines"], entity["texts"], modes, probs):
                assert line["thickness"] == pytest.approx(0.1 + 0.4 * p, abs=1e-6)
                assert line["color"]["a"] == pytest.approx(0.3 + 0.7 * p, abs=1e-6)
                assert line["color"]["g"] > max(line["color"]["r"], line["color"]["b"])  # green
                end = ego_to_base_link(mode[-1])
                assert (text["pose"]["position"]["x"], text["pose"]["position"]["y"]) == pytest.approx(tuple(end))
                assert text["billboard"] is True
            thick = [line["thickness"] for line in entity["lines"]]
            assert np.argsort(thick).tolist() == np.argsort(probs).tolist()


def _to_map(tf: dict, bl_xy: np.ndarray) -> np.ndarray:
    q, t = tf["rotation"], tf["translation"]
    yaw = 2 * math.atan2(q["z"], q["w"])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([t["x"] + c * bl_xy[0] - s * bl_xy[1], t["y"] + s * bl_xy[0] + c * bl_xy[1]])


@pytest.mark.parametrize(("yaw", "direction"), [(0.0, (1.0, 0.0)), (math.pi / 2, (0.0, 1.0)), (math.pi, (-1.0, 0.0))])
def test_frame_transform_points_ahead_along_the_heading(yaw, direction):
    origin = np.array([500_000.0, 4_000_000.0])
    pose = np.array([500_012.0, 4_000_034.0, yaw])
    tf = frame_transform(pose, origin, 1_500_000_000_250_000_000)
    q = tf["rotation"]
    assert math.isclose(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2, 1.0)
    assert tf["timestamp"] == {"sec": 1_500_000_000, "nsec": 250_000_000}
    ahead = _to_map(tf, ego_to_base_link(np.array([0.0, 10.0])))  # 10 m ahead in the ego frame
    np.testing.assert_allclose(ahead, [12.0 + 10 * direction[0], 34.0 + 10 * direction[1]], atol=1e-9)
    right = _to_map(tf, ego_to_base_link(np.array([5.0, 0.0])))  # 5 m to the right: heading turned clockwise
    np.testing.assert_allclose(right, [12.0 + 5 * direction[1], 34.0 - 5 * direction[0]], atol=1e-9)


def test_ego_to_base_link_is_rep103():
    np.testing.assert_array_equal(ego_to_base_link(np.array([[1.0, 2.0], [-3.0, 0.5]])), [[2.0, -1.0], [0.5, 3.0]])


def test_a_failure_inside_the_with_leaves_nothing(tmp_path):
    path = tmp_path / "broken.mcap"
    frames = make_frames(2)
    with pytest.raises(RuntimeError, match="boom"):
        with FoxgloveExport(path) as ex:
            ex.write(frames[0])
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    bad = make_frames(1)[0]
    bad.predictions = {"lite": (np.zeros((3, 10, 2)), np.ones(2))}  # K disagrees
    with pytest.raises(ValueError, match="modes must be"):
        with FoxgloveExport(path) as ex:
            ex.write(bad)
    assert list(tmp_path.iterdir()) == []


def test_default_origin_and_a_missing_scene_is_deleted(tmp_path):
    path = tmp_path / "k.mcap"
    frames = make_frames(3)
    frames[1].future = frames[1].past = None
    del frames[1].predictions["const vel"]
    with FoxgloveExport(path, image="jpeg", encoding="json") as ex:
        for fr in frames:
            ex.write(fr)
    messages, _ = read_back(path)
    first_tf = next(d for _, ch, _, d in messages if ch.topic == "/tf")
    assert (first_tf["translation"]["x"], first_tf["translation"]["y"]) == (0.0, 0.0)
    for topic in ("/topotraj/ground_truth", model_topic("const vel")):
        updates = [d for _, ch, _, d in messages if ch.topic == topic]
        assert [len(d["entities"]) for d in updates] == [1, 0, 1]
        assert updates[1]["deletions"][0]["type"] == 1  # ALL: the old frame's lines do not linger
    bev = next(d for _, ch, _, d in messages if ch.topic == "/topotraj/bev")
    assert bev["format"] == "jpeg"
    img = cv2.imdecode(np.frombuffer(base64.b64decode(bev["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (64, 48, 3)

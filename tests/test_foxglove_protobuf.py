"""The Foxglove export in protobuf (Foxglove's official schemas): read back with the official ``mcap`` reader,
every message decoded by ``mcap-protobuf-support`` from the schemas stored in the file alone, the same content
as the JSON encoding, images and clouds as bytes, and the vehicle and route on a map (LocationFix, GeoJSON)."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from test_foxglove_export import MODELS, ORIGIN, make_frames

from topotraj.toolkit.export.foxglove import FoxgloveExport, model_topic
from topotraj.toolkit.geo import ego_to_world, utm_to_wgs84

CRS = "EPSG:32632"


def decoded(path):
    """{topic: [(schema, channel, decoded protobuf message)]}: every message decoded, none skipped."""
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        n = reader.get_summary().statistics.message_count
        for schema, channel, message, proto in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((schema, channel, message, proto))
    assert sum(len(v) for v in out.values()) == n
    return out


def json_messages(path):
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    d = tmp_path_factory.mktemp("pb")
    frames = make_frames()
    paths = {}
    for enc in ("protobuf", "json"):
        paths[enc] = d / f"{enc}.mcap"
        with FoxgloveExport(paths[enc], origin=ORIGIN, encoding=enc, crs=CRS) as ex:
            for fr in frames:
                ex.write(fr)
    return frames, paths


def test_every_message_decodes_through_the_stored_schemas(both):
    frames, paths = both
    msgs = decoded(paths["protobuf"])
    n = len(frames)
    base = {"/tf": n, "/topotraj/bev": n, "/topotraj/route": n, "/topotraj/ground_truth": n}
    base["/topotraj/lidar"] = sum(f.points is not None for f in frames)
    base.update({model_topic(m): n for m in MODELS})
    geo = {"/topotraj/fix": n, "/topotraj/route_geojson": n}
    geo.update({"/topotraj/prediction_geojson/" + model_topic(m).rsplit("/", 1)[1]: n for m in MODELS})
    assert {t: len(v) for t, v in msgs.items()} == {**base, **geo}
    for items in msgs.values():
        for schema, channel, message, proto in items:
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            assert schema.name == type(proto).DESCRIPTOR.full_name and schema.name.startswith("foxglove.")
            if "timestamp" in type(proto).DESCRIPTOR.fields_by_name:  # SceneUpdate and GeoJSON have none of their own
                assert proto.timestamp.seconds * 10**9 + proto.timestamp.nanos == message.log_time
    # the JSON file has the same topics, less the map ones (their JSON Schemas are not vendored)
    assert {t: len(v) for t, v in json_messages(paths["json"]).items()} == base


def test_same_content_as_json_with_bytes_not_base64(both):
    frames, paths = both
    pb, js = decoded(paths["protobuf"]), json_messages(paths["json"])
    for (_, _, _, p), j, fr in zip(pb["/topotraj/bev"], js["/topotraj/bev"], frames):
        assert p.format == j["format"] == "png" and p.data == base64.b64decode(j["data"])
        img = cv2.imdecode(np.frombuffer(p.data, np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(img, np.stack([fr.bev[2], fr.bev[1], fr.bev[0]], -1))
    for (_, _, _, p), j in zip(pb["/topotraj/lidar"], js["/topotraj/lidar"]):
        assert p.data == base64.b64decode(j["data"]) and p.point_stride == 16
        assert [(f.name, f.offset, f.type) for f in p.fields] == [(f["name"], f["offset"], f["type"]) for f in j["fields"]]
    for (_, _, _, p), j in zip(pb["/tf"], js["/tf"]):
        assert (p.translation.x, p.translation.y, p.rotation.z, p.rotation.w) == (
            j["translation"]["x"],
            j["translation"]["y"],
            j["rotation"]["z"],
            j["rotation"]["w"],
        )
        assert p.parent_frame_id == "map" and p.child_frame_id == "base_link"
    topic = model_topic("Lite-v2")
    for (_, _, _, p), j in zip(pb[topic], js[topic]):
        pl = [[(q.x, q.y, q.z) for q in line.points] for e in p.entities for line in e.lines]
        jl = [[(q["x"], q["y"], q["z"]) for q in line["points"]] for e in j["entities"] for line in e["lines"]]
        assert pl == jl and len(pl) == MODELS["Lite-v2"]
        assert [t.text for e in p.entities for t in e.texts] == [t["text"] for e in j["entities"] for t in e["texts"]]
    assert paths["protobuf"].stat().st_size < paths["json"].stat().st_size


def test_vehicle_route_and_predictions_on_the_map(both):
    frames, paths = both
    pb = decoded(paths["protobuf"])
    for (_, _, _, fix), fr in zip(pb["/topotraj/fix"], frames):
        lat, lon = utm_to_wgs84(fr.pose[None, :2], CRS)[0]
        assert fix.latitude == pytest.approx(lat, abs=1e-12) and fix.longitude == pytest.approx(lon, abs=1e-12)
    for (_, _, _, g), fr in zip(pb["/topotraj/route_geojson"], frames):
        doc = json.loads(g.geojson)
        (feat,) = doc["features"]
        lonlat = np.array(feat["geometry"]["coordinates"])
        route = fr.route[np.isfinite(fr.route).all(axis=1)]
        want = utm_to_wgs84(ego_to_world(route, fr.pose), CRS)[:, ::-1]
        np.testing.assert_allclose(lonlat, want, atol=1e-8)
    topic = "/topotraj/prediction_geojson/" + model_topic("Lite-v2").rsplit("/", 1)[1]
    for (_, _, _, g), fr in zip(pb[topic], frames):
        feats = json.loads(g.geojson)["features"]
        assert len(feats) == MODELS["Lite-v2"] and all(f["geometry"]["type"] == "LineString" for f in feats)
        modes, _ = fr.predictions["Lite-v2"]
        want = utm_to_wgs84(ego_to_world(modes[0].astype(np.float64), fr.pose), CRS)[-1, ::-1]
        np.testing.assert_allclose(feats[0]["geometry"]["coordinates"][-1], want, atol=1e-8)


def test_the_layout_opens_the_panels_on_the_exported_topics():
    from pathlib import Path

    from topotraj.toolkit.export import foxglove as fx

    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "topotraj-layout.json").read_text())
    panels = layout["configById"]
    assert {k.split("!")[0] for k in panels} == {"3D", "Image", "map"}
    assert panels["Image!topotraj"]["imageMode"]["imageTopic"] == fx.TOPIC_BEV
    assert panels["map!topotraj"]["followTopic"] == fx.TOPIC_FIX
    written = {fx.TOPIC_LIDAR, fx.TOPIC_ROUTE, fx.TOPIC_GROUND_TRUTH, model_topic("const-vel"), model_topic("route")}
    assert set(panels["3D!topotraj"]["topics"]) == written
    tree = layout["layout"]
    assert {tree["first"], tree["second"]["first"], tree["second"]["second"]} == set(panels)

"""``topotraj track``: the drive's path and keyframes as GPX 1.1, GeoJSON, KML 2.2 and CSV, read back by
independent parsers (xml.etree, json, csv) and by build-map's own importers."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from datetime import datetime, timezone

import numpy as np
import pytest
from conftest import make_lidar_drive
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.driven import load_driven
from topotraj.toolkit.maps import build_map
from topotraj.toolkit.synth.plain_drive import write_plain_drive

runner = CliRunner()
GPX = "{http://www.topografix.com/GPX/1/1}"
KML = "{http://www.opengis.net/kml/2.2}"


def run(*args) -> str:
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r.output


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    folder, _ = write_plain_drive(tmp_path_factory.mktemp("drive"), seed=3, length_m=300.0)
    return folder


def _read_back(path, fmt):
    """(path latlon (N, 2), keyframe latlon (K, 2), times or None) parsed without topotraj."""
    if fmt == "gpx":
        root = ET.parse(path).getroot()
        assert root.tag == GPX + "gpx" and root.get("version") == "1.1"
        children = [c.tag for c in root]
        assert children.index(GPX + "wpt") < children.index(GPX + "trk")  # GPX 1.1's sequence: wpt before trk
        pts = root.findall(f"{GPX}trk/{GPX}trkseg/{GPX}trkpt")
        kf = root.findall(f"{GPX}wpt")
        times = [p.findtext(f"{GPX}time") for p in pts]
        ll = lambda els: np.array([(float(e.get("lat")), float(e.get("lon"))) for e in els])
        return ll(pts), ll(kf), times
    if fmt == "geojson":
        doc = json.loads(path.read_text())
        line, kf = doc["features"]
        assert doc["type"] == "FeatureCollection" and line["geometry"]["type"] == "LineString"
        assert kf["geometry"]["type"] == "MultiPoint"
        lonlat = np.array(line["geometry"]["coordinates"])
        w, s, e, n = doc["bbox"]
        assert w == pytest.approx(lonlat[:, 0].min()) and n == pytest.approx(lonlat[:, 1].max())
        return lonlat[:, ::-1], np.array(kf["geometry"]["coordinates"])[:, ::-1], None
    if fmt == "kml":
        root = ET.parse(path).getroot()
        assert root.tag == KML + "kml"
        text = root.find(f".//{KML}LineString/{KML}coordinates").text
        line = np.array([[float(v) for v in t.split(",")] for t in text.split()])
        kf = np.array([[float(v) for v in p.text.split(",")] for p in root.findall(f".//{KML}Point/{KML}coordinates")])
        return line[:, 1::-1], kf[:, 1::-1], None
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0]) == ["t_s", "lat", "lon", "alt_m", "keyframe"]
    ll = np.array([(float(r["lat"]), float(r["lon"])) for r in rows])
    return ll, ll[[r["keyframe"] == "1" for r in rows]], [r["t_s"] for r in rows]


@pytest.mark.parametrize("fmt", ["gpx", "geojson", "kml", "csv"])
def test_track_of_a_recording_reads_back(drive, tmp_path, fmt):
    out = tmp_path / f"track.{fmt}"
    text = " ".join(run("track", drive, "-o", out).split())
    d = load_driven(drive)
    assert f"{len(d)} poses" in text and f"{len(d.keyframes)} keyframes" in text and "EPSG:32632" in text
    path, kf, times = _read_back(out, fmt)
    np.testing.assert_allclose(path, d.latlon, atol=2e-9)
    np.testing.assert_allclose(kf, d.latlon[d.keyframes], atol=2e-9)
    assert 50 < len(d.keyframes) < len(d)
    if fmt == "gpx":
        t0 = datetime.strptime(times[0], "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=timezone.utc)
        assert int(t0.timestamp() * 1e3) == int(d.t_ns[0] // 1_000_000)
    if fmt == "csv":
        np.testing.assert_allclose([float(t) for t in times], d.t_ns / 1e9, atol=1e-6)
    # build-map's importers take the path (not the keyframes) as the route, to within a millimetre
    m = build_map([out], spacing_m=1000.0)
    keep = np.concatenate([[True], np.hypot(*np.diff(d.xy, axis=0).T) >= 1e-3])  # build-map drops repeated points
    np.testing.assert_allclose(m.xy, d.xy[keep], atol=1e-3)


def test_track_of_a_store_uses_its_keyframes(tmp_path):
    folder, clicks = make_lidar_drive(tmp_path, length_m=150.0, points=500)
    run("build-map", clicks, "-o", tmp_path / "m.geojson")
    run("ingest", folder, "--map", tmp_path / "m.geojson", "-o", tmp_path / "s")
    store = next((tmp_path / "s").glob("*.zarr"))
    run("track", store, "-o", tmp_path / "t.geojson")
    path, kf, _ = _read_back(tmp_path / "t.geojson", "geojson")
    import zarr

    g = zarr.open_group(str(store), mode="r")
    np.testing.assert_allclose(path, g["track/latlon"][...], atol=2e-9)
    np.testing.assert_allclose(kf, g["track/latlon"][...][g["keyframes/track_index"][...]], atol=2e-9)


def test_unknown_format_and_missing_input_are_one_line(drive, tmp_path):
    r = runner.invoke(app, ["track", str(drive), "-o", str(tmp_path / "t.shp")])
    assert r.exit_code == 1 and "t.shp: unknown track format '.shp'" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["track", str(tmp_path / "nope"), "-o", str(tmp_path / "t.gpx")])
    assert r.exit_code == 1 and "does not exist" in r.output
    assert not list(tmp_path.glob("t.*"))

"""``build-map --osm EXTRACT --along DRIVE``: HMM map matching (Newson & Krumm 2009) of a generated drive along
known ways of a generated OSM extract, written as real OSM XML; the quality report and the refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.driven import DrivenPath
from topotraj.toolkit.errors import MapError
from topotraj.toolkit.geo import utm_to_wgs84
from topotraj.toolkit.maps import read_map
from topotraj.toolkit.maps.matching import build_map_along, distance_to_polyline
from topotraj.toolkit.synth.kitti_writer import write_kitti_drive
from topotraj.toolkit.synth.osm_writer import way_id, write_osm
from topotraj.toolkit.synth.roads import grid_network, route_drive

runner = CliRunner()


def _driven(xy: np.ndarray, crs: str, name: str = "drive") -> DrivenPath:
    from topotraj.toolkit.geo import track_heading

    return DrivenPath(name, "track-file", xy, utm_to_wgs84(xy, crs), crs, None, track_heading(xy), None, np.arange(len(xy)))


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    d = tmp_path_factory.mktemp("city")
    net = grid_network(seed=4, size_m=(700.0, 700.0))
    return net, write_osm(net, d / "city.osm"), d


@pytest.mark.parametrize("seed", [1, 2])
def test_matched_ways_are_the_driven_ones(city, seed):
    net, osm, _ = city
    drive = route_drive(net, seed=seed, length_m=900.0)
    noisy = drive.track.xy + np.random.default_rng(seed).normal(0, 3.0, drive.track.xy.shape)  # GNSS noise, σ = 3 m
    topomap, result = build_map_along([osm], _driven(noisy, drive.track.crs), spacing_m=2.0)
    assert result.ways == [way_id(e) for e in drive.edge_sequence]
    # the route follows the road centre under the drive: within the lane offset and the corner rounding
    origin, _ = net.origin_utm()
    centre = drive.centreline + origin
    assert np.percentile(distance_to_polyline(topomap.xy, centre), 95) < 1.0
    q = topomap.meta["osm_match"]
    assert q["ways"] == result.ways and q["method"] == "hmm-newson-krumm-2009"
    assert 1.0 < q["median_m"] < 6.0 and q["max_m"] < 15.0  # lane offset + noise
    assert np.hypot(*np.diff(topomap.xy, axis=0).T).max() <= 2.0 + 1e-9
    np.testing.assert_allclose(q["median_m"], np.median(distance_to_polyline(noisy, result.xy)), atol=1e-3)


def test_cli_along_a_recording_writes_the_build_map_file(city, tmp_path):
    net, osm, _ = city
    drive = route_drive(net, seed=3, length_m=600.0)
    folder = write_kitti_drive(tmp_path, drive.track, drive=9001)
    out = tmp_path / "map.geojson"
    r = runner.invoke(app, ["build-map", "--osm", str(osm), "--along", str(folder), "-o", str(out), "--spacing", "3"])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    m = read_map(out)
    assert m.meta["osm_match"]["ways"] == [way_id(e) for e in drive.edge_sequence]
    assert f"{len(m)} points" in text and "Match: median" in text and m.spacing_m == 3.0
    assert m.crs == drive.track.crs and m.sources[0]["path"] == "city.osm"
    doc = json.loads(out.read_text())
    assert doc["features"][0]["properties"]["kind"] == "topotraj-map"
    # the written file is what build-map writes: building it again from the file itself keeps the vertices
    r = runner.invoke(app, ["build-map", str(out), "-o", str(tmp_path / "again.geojson"), "--spacing", "3"])
    assert r.exit_code == 0, r.output
    np.testing.assert_allclose(read_map(tmp_path / "again.geojson").xy, m.xy, atol=1e-3)


def test_refuses_a_drive_that_leaves_the_extract(city):
    net, osm, _ = city
    drive = route_drive(net, seed=1, length_m=400.0)
    far = drive.track.xy + np.array([2000.0, 0.0])
    with pytest.raises(MapError, match=r"leaves the OSM extract city.osm: \d+ of \d+ poses lie outside its bounds"):
        build_map_along([osm], _driven(far, drive.track.crs), 2.0)


def test_refuses_where_no_way_is_near(city, tmp_path):
    net, osm, d = city
    drive = route_drive(net, seed=1, length_m=400.0)
    xy = drive.track.xy.copy()
    mid = len(xy) // 2
    # the middle of the drive wanders off between the blocks (inside the extract, far from every way)
    origin, _ = net.origin_utm()
    g = np.stack(np.meshgrid(np.linspace(-250, 250, 51), np.linspace(-250, 250, 51)), -1).reshape(-1, 2)
    roads = np.vstack([np.vstack([p, [np.nan, np.nan]]) for p in net.polylines])[:-1]
    gap = np.nanmin(np.hypot(*(g[:, None] - roads[None]).transpose(2, 0, 1)), axis=1)
    assert gap.max() > 30  # the middle of a block, far from every street
    xy[mid : mid + 5] = origin + g[np.argmax(gap)] + np.array([[0.0, 0.0], [0.5, 0], [1.0, 0], [1.5, 0], [2.0, 0]])
    path = _driven(xy, drive.track.crs)
    from topotraj.toolkit.maps.matching import MatchParams

    with pytest.raises(MapError, match=r"no way of city.osm lies within 10 m of drive at pose \d+"):
        build_map_along([osm], path, 2.0, params=MatchParams(radius_m=10.0))
    r = runner.invoke(app, ["build-map", "--along", str(osm), "-o", str(d / "x.geojson")])
    assert r.exit_code == 1 and "--osm and --along go together" in r.output
    assert not (d / "x.geojson").exists()


def test_the_osm_extract_synth_writes_matches_its_drive(tmp_path):
    """``topotraj synth`` writes its network as ``<name>.osm`` (network_for is what its scene is built on); the
    drive it renders, matched to that extract, follows its own edges — here through bent and wiggling streets."""
    from topotraj.toolkit.synth.synthesise import SynthRequest, network_for

    req = SynthRequest(out=tmp_path, seed=1, length_m=300.0)  # odd seed: the curvy old-town network
    net = network_for(req)
    drive = route_drive(net, req.seed, req.length_m)
    osm = write_osm(net, tmp_path / "synth.osm")
    _, result = build_map_along([osm], _driven(drive.track.xy, drive.track.crs), 2.0)
    assert result.ways == [way_id(e) for e in drive.edge_sequence]

"""Topometric maps: every click-file format imports to the same UTM route, densifies, round-trips, fails clearly.

Each test writes its own small input file, the way a user's tool would export it, and compares the result
with an independent pyproj projection (not the toolkit's cached transformer).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import PROJECT, shared_path
from pyproj import Geod, Transformer

from topotraj.toolkit.errors import InputFormatError, MapError
from topotraj.toolkit.maps import build_map, map_to_geojson, read_map, write_map

# A rough route near Karlsruhe (UTM 32N) as a person would click it: uneven steps of ~5 to ~60 m.
ROUTE = np.array(
    [
        [48.9725478186, 8.4786056506],
        [48.9722011000, 8.4791200000],
        [48.9718500000, 8.4793950000],
        [48.9713900000, 8.4794300000],
        [48.9713600000, 8.4801000000],
        [48.9710000000, 8.4808800000],
    ]
)
CRS_32N = "EPSG:32632"


def utm(latlon: np.ndarray, crs: str = CRS_32N) -> np.ndarray:
    """Independent WGS84 → UTM projection for the expected values."""
    t = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = t.transform(latlon[:, 1], latlon[:, 0])
    return np.stack([x, y], axis=1)


def assert_follows(m, latlon: np.ndarray, spacing_m: float) -> None:
    """``m`` holds every vertex of ``latlon`` (in order), nothing off the polyline, and steps ≤ spacing."""
    want = utm(latlon, m.crs)
    steps = np.hypot(*np.diff(m.xy, axis=0).T)
    assert steps.max() <= spacing_m + 1e-9
    d = np.hypot(*(m.xy[:, None, :] - want[None, :, :]).transpose(2, 0, 1))  # (M, K)
    idx = d.argmin(axis=0)
    assert np.all(d[idx, np.arange(len(want))] < 1e-6), "an input vertex is missing from the map"
    assert np.all(np.diff(idx) > 0), "input vertices are out of order"
    assert idx[0] == 0 and idx[-1] == len(m) - 1
    # every inserted vertex lies on the segment between its two input vertices
    for k in range(len(want) - 1):
        a, b = want[k], want[k + 1]
        for p in m.xy[idx[k] : idx[k + 1] + 1]:
            cross = (b - a)[0] * (p - a)[1] - (b - a)[1] * (p - a)[0]
            assert abs(cross) / np.hypot(*(b - a)) < 1e-6
    np.testing.assert_allclose(
        m.latlon,
        np.stack(Transformer.from_crs(m.crs, "EPSG:4326", always_xy=True).transform(m.xy[:, 0], m.xy[:, 1])[::-1], axis=1),
        atol=1e-10,
    )


# -- writers: the same route in every format ----------------------------------------------------------------
def _rows(pts) -> list[list[float]]:
    return np.asarray(pts, dtype=np.float64).tolist()  # plain floats, so repr() is the bare number


def write_csv_header(d: Path, pts=ROUTE) -> Path:
    p = d / "clicks.csv"
    rows = ["name,Longitude,alt,Latitude"] + [f"p{i},{lon!r},0,{lat!r}" for i, (lat, lon) in enumerate(_rows(pts))]
    p.write_text("\ufeff" + "\n".join(rows) + "\n")  # Excel's BOM
    return p


def write_csv_plain(d: Path, pts=ROUTE) -> Path:
    p = d / "clicks.csv"
    p.write_text("# clicked on satellite imagery\n\n" + "".join(f"{lat!r}, {lon!r}\n" for lat, lon in _rows(pts)))
    return p


def write_csv_semicolon(d: Path, pts=ROUTE) -> Path:
    p = d / "clicks.txt"
    lines = ["lat_deg;lon_deg"] + [f"{lat!r};{lon!r}".replace(".", ",") for lat, lon in _rows(pts)]
    p.write_text("\n".join(lines))
    return p


def write_csv_hmi(d: Path, pts=ROUTE) -> Path:
    p = d / "route_hmi.csv"
    p.write_text("".join(f"0.0,{lat!r},{lon!r},0.0,0.0\n" for lat, lon in _rows(pts)))
    return p


def write_geojson_line(d: Path, pts=ROUTE) -> Path:
    p = d / "route.geojson"
    geom = {"type": "LineString", "coordinates": [[lon, lat, 115.0] for lat, lon in _rows(pts)]}
    marker = {"type": "Feature", "properties": {"name": "start"}, "geometry": {"type": "Point", "coordinates": [0, 0]}}
    p.write_text(
        json.dumps({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, "geometry": geom}, marker]})
    )
    return p


def write_geojson_multiline(d: Path, pts=ROUTE) -> Path:
    p = d / "route.json"
    parts = [[[lon, lat] for lat, lon in pts[:3]], [[lon, lat] for lat, lon in pts[3:]]]
    geom = {"type": "MultiLineString", "coordinates": parts}
    p.write_text(json.dumps({"type": "Feature", "properties": {}, "geometry": geom}))
    return p


def write_geojson_points(d: Path, pts=ROUTE) -> Path:
    p = d / "clicks.geojson"
    feats = [
        {"type": "Feature", "properties": {"i": i}, "geometry": {"type": "Point", "coordinates": [lon, lat]}}
        for i, (lat, lon) in enumerate(_rows(pts))
    ]
    p.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    return p


def _kml_doc(body: str) -> str:
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<kml xmlns="http://www.opengis.net/kml/2.2" '
        'xmlns:gx="http://www.google.com/kml/ext/2.2"><Document><name>My Map</name><Folder>'
        f"{body}</Folder></Document></kml>"
    )


def write_kml_line(d: Path, pts=ROUTE) -> Path:
    p = d / "route.kml"
    coords = "\n".join(f"  {lon!r},{lat!r},0" for lat, lon in _rows(pts))
    start = f"<Placemark><name>start</name><Point><coordinates>{pts[0][1]},{pts[0][0]},0</coordinates></Point></Placemark>"
    p.write_text(
        _kml_doc(
            f"{start}<Placemark><name>Route</name><LineString><tessellate>1</tessellate>"
            f"<coordinates>\n{coords}\n</coordinates></LineString></Placemark>"
        )
    )
    return p


def write_kml_points(d: Path, pts=ROUTE) -> Path:
    p = d / "clicks.kml"
    marks = "".join(
        f"<Placemark><name>{i}</name><Point><coordinates>{lon!r},{lat!r}</coordinates></Point></Placemark>"
        for i, (lat, lon) in enumerate(_rows(pts))
    )
    p.write_text(_kml_doc(marks))
    return p


def write_kmz(d: Path, pts=ROUTE) -> Path:
    src = write_kml_line(d, pts)
    p = d / "route.kmz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("doc.kml", src.read_text())
    src.unlink()
    return p


def _gpx(body: str) -> str:
    return f'<?xml version="1.0"?>\n<gpx version="1.1" creator="test" xmlns="http://www.topografix.com/GPX/1/1">{body}</gpx>'


def write_gpx_track(d: Path, pts=ROUTE) -> Path:
    p = d / "route.gpx"

    def seg(ps) -> str:
        pts_xml = "".join(f'<trkpt lat="{a!r}" lon="{b!r}"><ele>1</ele></trkpt>' for a, b in _rows(ps))
        return f"<trkseg>{pts_xml}</trkseg>"

    wpt = f'<wpt lat="{pts[0][0]}" lon="{pts[0][1]}"><name>start</name></wpt>'
    p.write_text(_gpx(f"{wpt}<trk><name>t</name>{seg(pts[:4])}{seg(pts[4:])}</trk>"))
    return p


def write_gpx_route(d: Path, pts=ROUTE) -> Path:
    p = d / "route.gpx"
    p.write_text(_gpx("<rte>" + "".join(f'<rtept lat="{a!r}" lon="{b!r}"/>' for a, b in _rows(pts)) + "</rte>"))
    return p


def write_gpx_waypoints_xml(d: Path, pts=ROUTE) -> Path:
    p = d / "export.xml"  # decided by the root element
    p.write_text(_gpx("".join(f'<wpt lat="{a!r}" lon="{b!r}"/>' for a, b in _rows(pts))))
    return p


def write_osm_chain(d: Path, pts=ROUTE) -> Path:
    """Two highway ways meeting at node 4, the second drawn backwards, plus a building that must be ignored."""
    p = d / "route.osm"
    nodes = "".join(f'<node id="{i + 1}" lat="{a!r}" lon="{b!r}" version="1"/>' for i, (a, b) in enumerate(_rows(pts)))
    nodes += '<node id="99" lat="48.9700" lon="8.4700"/><node id="98" lat="48.9701" lon="8.4701"/>'
    nd = lambda ids: "".join(f'<nd ref="{i}"/>' for i in ids)
    ways = (
        f'<way id="10">{nd([1, 2, 3, 4])}<tag k="highway" v="residential"/></way>'
        f'<way id="11">{nd([6, 5, 4])}<tag k="highway" v="service"/></way>'
        f'<way id="12">{nd([99, 98, 99])}<tag k="building" v="yes"/></way>'
    )
    p.write_text(f'<?xml version="1.0"?><osm version="0.6" generator="test">{nodes}{ways}</osm>')
    return p


WRITERS = [
    write_csv_header,
    write_csv_plain,
    write_csv_semicolon,
    write_csv_hmi,
    write_geojson_line,
    write_geojson_multiline,
    write_geojson_points,
    write_kml_line,
    write_kml_points,
    write_kmz,
    write_gpx_track,
    write_gpx_route,
    write_gpx_waypoints_xml,
    write_osm_chain,
]
FORMATS = ["csv", "csv", "csv", "csv-hmi", "geojson", "geojson", "geojson", "kml", "kml", "kmz", "gpx", "gpx", "gpx", "osm"]


@pytest.mark.parametrize("writer,fmt", list(zip(WRITERS, FORMATS)), ids=[w.__name__[6:] for w in WRITERS])
def test_every_format_imports_the_same_route(tmp_path, writer, fmt):
    path = writer(tmp_path)
    m = build_map([path], spacing_m=2.0)
    assert m.crs == CRS_32N
    assert_follows(m, ROUTE, 2.0)
    assert m.sources == [{"path": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "format": fmt}]
    # and through the file: write → read is the same map
    out = write_map(m, tmp_path / "out" / "map.geojson")
    back = read_map(out)
    np.testing.assert_allclose(back.xy, m.xy, atol=1e-3, rtol=0)
    assert (back.crs, back.spacing_m, back.sources, back.meta) == (m.crs, m.spacing_m, m.sources, m.meta)


@pytest.mark.parametrize("spacing_m", [0.5, 2.0, 7.3, 100.0])
def test_densify_keeps_vertices_and_bounds_steps(tmp_path, spacing_m):
    m = build_map([write_csv_plain(tmp_path)], spacing_m=spacing_m)
    assert_follows(m, ROUTE, spacing_m)
    seg = np.hypot(*np.diff(utm(ROUTE), axis=0).T)
    assert len(m) == np.ceil(seg / spacing_m - 1e-9).sum() + 1  # each segment in ceil(L / spacing) equal parts
    assert m.length_m == pytest.approx(seg.sum(), abs=1e-6)


def test_several_inputs_concatenate_in_order(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    first = write_csv_plain(a, ROUTE[:4])
    second = write_gpx_route(b, ROUTE[3:])  # starts where the first ends: the joint is one vertex
    m = build_map([first, second], spacing_m=3.0)
    assert_follows(m, ROUTE, 3.0)
    assert [s["format"] for s in m.sources] == ["csv", "gpx"]
    reverse = build_map([second, first], spacing_m=3.0)
    assert np.allclose(reverse.xy[0], utm(ROUTE[3:4])[0])


def test_reference_hmi_map_keeps_every_vertex():
    path = shared_path("kitti-topometric", "kitti_10_hmi.csv")
    raw = np.loadtxt(path, delimiter=",")
    m = build_map([path])
    assert m.crs == "EPSG:32632"
    assert len(m) == len(raw)  # already ≤ 2 m, so nothing is inserted
    np.testing.assert_allclose(m.xy, utm(raw[:, 1:3]), atol=1e-6, rtol=0)
    assert m.sources[0]["format"] == "csv-hmi"
    finer = build_map([path], spacing_m=1.0)
    assert len(finer) > len(m)
    assert_follows(finer, raw[:, 1:3], 1.0)


def test_written_file_is_wgs84_geojson_with_provenance(tmp_path):
    m = build_map([write_kml_line(tmp_path)], spacing_m=2.0)
    path = write_map(m, tmp_path / "map.geojson")
    assert {p.name for p in tmp_path.iterdir()} == {"route.kml", "map.geojson"}  # no temporary file left behind
    doc = json.loads(path.read_text())
    feat = doc["features"][0]
    coords = np.array(feat["geometry"]["coordinates"])
    assert feat["geometry"]["type"] == "LineString" and coords.shape == (len(m), 2)
    np.testing.assert_allclose(coords[:, ::-1], m.latlon, atol=1e-10, rtol=0)
    assert coords[:, 1].min() > 48 and coords[:, 0].max() < 9  # lon, lat order
    assert "48.9722011" in path.read_text()  # the clicked vertex, ≥ 9 decimals
    props = feat["properties"]
    assert props["kind"] == "topotraj-map" and props["schema_version"] == 1
    assert props["crs"] == CRS_32N and props["spacing_m"] == 2.0 and props["points"] == len(m)
    assert props["sources"][0]["path"] == "route.kml" and len(props["sources"][0]["sha256"]) == 64
    assert isinstance(props["tool_version"], str)

    # the documented contract names what the writer writes
    schema = json.loads((PROJECT / "schemas" / "map.schema.json").read_text())
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    required = schema["$defs"]["routeFeature"]["properties"]["properties"]["required"]
    assert set(required) <= set(props)
    assert set(schema["$defs"]["source"]["required"]) == set(props["sources"][0])


@pytest.mark.parametrize("crs", ["EPSG:4326", 32632, "not a crs"])
def test_map_file_with_an_unprojected_crs_is_one_clear_error(tmp_path, crs):
    path = write_map(build_map([write_kml_line(tmp_path)]), tmp_path / "map.geojson")
    doc = json.loads(path.read_text())
    doc["features"][0]["properties"]["crs"] = crs
    path.write_text(json.dumps(doc))
    with pytest.raises(InputFormatError, match="not a projected CRS"):
        read_map(path)


def test_load_map_refuses_a_folder_in_one_sentence(tmp_path):
    from topotraj.toolkit.maps.io import load_map

    with pytest.raises(MapError, match="is a folder"):
        load_map(tmp_path)


def test_map_file_is_accepted_as_input_again(tmp_path):
    m = build_map([write_gpx_track(tmp_path)])
    path = write_map(m, tmp_path / "map.geojson")
    again = build_map([path])
    np.testing.assert_allclose(again.xy, m.xy, atol=1e-3, rtol=0)
    assert len(again) == len(m) and again.sources[0]["format"] == "topotraj-map"


def test_crs_option_projects_into_the_given_zone(tmp_path):
    m = build_map([write_csv_plain(tmp_path)], crs="epsg:32633")
    assert m.crs == "EPSG:32633"
    assert_follows(m, ROUTE, 2.0)


# -- OSM routing --------------------------------------------------------------------------------------------
# A 3 × 5 street grid, ~100 m blocks. Row 0 and row 1 join at columns 2 and 4, rows 1 and 2 only at column 0,
# so from n(0,0) to n(2,0) there are two ways round; via column 2 (6 blocks) beats column 4 (10 blocks).
# A footpath-less "building" way from n(0,0) straight to n(2,0) must not count as a road.
LAT0, LON0, DLAT, DLON = 48.9700, 8.4700, 0.0009, 0.00137


def node_id(r: int, c: int) -> int:
    return 100 + 10 * r + c


def node_latlon(r: int, c: int) -> tuple[float, float]:
    return LAT0 - r * DLAT, LON0 + c * DLON


def write_grid_osm(d: Path, name: str = "grid.osm") -> Path:
    nodes = "".join(
        f'<node id="{node_id(r, c)}" lat="{node_latlon(r, c)[0]!r}" lon="{node_latlon(r, c)[1]!r}"/>'
        for r in range(3)
        for c in range(5)
    )
    nd = lambda ids: "".join(f'<nd ref="{i}"/>' for i in ids)
    road = '<tag k="highway" v="residential"/>'
    ways = [f'<way id="{1 + r}">{nd([node_id(r, c) for c in range(5)])}{road}</way>' for r in range(3)]
    ways += [f'<way id="{10 + c}">{nd([node_id(0, c), node_id(1, c)])}{road}</way>' for c in (2, 4)]
    ways += [f'<way id="20">{nd([node_id(1, 0), node_id(2, 0)])}{road}</way>']
    ways += [f'<way id="30">{nd([node_id(0, 0), node_id(2, 0)])}<tag k="building" v="yes"/></way>']
    p = d / name
    p.write_text(f'<?xml version="1.0"?>\n<osm version="0.6">\n{nodes}\n' + "\n".join(ways) + "\n</osm>\n")
    return p


def test_osm_shortest_path_on_a_grid(tmp_path):
    path = write_grid_osm(tmp_path)
    start = (node_latlon(0, 0)[0] + 0.00005, node_latlon(0, 0)[1] - 0.00005)  # ~7 m off the corner
    end = node_latlon(2, 0)
    m = build_map([path], spacing_m=1000.0, route_from=start, route_to=end)  # no densifying: the nodes only
    want = [(0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0), (2, 0)]
    assert_follows(m, np.array([node_latlon(*rc) for rc in want]), 1000.0)
    assert len(m) == len(want)
    r = m.meta["osm_route"]
    assert (r["from_node"], r["to_node"], r["route_nodes"]) == (node_id(0, 0), node_id(2, 0), 7)
    lat, lon = np.array([node_latlon(*rc) for rc in want]).T
    geodesic_m = Geod(ellps="WGS84").inv(lon[:-1], lat[:-1], lon[1:], lat[1:])[2]
    assert r["route_length_m"] == pytest.approx(geodesic_m.sum(), abs=1e-3)
    assert m.meta["from"] == list(start) and m.meta["to"] == list(end)
    back = read_map(write_map(m, tmp_path / "map.geojson"))
    assert back.meta == m.meta

    reverse = build_map([path], spacing_m=2.0, route_from=end, route_to=start)
    np.testing.assert_allclose(reverse.xy[::-1], build_map([path], 2.0, route_from=start, route_to=end).xy, atol=1e-6)


def test_osm_route_between_several_exports_and_other_inputs(tmp_path):
    grid = write_grid_osm(tmp_path)
    tail = tmp_path / "tail.csv"
    tail.write_text(f"lat,lon\n{node_latlon(2, 0)[0]!r},{node_latlon(2, 0)[1]!r}\n{LAT0 - 3 * DLAT!r},{LON0!r}\n")
    m = build_map([grid, tail], spacing_m=50.0, route_from=node_latlon(0, 0), route_to=node_latlon(2, 0))
    assert [s["format"] for s in m.sources] == ["osm", "csv"]
    np.testing.assert_allclose(m.xy[-1], utm(np.array([[LAT0 - 3 * DLAT, LON0]]))[0], atol=1e-6)
    assert np.hypot(*np.diff(m.xy, axis=0).T).max() <= 50.0


# -- bad input: one sentence that names the file ------------------------------------------------------------
def _err(exc, paths, **kw) -> str:
    with pytest.raises(exc) as info:
        build_map(paths, **kw)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_one_point_or_none(tmp_path):
    one = tmp_path / "one.csv"
    one.write_text("lat,lon\n48.97,8.47\n")
    assert "one.csv" in (msg := _err(MapError, [one])) and "at least 2" in msg
    same = tmp_path / "same.gpx"
    same.write_text(_gpx('<wpt lat="48.97" lon="8.47"/><wpt lat="48.97" lon="8.47"/>'))
    assert "same.gpx" in _err(MapError, [same])
    empty = tmp_path / "empty.csv"
    empty.write_text("latitude,longitude\n")
    assert "empty.csv" in (msg := _err(InputFormatError, [empty])) and "no points" in msg
    blank = tmp_path / "blank.csv"
    blank.write_text("\n")
    assert "blank.csv" in _err(InputFormatError, [blank])
    nothing = tmp_path / "nothing.gpx"
    nothing.write_text(_gpx("<metadata/>"))
    assert "nothing.gpx" in _err(InputFormatError, [nothing])
    poly = tmp_path / "poly.geojson"
    poly.write_text('{"type": "Polygon", "coordinates": [[[8, 48], [8.1, 48], [8, 48.1], [8, 48]]]}')
    assert "poly.geojson contains no LineString" in _err(InputFormatError, [poly])


def test_non_numeric_field_names_the_line(tmp_path):
    p = tmp_path / "clicks.csv"
    p.write_text("lat,lon\n48.97,8.47\n48.98,8.4x\n")
    msg = _err(InputFormatError, [p])
    assert "clicks.csv line 3" in msg and "'8.4x' is not a number" in msg
    p.write_text("48.97,8.47\n48.98,nan\n")
    assert "clicks.csv line 2" in _err(InputFormatError, [p])
    p.write_text("48.97,8.47\n48.98\n")
    assert "clicks.csv line 2 has 1 field" in _err(InputFormatError, [p])
    g = tmp_path / "route.gpx"
    g.write_text(_gpx('<trk><trkseg><trkpt lat="48.97" lon="8.47"/><trkpt lat="north" lon="8.48"/></trkseg></trk>'))
    assert "route.gpx trkpt 1: latitude 'north'" in _err(InputFormatError, [g])
    k = tmp_path / "route.kml"
    k.write_text(_kml_doc("<Placemark><LineString><coordinates>8.47,48.97 8.48</coordinates></LineString></Placemark>"))
    assert "route.kml LineString 0 tuple 1" in _err(InputFormatError, [k])


def test_unrecognised_header_and_columns(tmp_path):
    p = tmp_path / "xy.csv"
    p.write_text("x,y\n1,2\n3,4\n")
    assert "xy.csv line 1" in (msg := _err(InputFormatError, [p])) and "lat and lon" in msg
    p.write_text("1,2,3,4\n5,6,7,8\n")
    assert "xy.csv has 4 columns and no header" in _err(InputFormatError, [p])


def test_swapped_latitude_and_longitude(tmp_path):
    beijing = [(39.9042, 116.4074), (39.9050, 116.4080)]
    p = tmp_path / "swapped.csv"
    p.write_text("".join(f"{lon},{lat}\n" for lat, lon in beijing))
    msg = _err(InputFormatError, [p])
    assert "swapped.csv line 1" in msg and "are latitude and longitude swapped?" in msg
    g = tmp_path / "swapped.geojson"
    g.write_text(json.dumps({"type": "LineString", "coordinates": [[lat, lon] for lat, lon in beijing]}))
    assert "swapped.geojson" in (msg := _err(InputFormatError, [g])) and "swapped?" in msg


def test_mixed_utm_zones_suggest_crs(tmp_path):
    west, east = tmp_path / "west.csv", tmp_path / "east.csv"
    west.write_text("lat,lon\n48.97,8.47\n48.98,8.48\n")  # zone 32
    east.write_text("lat,lon\n48.97,12.47\n48.98,12.48\n")  # zone 33
    msg = _err(MapError, [west, east])
    assert "west.csv: EPSG:32632" in msg and "east.csv: EPSG:32633" in msg and "--crs" in msg
    across = tmp_path / "across.csv"
    across.write_text("lat,lon\n48.97,11.99\n48.97,12.01\n")
    assert "across.csv" in (msg := _err(MapError, [across])) and "--crs" in msg
    assert build_map([across], crs="EPSG:32632").crs == "EPSG:32632"
    assert "--crs 'EPSG:4326' is not a projected CRS" in _err(MapError, [west], crs="EPSG:4326")
    assert "--crs 'bogus'" in _err(MapError, [west], crs="bogus")


def test_osm_without_route_between_the_points(tmp_path):
    p = tmp_path / "islands.osm"
    p.write_text(
        '<osm version="0.6"><node id="1" lat="48.970" lon="8.470"/><node id="2" lat="48.971" lon="8.470"/>'
        '<node id="3" lat="48.980" lon="8.480"/><node id="4" lat="48.981" lon="8.480"/>'
        '<way id="7"><nd ref="1"/><nd ref="2"/><tag k="highway" v="track"/></way>'
        '<way id="8"><nd ref="3"/><nd ref="4"/><tag k="highway" v="track"/></way></osm>'
    )
    msg = _err(MapError, [p], route_from=(48.970, 8.470), route_to=(48.981, 8.480))
    assert "islands.osm has no route between node 1" in msg and "node 4" in msg
    msg = _err(MapError, [p])  # and the two ways do not chain without from/to
    assert "islands.osm" in msg and "--from" in msg
    csv = write_csv_plain(tmp_path)
    assert "clicks.csv" in _err(MapError, [csv], route_from=(48.97, 8.47), route_to=(48.98, 8.48))
    assert "--from and --to go together" in _err(MapError, [p], route_from=(48.97, 8.47))


def test_unknown_extension(tmp_path):
    p = tmp_path / "route.shp"
    p.write_bytes(b"\x00\x00\x27\x0a")
    assert "route.shp has an unknown extension '.shp'" in _err(InputFormatError, [p])
    x = tmp_path / "other.xml"
    x.write_text("<svg/>")
    assert "other.xml is XML with root <svg>" in _err(InputFormatError, [x])
    assert "missing.csv does not exist" in _err(InputFormatError, [tmp_path / "missing.csv"])


def test_unreadable_xml_and_json(tmp_path):
    k = write_kml_line(tmp_path)
    k.write_text(k.read_text()[:-30])  # cut off mid-document
    msg = _err(InputFormatError, [k])
    assert "route.kml is not readable KML (line" in msg
    o = tmp_path / "cut.osm"
    o.write_text('<osm><node id="1" lat="48.9" lon="8.4"></osm>')
    assert "cut.osm is not readable OSM XML (line 1" in _err(InputFormatError, [o])
    j = tmp_path / "cut.geojson"
    j.write_text('{"type": "LineString", "coordinates": [[8.4, 48.9],\n [8.5')
    assert "cut.geojson is not readable JSON (line 2" in _err(InputFormatError, [j])
    z = tmp_path / "fake.kmz"
    z.write_bytes(b"PK\x03\x04 not really a zip")
    assert "fake.kmz is not a readable KMZ" in _err(InputFormatError, [z])
    g = tmp_path / "notgpx.gpx"
    g.write_text("<kml/>")
    assert "notgpx.gpx is XML but not GPX" in _err(InputFormatError, [g])


def test_read_map_refuses_what_it_cannot_read(tmp_path):
    plain = write_geojson_line(tmp_path)
    with pytest.raises(InputFormatError, match="route.geojson is not a topotraj map"):
        read_map(plain)
    m = build_map([write_csv_plain(tmp_path)])
    doc = map_to_geojson(m)
    doc["features"][0]["properties"]["schema_version"] = 99
    future = tmp_path / "future.geojson"
    future.write_text(json.dumps(doc))
    with pytest.raises(InputFormatError, match="future.geojson has map schema_version 99.*upgrade topotraj"):
        read_map(future)
    doc["features"][0]["properties"]["schema_version"] = 1
    doc["features"][0]["geometry"]["coordinates"][3] = ["x", 48.9]
    broken = tmp_path / "broken.geojson"
    broken.write_text(json.dumps(doc))
    with pytest.raises(InputFormatError, match="broken.geojson is not a valid topotraj map: position 3"):
        read_map(broken)
    with pytest.raises(InputFormatError, match="nope.geojson does not exist"):
        read_map(tmp_path / "nope.geojson")

"""``topotraj build-map`` as a user runs it: the real console entry point (one test in a fresh interpreter, the others
in this process), files written, errors on one line."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from conftest import run_cli, shared_path
from test_maps import node_latlon, write_csv_plain, write_grid_osm, write_kml_line
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.maps import read_map

# While build-map is the app's only command Typer runs it without its name; once there are others the
# name is needed. Build the command line the way a user would type it in either state.
_SUB = ["build-map"] if len(app.registered_commands) + len(app.registered_groups) > 1 or app.registered_callback else []


def topotraj(*args: str) -> subprocess.CompletedProcess:
    """Run the real CLI (the same ``main`` the ``topotraj`` console script calls) in a fresh interpreter."""
    return subprocess.run([sys.executable, "-m", "topotraj.cli.app", *_SUB, *args], capture_output=True, text=True, timeout=120)


def test_builds_the_reference_map(tmp_path):
    hmi = shared_path("kitti-topometric", "kitti_10_hmi.csv")
    out = tmp_path / "maps" / "kitti_10.geojson"
    run = run_cli(*_SUB, str(hmi), "-o", str(out))  # in this process; the test below runs a fresh one
    assert run.returncode == 0, run.stderr
    m = read_map(out)
    assert m.crs == "EPSG:32632" and len(m) == sum(1 for line in hmi.read_text().splitlines() if line.strip())
    summary = " ".join(run.stdout.split())
    assert f"{len(m)} points" in summary and f"{m.length_m / 1000:.3f} km" in summary
    assert "EPSG:32632" in summary and "Bounding box: lat 48.96" in summary and "kitti_10_hmi.csv (csv-hmi)" in summary


def test_bad_file_gives_one_line_and_nonzero_exit(tmp_path):
    bad = tmp_path / "clicks.csv"
    bad.write_text("lat,lon\n48.97,8.47\n48.98,oops\n")
    out = tmp_path / "map.geojson"
    run = topotraj(str(bad), "-o", str(out))
    assert run.returncode != 0
    assert "Traceback" not in run.stderr + run.stdout
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "clicks.csv line 3" in lines[0]
    assert not out.exists()


runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, [*_SUB, *args])


def test_spacing_and_crs_options(tmp_path):
    src = write_kml_line(tmp_path)
    out = tmp_path / "map.geojson"
    res = invoke(str(src), "-o", str(out), "--spacing", "0.5", "--crs", "EPSG:32633")
    assert res.exit_code == 0, res.output
    m = read_map(out)
    assert m.crs == "EPSG:32633" and m.spacing_m == 0.5
    assert np.hypot(*np.diff(m.xy, axis=0).T).max() <= 0.5 + 1e-9
    assert json.loads(out.read_text())["features"][0]["properties"]["sources"][0]["format"] == "kml"


def test_osm_route_with_from_and_to(tmp_path):
    osm = write_grid_osm(tmp_path)
    out = tmp_path / "route.geojson"
    (a_lat, a_lon), (b_lat, b_lon) = node_latlon(0, 0), node_latlon(2, 0)
    res = invoke(str(osm), "-o", str(out), "--from", f"{a_lat},{a_lon}", "--to", f"{b_lat},{b_lon}")
    assert res.exit_code == 0, res.output
    assert "OSM route from node 100 to node 120 (7 nodes; --from snapped 0.0 m" in " ".join(res.output.split())
    props = json.loads(out.read_text())["features"][0]["properties"]
    assert props["from"] == [a_lat, a_lon] and props["to"] == [b_lat, b_lon]


def test_flag_and_input_errors(tmp_path):
    src = write_csv_plain(tmp_path)
    out = tmp_path / "map.geojson"
    res = invoke(str(src), "-o", str(out), "--from", "north", "--to", "1,2")
    assert res.exit_code == 1 and "--from 'north' is not LAT,LON" in res.output
    res = invoke(str(src), "-o", str(out), "--from", "48.97,8.47", "--to", "48.98,8.48")
    assert res.exit_code == 1 and "none of the inputs (clicks.csv) is an OSM XML file" in " ".join(res.output.split())
    res = invoke(str(src), "-o", str(out), "--spacing", "0")
    assert res.exit_code == 1 and "--spacing must be a positive number of metres" in res.output
    res = invoke(str(tmp_path / "route.shp"), "-o", str(out))
    assert res.exit_code == 1 and "route.shp does not exist" in res.output
    assert not out.exists()


def test_help_gives_units():
    res = invoke("--help")
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert "metres" in text and "WGS84 degrees" in text and "EPSG:32632" in text

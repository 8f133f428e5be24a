"""``topotraj click``: the session (coordinates, save through build-map's code, editing a map), the server's
guards, and the page in a real headless Chromium driven by selenium: click five waypoints, drag one, delete one,
undo/redo, save, check the written map and a screenshot that is not blank."""

from __future__ import annotations

import json
import os
import shutil
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import make_lidar_drive, terminal_signals
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.click.mosaic import build_mosaic, store_mosaic
from topotraj.toolkit.click.server import start_server
from topotraj.toolkit.click.session import EDIT_TOLERANCE_M, ClickSession, start_waypoints
from topotraj.toolkit.driven import load_driven
from topotraj.toolkit.errors import MapError
from topotraj.toolkit.geo import ego_to_world
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.maps import build_map, read_map
from topotraj.toolkit.maps.matching import distance_to_polyline

runner = CliRunner()
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    d = tmp_path_factory.mktemp("click")
    folder, clicks = make_lidar_drive(d, length_m=200.0, points=3000)
    for args in (["build-map", clicks, "-o", d / "m.geojson"], ["ingest", folder, "--map", d / "m.geojson", "-o", d / "s"]):
        r = runner.invoke(app, [str(a) for a in args])
        assert r.exit_code == 0, r.output
    return next((d / "s").glob("*.zarr"))


@pytest.fixture
def served(store, tmp_path):
    session = ClickSession(
        load_driven(store), tmp_path / "out" / "map.geojson", 2.0, tmp_path / "out" / "clicks.csv", store_mosaic(store)
    )
    server, thread = start_server(session)
    yield session, server
    server.shutdown()
    server.server_close()
    thread.join(5)


def _get(url: str, host: str | None = None) -> tuple[int, bytes]:
    req = urllib.request.Request(url, headers={"Host": host} if host else {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_display_coordinates_round_trip(store):
    d = load_driven(store)
    for tiles in (None, ("https://tile.example/{z}/{x}/{y}.png", "© example")):
        s = ClickSession(d, Path("m.geojson"), tiles=tiles)
        np.testing.assert_allclose(s.from_display(s.to_display(d.xy)), d.xy, atol=1e-6)
    s = ClickSession(d, Path("m.geojson"))
    ab = s.to_display(d.xy[:1])[0]
    assert np.allclose(ab, [d.xy[0, 1] - s.origin[1], d.xy[0, 0] - s.origin[0]])  # [north, east] offsets, metres


def test_mosaic_lays_each_bev_at_its_pose():
    """A BEV with one lit cell, at three poses: the lit mosaic pixel is where geo.ego_to_world puts that cell."""
    grid = BevGrid()
    ego = np.array([10.0, 20.0])  # 10 m right, 20 m ahead
    r, c = grid.cell_index(ego[None])
    bev = np.zeros((3, *grid.shape), np.uint8)
    bev[:, r[0], c[0]] = 255
    poses = np.array([[500_000.0, 5_400_000.0, 0.3], [500_030.0, 5_400_010.0, 2.0], [500_050.0, 5_399_980.0, -1.2]])
    centre = grid.to_metres(np.array([[c[0] + 0.5, r[0] + 0.5]]))[0]
    for pose in poses:
        m = build_mosaic(lambda rows: np.repeat(bev[None], len(rows), 0), pose[None], grid, max_side=4096)
        assert m is not None and m.pixel_m == grid.cell_m
        lit = np.argwhere(m.rgba[..., 0] > 0)
        want = ego_to_world(centre, pose)
        got = np.array([m.west + (lit[:, 1].mean() + 0.5) * m.pixel_m, m.north - (lit[:, 0].mean() + 0.5) * m.pixel_m])
        assert np.hypot(*(got - want)) < m.pixel_m  # within a pixel
        assert (m.rgba[..., 3] > 0).sum() == len(lit)  # transparent where the LiDAR saw nothing


def test_mosaic_of_a_store(store):
    m = store_mosaic(store)
    d = load_driven(store)
    assert m is not None and m.keyframes > 5 and m.rgba.shape[2] == 4
    assert m.west < d.xy[:, 0].min() and m.east > d.xy[:, 0].max() and m.south < d.xy[:, 1].min() < d.xy[:, 1].max() < m.north
    seen = m.rgba[..., 3] > 0
    assert 0.01 < seen.mean() < 1.0
    png = cv2.imdecode(np.frombuffer(m.png(), np.uint8), cv2.IMREAD_UNCHANGED)
    assert png.shape == m.rgba.shape


def test_server_guards_and_save(served):
    session, server = served
    base = f"http://127.0.0.1:{server.port}"
    assert _get(f"{base}/api/scene")[0] == 403
    assert _get(f"{base}/api/scene?token=wrong")[0] == 403
    assert _get(f"{base}/api/scene?token={server.token}", host="evil.example")[0] == 403
    status, body = _get(f"{base}/api/scene?token={server.token}")
    scene = json.loads(body)
    assert status == 200 and scene["mode"] == "simple" and scene["mosaic"]["url"] == "/api/mosaic.png"
    assert _get(f"{base}/api/mosaic.png?token={server.token}")[1][:8] == b"\x89PNG\r\n\x1a\n"
    assert b"Leaflet 1.9.4" in _get(f"{base}/static/leaflet/leaflet.js")[1]
    assert _get(f"{base}/static/../session.py?token={server.token}")[0] == 404  # only the static files, by name

    def post(obj, token=server.token, ctype="application/json"):
        req = urllib.request.Request(
            f"{base}/api/save?token={token}", data=json.dumps(obj).encode(), headers={"Content-Type": ctype}, method="POST"
        )
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    assert post({"waypoints": [[0, 0], [10, 10]]}, token="x")[0] == 403
    assert post({"waypoints": [[0, 0], [10, 10]]}, ctype="text/plain")[0] == 415
    status, err = post({"waypoints": [[0, 0]]})
    assert status == 400 and b"at least 2 waypoints" in err and not session.output.exists()
    wps = [[0.0, 0.0], [30.0, 40.0], [30.0, 100.0]]
    status, summary = post({"waypoints": wps})
    assert status == 200 and summary["waypoints"] == 3
    m = read_map(session.output)
    # the map is what build-map makes of the clicks CSV written next to it
    again = build_map([session.clicks_csv], spacing_m=2.0, crs=m.crs)
    np.testing.assert_allclose(m.xy, again.xy, atol=1e-6)
    np.testing.assert_allclose(m.xy[[0, -1]], session.from_display(np.array(wps))[[0, -1]], atol=1e-3)
    assert m.length_m == pytest.approx(50 + 60, abs=1e-3) and summary["points"] == len(m)
    assert m.meta["clicked_over"]["drive"] == session.driven.name
    assert not list(session.output.parent.glob(".topotraj-click-*"))  # no temporary left behind


def test_an_existing_map_opens_thinned_and_saves_back(store, tmp_path):
    d = load_driven(store)
    original = read_map(store.parent.parent / "m.geojson")
    start = start_waypoints(store.parent.parent / "m.geojson", d.crs)
    assert 2 <= len(start) < len(original) / 2
    s = ClickSession(d, tmp_path / "edited.geojson", 2.0, start=start)
    s.save(s.to_display(start).tolist())
    edited = read_map(tmp_path / "edited.geojson")
    assert distance_to_polyline(original.xy, edited.xy).max() <= EDIT_TOLERANCE_M + 1e-6


def test_cli_refusals(store, tmp_path):
    r = runner.invoke(app, ["click", str(store), "--tiles", "https://tiles.example/x.png", "--no-browser"])
    assert r.exit_code == 1 and "needs {z}, {x} and {y}" in r.output
    r = runner.invoke(app, ["click", str(tmp_path / "missing.zarr"), "--no-browser"])
    assert r.exit_code == 1 and "missing.zarr" in r.output and "Traceback" not in r.output
    with pytest.raises(MapError):
        ClickSession(load_driven(store), tmp_path / "m.geojson").save([[0, 0]])


# -- the page in a real browser ------------------------------------------------------------------------------------
def _browser():
    if not (CHROMIUM and CHROMEDRIVER):
        pytest.skip("needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver; .ci/run does)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (pip install -e '.[test]')")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1200,800"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)


def test_page_in_headless_chromium(served, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import WebDriverWait

    session, server = served
    driver = _browser()
    try:
        driver.get(server.url)
        wait = WebDriverWait(driver, 30)
        wait.until(lambda d: d.execute_script("return document.body.dataset.ready === '1'"))
        wait.until(lambda d: d.execute_script("return [...document.images].every(i => i.complete)"))
        assert driver.execute_script("return document.querySelector('.leaflet-image-layer') !== null")  # the mosaic
        area = driver.find_element(By.ID, "map")
        waypoints = lambda: driver.execute_script("return window.topotrajClick.waypoints()")
        to_px = lambda ab: driver.execute_script(
            "const p = window.topotrajClick.map.latLngToContainerPoint(arguments[0]); return [p.x, p.y];", ab
        )
        readout = lambda: driver.find_element(By.ID, "readout").text
        size = area.size
        centre = np.array([size["width"] / 2, size["height"] / 2])

        # five clicks in a zigzag (never on the route drawn so far, which would insert instead)
        offsets = [(-300, -150), (-150, 100), (0, -150), (150, 100), (300, -150)]
        for dx, dy in offsets:
            ActionChains(driver).move_to_element_with_offset(area, dx, dy).click().perform()
        wps = waypoints()
        assert len(wps) == 5 and readout().startswith("5 points")
        for ab, (dx, dy) in zip(wps, offsets):
            assert np.allclose(to_px(ab), centre + [dx, dy], atol=1.5)

        # drag the second waypoint 40 px right and 60 px down
        marker = driver.find_element(By.CSS_SELECTOR, '.wp[data-index="1"]')
        ActionChains(driver).click_and_hold(marker).move_by_offset(20, 30).move_by_offset(20, 30).release().perform()
        wps = waypoints()
        assert len(wps) == 5 and np.allclose(to_px(wps[1]), centre + [-150 + 40, 100 + 60], atol=2.5)

        # delete the fourth (right-click), undo, redo
        ActionChains(driver).context_click(driver.find_element(By.CSS_SELECTOR, '.wp[data-index="3"]')).perform()
        assert len(waypoints()) == 4 and readout().startswith("4 points")
        body = driver.find_element(By.TAG_NAME, "body")
        ActionChains(driver).key_down(Keys.CONTROL).send_keys("z").key_up(Keys.CONTROL).perform()
        assert len(waypoints()) == 5
        ActionChains(driver).key_down(Keys.CONTROL).send_keys("y").key_up(Keys.CONTROL).perform()
        kept = waypoints()
        assert len(kept) == 4 and body is not None

        driver.find_element(By.ID, "save").click()
        wait.until(lambda d: d.find_element(By.ID, "status").text.startswith("Saved"))
        shot = driver.get_screenshot_as_png()
    finally:
        driver.quit()

    m = read_map(session.output)
    want = session.from_display(np.array(kept))
    # every waypoint is a vertex of the map, in order, and the map is build-map's densification of them
    idx = [int(np.argmin(np.hypot(*(m.xy - w).T))) for w in want]
    assert idx == sorted(idx) and idx[0] == 0 and idx[-1] == len(m) - 1
    np.testing.assert_allclose(m.xy[idx], want, atol=1e-3)
    assert np.hypot(*np.diff(m.xy, axis=0).T).max() <= 2.0 + 1e-9
    lengths = np.hypot(*np.diff(want, axis=0).T).sum()
    assert m.length_m == pytest.approx(lengths, abs=1e-3)
    assert [r.split(",")[0] for r in session.clicks_csv.read_text().splitlines()][0] == "lat"

    img = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] >= 600
    assert float(img.astype(np.float32).var()) > 200.0  # not blank
    red = (img[..., 2] > 200) & (img[..., 1] < 90) & (img[..., 0] < 90)
    assert red.sum() > 500  # the route is drawn
    shots = os.environ.get("TOPOTRAJ_SHOTS")
    if shots:
        Path(shots).mkdir(parents=True, exist_ok=True)
        (Path(shots) / "click-page.png").write_bytes(shot)


def test_cli_serves_until_saved_or_interrupted(store, tmp_path):
    """The real command: prints the URL, saves through it and ends (--once); without --once Ctrl-C ends it."""
    import signal
    import subprocess
    import sys

    def start(*extra: str) -> tuple[subprocess.Popen, str]:
        cmd = [sys.executable, "-u", "-m", "topotraj.cli.app", "click", str(store), "--no-browser", *extra]
        # Ctrl-C as a terminal gives it, whatever this process holds ignored at the moment of the fork
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=terminal_signals)
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("http://127.0.0.1:"):
                return proc, line.strip()
        raise AssertionError(f"no URL printed (exit {proc.wait()})")

    out = tmp_path / "cli.geojson"
    proc, url = start("--once", "-o", str(out))
    assert "?token=" in url
    req = urllib.request.Request(
        url.replace("/?", "/api/save?"),
        data=json.dumps({"waypoints": [[0, 0], [0, 50]]}).encode(),
        headers={"Content-Type": "application/json"},
        method="POST",
    )
    with urllib.request.urlopen(req, timeout=30) as r:
        assert r.status == 200
    text, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "saved" in text and read_map(out).length_m == pytest.approx(50, abs=1e-3)

    proc, url = start("-o", str(tmp_path / "never.geojson"))
    proc.send_signal(signal.SIGINT)
    text, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "ended without saving a map" in text and "Traceback" not in text
    assert not (tmp_path / "never.geojson").exists()

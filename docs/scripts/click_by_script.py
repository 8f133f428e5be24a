"""Click a route in ``topotraj click``'s page with a headless Chromium, the way docs/making-a-map.md shows it.

    python docs/scripts/click_by_script.py DRIVE -o map.geojson [--shot page.png] [--every 25] [--offset 0]

Opens the page for DRIVE (a recording or a store), clicks a waypoint every ``--every`` metres along the drive's
keyframes (shifted ``--offset`` metres to the left, as a person clicking the road centre would), saves, and writes
a screenshot. Needs Debian's chromium + chromium-driver and selenium (the test extras).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

from topotraj.toolkit.click.mosaic import store_mosaic
from topotraj.toolkit.click.server import start_server
from topotraj.toolkit.click.session import ClickSession
from topotraj.toolkit.driven import load_driven
from topotraj.toolkit.labels.keyframes import select_keyframes


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("drive", type=Path)
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--shot", type=Path)
    ap.add_argument("--every", type=float, default=25.0)
    ap.add_argument("--offset", type=float, default=0.0)
    ap.add_argument("--size", default="1400,900")
    a = ap.parse_args()

    driven = load_driven(a.drive, track_files=False)
    mosaic = store_mosaic(driven.store) if driven.store is not None else None
    session = ClickSession(driven, a.output, 2.0, a.output.with_suffix(".clicks.csv"), mosaic)
    server, _ = start_server(session)
    opts = Options()
    opts.binary_location = shutil.which("chromium") or "chromium"
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", f"--window-size={a.size}"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(executable_path=shutil.which("chromedriver") or "chromedriver"), options=opts)
    try:
        driver.get(server.url)
        WebDriverWait(driver, 60).until(lambda d: d.execute_script("return document.body.dataset.ready === '1'"))
        # waypoints along the drive, shifted sideways by --offset (left of the direction of travel)
        rows = select_keyframes(driven.xy, a.every)
        if rows[-1] != len(driven) - 1:
            rows = np.append(rows, len(driven) - 1)
        xy = driven.xy[rows]
        left = np.stack([-np.sin(driven.yaw_rad[rows]), np.cos(driven.yaw_rad[rows])], axis=1)
        targets = session.to_display(xy + a.offset * left)
        area = driver.find_element(By.ID, "map")
        size = area.size
        for ab in targets.tolist():
            x, y = driver.execute_script(
                "const p = window.topotrajClick.map.latLngToContainerPoint(arguments[0]); return [p.x, p.y];", ab
            )
            ActionChains(driver).move_to_element_with_offset(
                area, x - size["width"] / 2, y - size["height"] / 2
            ).click().perform()
        driver.find_element(By.ID, "save").click()
        WebDriverWait(driver, 60).until(lambda d: d.find_element(By.ID, "status").text.startswith("Saved"))
        print(driver.find_element(By.ID, "status").text)
        if a.shot is not None:
            driver.save_screenshot(str(a.shot))
    finally:
        driver.quit()
        server.shutdown()
        server.server_close()


if __name__ == "__main__":
    main()

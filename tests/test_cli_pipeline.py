"""The real CLI, run as a user would: build-map → ingest → eval on the shared KITTI tracks, and demo.

The commands run in-process (``conftest.topotraj``); one test runs the installed console script in a fresh process."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import shared_path, topotraj  # topotraj: the CLI run in this process

from topotraj.schemas import errors as schema_errors
from topotraj.toolkit.sources.kitti import ODOMETRY_TO_RAW

PAPER_SAMPLES = {"08": 1687, "09": 652, "10": 349}
DRIVES = ODOMETRY_TO_RAW


def console_script(*args) -> subprocess.CompletedProcess:
    """The installed ``topotraj`` console script in a fresh process (``python -m`` where it is not installed)."""
    script = Path(sys.executable).with_name("topotraj")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "topotraj.cli.app"]
    return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("seq", sorted(PAPER_SAMPLES))
def test_kitti_acceptance(seq, tmp_path):
    hmi = shared_path("kitti-topometric", f"kitti_{seq}_hmi.csv")
    drive = shared_path("kitti-oxts", DRIVES[seq])
    topotraj("build-map", hmi, "-o", tmp_path / "m.geojson")
    topotraj("ingest", drive, "--map", tmp_path / "m.geojson", "-o", tmp_path / "s")
    out = topotraj(
        "eval", "--model", "const-vel", "--data", tmp_path / "s", "--perturb", "0,1,2,3", "--report", tmp_path / "r.json"
    ).stdout
    assert "FDE" in out and "±3 ×3" in out
    report = json.loads((tmp_path / "r.json").read_text())
    assert schema_errors("eval-report", report) == []
    assert report["metric_variant"] == "paper"
    # within a few percent of the paper's sample counts (we keep ~2 % more; see docs/reproducing.md)
    assert abs(report["samples"] - PAPER_SAMPLES[seq]) <= 0.02 * PAPER_SAMPLES[seq]
    assert [p["offset_m"] for p in report["perturbation"]] == [0, 1, 2, 3]
    assert [p["repeats"] for p in report["perturbation"]] == [1, 3, 3, 3]
    m = report["metrics"]
    assert 0.5 < m["FDE"] < 6 and 0 < m["HitRate_1"] < 1 and m["minADE_1"] < m["FDE"] + 1
    rows = (tmp_path / "r.csv").read_text().splitlines()
    assert len(rows) == 1 + report["samples"] * 10  # 1 + 3 + 3 + 3 evaluations per sample
    # the route follower reacts to the perturbation; constant velocity does not
    topotraj("eval", "--model", "route", "--data", tmp_path / "s", "--perturb", "0,3", "--report", tmp_path / "route.json")
    route = json.loads((tmp_path / "route.json").read_text())["perturbation"]
    assert route[0]["mean"]["FDE"] != route[1]["mean"]["FDE"]
    const = report["perturbation"]
    assert const[0]["mean"]["FDE"] == pytest.approx(const[3]["mean"]["FDE"])


def test_ingest_reference_csv_and_inspect(tmp_path):
    csv = shared_path("kitti-topometric", "kitti_10.csv")
    hmi = shared_path("kitti-topometric", "kitti_10_hmi.csv")
    topotraj("ingest", csv, "--map", hmi, "-o", tmp_path / "s")
    out = topotraj("inspect", tmp_path / "s").stdout
    assert "valid" in out and "track" in out and "366" in out


def test_demo_runs_end_to_end_at_a_reduced_size(tmp_path):
    """The demo path — synth two drives, build-map, ingest, train lite, eval, pictures, plot, MCAP —
    on short drives and one epoch (the full default is measured in README, not here)."""
    demo = tmp_path / "demo"
    out = topotraj(
        "demo", "--out", demo, "--length-m", "160", "--test-length-m", "120", "--epochs", "1", "--pictures", "2"
    ).stdout
    for model in ("topotraj", "const-vel", "route"):
        rep = json.loads((demo / f"report-{model}.json").read_text())
        assert schema_errors("eval-report", rep) == [] and rep["samples"] > 20
        assert [lv["offset_m"] for lv in rep["perturbation"]] == [0, 1]
    assert json.loads((demo / "report-topotraj.json").read_text())["model_run"]["epoch"] == 1
    for png in (demo / "offsets.png", demo / "pictures" / "overview.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert len(list((demo / "pictures").glob("0*.png"))) == 2
    assert (demo / "predictions.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert "verdict" in out and "baselines" in out
    # a second demo in the same folder reuses the finished run instead of failing
    again = topotraj("demo", "--out", demo, "--length-m", "160", "--test-length-m", "120", "--epochs", "1", "--pictures", "2")
    assert "verdict" in again.stdout


def test_bad_input_is_one_line_without_traceback(tmp_path):
    bad = tmp_path / "clicks.csv"
    bad.write_text("lat,lon\n48.97,8.47\n")
    p = topotraj("build-map", bad, "-o", tmp_path / "m.geojson", check=False)
    assert p.returncode != 0 and "Traceback" not in p.stderr and "clicks.csv" in p.stderr
    p = topotraj("ingest", tmp_path, "-o", tmp_path / "s", check=False)
    assert p.returncode != 0 and "Traceback" not in p.stderr
    assert "not a recording topotraj knows" in p.stderr
    p = topotraj("eval", "--model", "const-vel", "--data", tmp_path / "nothing", check=False)
    assert p.returncode != 0 and "Traceback" not in p.stderr and "nothing" in p.stderr


def test_a_failing_recording_does_not_stop_the_others(tmp_path):
    from topotraj.toolkit.synth.plain_drive import write_plain_drive

    drive, clicks = write_plain_drive(tmp_path / "rec", seed=1, length_m=400)
    broken = tmp_path / "rec" / "2011_09_30" / "2011_09_30_drive_9001_sync"
    (broken / "oxts" / "data").mkdir(parents=True)
    (broken / "oxts" / "data" / "0000000000.txt").write_text("1 2 3\n")
    (broken / "oxts" / "timestamps.txt").write_text("2011-09-30 12:00:00.000000000\n")
    p = console_script("ingest", broken, drive, "--map", clicks, "-o", tmp_path / "s")  # a real process: its exit code
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert "0000000000.txt: expected 30 OXTS fields" in p.stderr and "1 of 2 recording(s) failed" in p.stderr
    assert (tmp_path / "s" / f"{drive.name}.zarr" / "zarr.json").is_file()


def test_ingest_and_preview_real_lidar_recordings(tmp_path):
    kitti = shared_path("realdata", "kitti_raw_2011_10_03_drive_0027_f0-5", "2011_10_03", "2011_10_03_drive_0027_sync")
    mcap = shared_path("realdata", "mcap_ros2_kitti2mcap_drive0002_f0-2", "kitti_2011_09_26_drive_0002_f0-2.mcap")
    topotraj("ingest", kitti, mcap, "-o", tmp_path / "s", "--workers", "2")
    out = topotraj("inspect", tmp_path / "s", "--preview", tmp_path / "p.png").stdout
    assert out.count("LiDAR BEV") == 2 and "INVALID" not in out
    for name in ("2011_10_03_drive_0027_sync", "kitti_2011_09_26_drive_0002_f0-2"):
        png = (tmp_path / f"p-{name}.png").read_bytes()
        assert png[:4] == b"\x89PNG"
    # a LiDAR-only recording without poses: one line naming its topics, nothing left behind
    ouster = shared_path("realdata", "mcap_ros1_ouster_os1", "test.mcap")
    p = topotraj("ingest", ouster, "-o", tmp_path / "o", check=False)
    assert p.returncode == 1 and "LiDAR-only" in p.stderr and "/os1_cloud_node/points" in p.stderr
    assert "Traceback" not in p.stderr and not list((tmp_path / "o").glob("*.zarr"))

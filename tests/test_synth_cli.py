"""`topotraj synth` as a user runs it (in-process): every format, then ingest each and get the same samples."""

import hashlib
import json

import numpy as np
import pytest
from conftest import shared_path, topotraj  # topotraj: the CLI run in this process


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def synth_all(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "d"
    topotraj("synth", "--out", out, "--format", "all", "--length-m", "160", "--seed", "1", "--keyframes")
    return out


def test_all_formats_ingest_to_the_same_samples(synth_all, tmp_path):
    import zarr

    kitti = next((synth_all / "kitti").glob("*/*_sync"))
    assert kitti.name.endswith("_drive_synth-1_sync")  # named by --name and --seed
    sources = [kitti, synth_all / "synth_ros2.mcap", synth_all / "synth_ros1.bag"]
    for s in sources:
        info = topotraj("inspect", s).stdout
        assert "LiDAR scans" in info or "PointCloud2" in info
    topotraj("ingest", *sources, "--map", synth_all / "clicks" / "synth_hmi.csv", "-o", tmp_path / "s")
    stores = [zarr.open_group(str(tmp_path / "s" / f"{n}.zarr"), mode="r") for n in (kitti.name, "synth_ros2", "synth_ros1")]
    ref = stores[0]
    assert ref["t_ns"].shape[0] > 40
    for g in stores[1:]:
        np.testing.assert_array_equal(g["t_ns"][...], ref["t_ns"][...])
        np.testing.assert_allclose(g["future"][...], ref["future"][...], atol=1e-5)
        np.testing.assert_array_equal(g["route_mask"][...], ref["route_mask"][...])
        diff = np.abs(g["bev"][...].astype(int) - ref["bev"][...].astype(int))
        assert diff.max() <= 1 and (diff > 0).mean() < 0.001  # float32 transforms, intensity ×255 ÷255
    # the clicks read back through build-map
    for f in ("synth_hmi.csv", "synth.geojson", "synth.kml"):
        topotraj("build-map", synth_all / "clicks" / f, "-o", tmp_path / f"{f}.map.geojson")


def test_same_seed_same_bytes(synth_all, tmp_path):
    out = tmp_path / "again"
    topotraj("synth", "--out", out, "--format", "all", "--length-m", "160", "--seed", "1", "--keyframes")
    for rel in ("synth_ros2.mcap", "synth_ros1.bag", "clicks/synth_hmi.csv"):
        assert _digest(out / rel) == _digest(synth_all / rel), rel
    a = sorted((synth_all / "kitti").rglob("*.bin"))
    b = sorted((out / "kitti").rglob("*.bin"))
    assert [_digest(p) for p in a] == [_digest(p) for p in b]


def test_bad_synth_flags_are_one_line(tmp_path):
    p = topotraj("synth", "--out", tmp_path, "--format", "las", check=False)
    assert p.returncode != 0 and "--format" in p.stderr and "Traceback" not in p.stderr


def test_kitti_sim_recipe_on_one_sequence(tmp_path):
    shared = shared_path()
    topotraj(
        "synth", "kitti-sim", "--out", tmp_path / "k", "--shared", shared, "--sequences", "10", "--every", "8", "--all-frames"
    )
    manifest = json.loads((tmp_path / "k" / "kitti-sim.json").read_text())
    (entry,) = manifest["sequences"]
    assert entry["split"] == "test" and entry["map"].endswith("kitti_10_hmi.csv")
    assert entry["scans"] == len(range(0, 1224, 8))


def test_name_and_seed_name_the_drive_folder(tmp_path):
    from typer.testing import CliRunner

    from topotraj.cli.app import app
    from topotraj.toolkit.synth.synthesise import SynthRequest

    labels = {SynthRequest(out=tmp_path, name=n, seed=s).drive_label for n in ("synth", "town") for s in (0, 1)}
    assert labels == {"synth-0", "synth-1", "town-0", "town-1"}
    assert SynthRequest(out=tmp_path, drive=2).drive_label == 2  # the demo's numbered drives
    res = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "d"), "--name", "a/b", "--length-m", "50"])
    assert res.exit_code == 1 and "synth name 'a/b'" in res.output and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "d").exists()

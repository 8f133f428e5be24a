"""Batches of recordings: one bad recording fails alone, failed ingests leave only resumable partials, a killed
``--workers`` batch takes its workers with it, and label rasters are written a shard at a time."""

from __future__ import annotations

import os
import select
import shutil
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import zarr
from conftest import make_lidar_drive, terminal_signals
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.errors import InputFormatError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import IngestFailure, IngestOptions, IngestResult, ingest_many, ingest_recording, load_map
from topotraj.toolkit.labels.labelling import map_in_crs
from topotraj.toolkit.labels.rasters import heatmaps, route_mask, trajectory_mask
from topotraj.toolkit.labels.samples import LabelParams, build_labels
from topotraj.toolkit.relabel import relabel_store, stored_track
from topotraj.toolkit.shards.layout import SAMPLES_PER_SHARD, specs_by_name
from topotraj.toolkit.shards.store import ShardStore, begin_store, is_complete, partial_path, write_arrays
from topotraj.toolkit.shards.verify import verify_store
from topotraj.toolkit.synth.plain_drive import write_plain_drive

RASTER_BYTES_PER_SAMPLE = 300 * 400 + 75 * 100 + 10 * 75 * 100 * 2
"""route_mask + traj_mask + heatmap of one sample on the paper grid: 0.28 MB."""


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """Two plain drives (poses only), a file of random bytes named .mcap and an empty folder."""
    root = tmp_path_factory.mktemp("batch")
    g1, _ = write_plain_drive(root / "g1", seed=1, length_m=200, drive=1)
    g2, _ = write_plain_drive(root / "g2", seed=2, length_m=200, drive=2)
    bad = root / "random-bytes.mcap"
    bad.write_bytes(np.random.default_rng(0).bytes(5000))
    (root / "empty-folder").mkdir()
    return g1, bad, root / "empty-folder", g2


def test_unopenable_recordings_fail_alone_and_are_listed_one_line_each(drives, tmp_path):
    g1, bad, empty, g2 = drives
    res = CliRunner().invoke(app, ["ingest", str(g1), str(bad), str(empty), str(g2), "-o", str(tmp_path)])
    assert res.exit_code == 1
    assert is_complete(tmp_path / f"{g1.name}.zarr") and is_complete(tmp_path / f"{g2.name}.zarr")
    failed = [line for line in res.stderr.splitlines() if line.startswith("failed:")]
    assert len(failed) == 2, res.stderr
    assert "random-bytes.mcap" in failed[0] and "neither an MCAP file nor a ROS1 bag" in failed[0]
    assert "empty-folder" in failed[1] and "not a recording" in failed[1]
    assert res.stderr.strip().splitlines()[-1] == "error: 2 of 4 recording(s) failed (listed above); 2 ingested into " + str(
        tmp_path
    )
    assert "Traceback" not in res.output


@pytest.mark.parametrize("workers", [1, 2])
def test_a_batch_goes_on_past_bad_recordings_and_name_clashes(drives, tmp_path, workers):
    g1, bad, empty, g2 = drives
    out = ingest_many([g1, bad, g1, empty, g2], tmp_path, [None] * 5, IngestOptions(), workers=workers)
    assert [type(r) for r in out] == [IngestResult, IngestFailure, IngestFailure, IngestFailure, IngestResult]
    assert [r.source for r in out] == [str(p) for p in (g1, bad, g1, empty, g2)]
    assert "would both be stored as" in out[2].message and "different -o" in out[2].message
    assert all(verify_store(r.store) == [] for r in out if isinstance(r, IngestResult))


def _truncate(bin_path: Path) -> bytes:
    data = bin_path.read_bytes()
    bin_path.write_bytes(data[:-5])
    return data


def test_failure_before_any_bev_shard_leaves_no_partial(tmp_path):
    drive, clicks = make_lidar_drive(tmp_path / "rec", length_m=200)
    first = sorted((drive / "velodyne_points" / "data").glob("*.bin"))[0]
    data = _truncate(first)
    with pytest.raises(InputFormatError, match="not a multiple of 16"):
        ingest_recording(drive, tmp_path / "s", load_map(clicks))
    assert list((tmp_path / "s").iterdir()) == []  # no partial store, no lock file
    first.write_bytes(data)
    assert verify_store(ingest_recording(drive, tmp_path / "s", load_map(clicks)).store) == []


def test_failure_after_a_bev_shard_keeps_the_partial_and_says_so(tmp_path):
    drive, clicks = make_lidar_drive(tmp_path / "rec", length_m=300)
    topomap = load_map(clicks)
    fresh = ingest_recording(drive, tmp_path / "fresh", topomap)
    scan = int(ShardStore(fresh.store).read("keyframes/scan_index")[100])  # in the second 64-keyframe shard
    path = drive / "velodyne_points" / "data" / f"{scan:010d}.bin"
    data = _truncate(path)
    with pytest.raises(
        InputFormatError, match=r"not a multiple of 16.*the 64 keyframes of BEV rasterised so far are kept in .*\.zarr\.partial"
    ):
        ingest_recording(drive, tmp_path / "s", topomap)
    part = partial_path(tmp_path / "s" / fresh.store.name)
    assert zarr.open_group(str(part), mode="r").attrs["resume"]["bev_done"] == 64
    path.write_bytes(data)
    res = ingest_recording(drive, tmp_path / "s", topomap)
    assert res.stats["resumed_at_keyframe"] == 64 and not part.exists()
    np.testing.assert_array_equal(ShardStore(res.store).read("bev"), ShardStore(fresh.store).read("bev"))


def test_interrupt_while_labelling_leaves_no_partial(tmp_path):
    drive, clicks = write_plain_drive(tmp_path / "rec", seed=4, length_m=400)

    def interrupt(stage, done, total):
        if stage == "labels" and done >= 64:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ingest_recording(drive, tmp_path / "s", load_map(clicks), progress=interrupt)
    assert list((tmp_path / "s").iterdir()) == []


def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie nobody reaped has ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _still_running_after(pids: list[int], seconds: float) -> list[int]:
    """Wait up to ``seconds`` for every one of ``pids`` to end, woken by each end (a pidfd turns readable when
    its process exits, zombie or reaped), not by a timer; the pids still running then."""
    fds: dict[int, int] = {}
    for pid in pids:
        try:
            fds[os.pidfd_open(pid)] = pid
        except ProcessLookupError:  # ended already
            pass
    poller = select.poll()
    for fd in fds:
        poller.register(fd, select.POLLIN)
    deadline = time.monotonic() + seconds
    try:
        while len(fds) > 0 and (rest := deadline - time.monotonic()) > 0:
            for fd, _ in poller.poll(rest * 1000):
                poller.unregister(fd)
                os.close(fd)
                del fds[fd]
        return [pid for pid in fds.values() if _alive(pid)]
    finally:
        for fd in fds:
            os.close(fd)


def _bev_done(part: Path) -> int:
    try:
        return int(zarr.open_group(str(part), mode="r").attrs.get("resume", {}).get("bev_done", 0))
    except Exception:  # not there yet, or caught mid-write
        return 0


@pytest.fixture(scope="module")
def lidar_pair(tmp_path_factory):
    """Two LiDAR drives of ~450 keyframes each: a few seconds of BEV per worker."""
    root = tmp_path_factory.mktemp("pair")
    return [make_lidar_drive(root / f"r{i}", length_m=1000, seed=i, drive=9100 + i) for i in range(2)]


BATCH = """import sys
from pathlib import Path
from topotraj.toolkit.ingest import IngestOptions, ingest_many, load_map
d1, c1, d2, c2, out = sys.argv[1:]
ingest_many([Path(d1), Path(d2)], Path(out), [load_map(c1), load_map(c2)], IngestOptions(), workers=2)
"""
"""``ingest_many`` with 2 workers, without the CLI's imports (torch): the same pool, a quicker start."""


def _kill_batch(cmd: list[str], stores: list[Path], sig: signal.Signals, log: Path, bev_rows: int) -> None:
    """Run ``cmd``; once both stores are being written and one has ``bev_rows`` of BEV, send ``sig`` to it
    and assert that its children (the workers) end within 3 s."""
    with open(log, "w") as f:
        parent = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, preexec_fn=terminal_signals)
    parts = [partial_path(s) for s in stores]
    deadline = time.monotonic() + 120
    while not (all(p.exists() for p in parts) and max(map(_bev_done, parts)) >= bev_rows):
        assert parent.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.1)  # another process's progress on disk: nothing to wait on but a look now and then
    workers = _children(parent.pid)
    assert len(workers) >= 2
    os.kill(parent.pid, sig)
    left = _still_running_after(workers, 3)
    for w in left:
        os.kill(w, signal.SIGKILL)
    parent.wait(timeout=30)
    assert not left, "workers outlived the killed ingest by 3 s"


def test_sigkill_of_a_workers_ingest_ends_its_workers_and_a_rerun_completes(lidar_pair, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "topotraj.cli.app", "ingest", *(str(d) for d, _ in lidar_pair), "-o", str(out)]
    cmd += ["--workers", "2", *(a for _, c in lidar_pair for a in ("--map", str(c)))]
    stores = [out / f"{d.name}.zarr" for d, _ in lidar_pair]
    _kill_batch(cmd, stores, signal.SIGKILL, tmp_path / "log", bev_rows=64)  # one resumable partial
    assert all(partial_path(s).exists() for s in stores)
    rerun = ingest_many([d for d, _ in lidar_pair], out, [load_map(c) for _, c in lidar_pair], IngestOptions())
    assert all(isinstance(r, IngestResult) for r in rerun), rerun
    assert max(r.stats.get("resumed_at_keyframe", 0) for r in rerun) >= 64  # not lost to an orphan's lock or writes
    assert all(verify_store(s) == [] for s in stores)  # what topotraj inspect --verify reports
    assert not any(partial_path(s).exists() for s in stores)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_sigterm_or_sigint_of_a_workers_batch_ends_its_workers(lidar_pair, tmp_path, sig):
    (d1, c1), (d2, c2) = lidar_pair
    out = tmp_path / "out"
    cmd = [sys.executable, "-c", BATCH, str(d1), str(c1), str(d2), str(c2), str(out)]
    _kill_batch(cmd, [out / f"{d1.name}.zarr", out / f"{d2.name}.zarr"], sig, tmp_path / "log", bev_rows=0)


def reference_rasters(labels, grid, params) -> dict[str, np.ndarray]:
    """The label rasters as ingest drew them before they were streamed: every sample into whole arrays."""
    n, (th, tw) = len(labels), grid.scaled_shape(params.target_scale)
    out = {
        "route_mask": np.zeros((n, *grid.shape), np.uint8),
        "traj_mask": np.zeros((n, th, tw), np.uint8),
        "heatmap": np.zeros((n, params.num_future, th, tw), np.float16),
    }
    for i in range(n):
        out["route_mask"][i] = route_mask(labels.route_past[i], labels.route[i], grid, params.road_width_m)
        out["traj_mask"][i] = trajectory_mask(labels.past[i], labels.future[i], grid, params.road_width_m, params.target_scale)
        out["heatmap"][i] = heatmaps(labels.future[i], grid, params.target_scale)
    return out


def _chunk_files(store: Path, name: str) -> dict[str, bytes]:
    return {str(p.relative_to(store)): p.read_bytes() for p in sorted((store / name).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """A plain drive of ~270 samples (5 shards, the last one short), ingested with its map."""
    root = tmp_path_factory.mktemp("labelled")
    drive, clicks = write_plain_drive(root / "rec", seed=6, length_m=600)
    topomap = load_map(clicks)
    return ingest_recording(drive, root / "s", topomap), topomap


@pytest.mark.parametrize("relabel", [False, True], ids=["ingest", "label"])
def test_streamed_rasters_are_the_bytes_of_whole_array_writes(labelled, tmp_path, relabel):
    res, topomap = labelled
    path = res.store
    if relabel:
        path = tmp_path / res.store.name
        shutil.copytree(res.store, path)
        relabel_store(path, topomap, include_current=False)
    store = ShardStore(path)
    grid, params = BevGrid.from_dict(store.attrs["grid"]), LabelParams.from_dict(store.attrs["label_params"])
    track = stored_track(store)
    labels = build_labels(track, map_in_crs(topomap, track.crs), params)
    assert len(labels) == len(store) > 4 * SAMPLES_PER_SHARD and len(labels) % SAMPLES_PER_SHARD
    ref = reference_rasters(labels, grid, params)
    written = begin_store(tmp_path / "ref.zarr")
    write_arrays(written, specs_by_name(grid, params), ref)
    for name, expect in ref.items():
        np.testing.assert_array_equal(store.read(name), expect)
        assert _chunk_files(path, name) == _chunk_files(partial_path(tmp_path / "ref.zarr"), name), name


def test_peak_memory_of_labelling_does_not_grow_with_the_drive(labelled, tmp_path):
    res, topomap = labelled
    shard_bytes = SAMPLES_PER_SHARD * RASTER_BYTES_PER_SAMPLE
    assert res.samples * RASTER_BYTES_PER_SAMPLE > 2 * shard_bytes * 1.5  # a drive's rasters would not fit the bound
    tracemalloc.start()
    try:
        again = ingest_recording(res.source, tmp_path, topomap)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert again.samples == res.samples and peak < 2 * shard_bytes, f"{peak / 1e6:.0f} MB"


def test_interrupted_relabel_keeps_the_store_and_leaves_no_partial(labelled, tmp_path):
    res, topomap = labelled
    path = tmp_path / res.store.name
    shutil.copytree(res.store, path)

    def interrupt(stage, done, total):
        if stage == "labels" and done >= SAMPLES_PER_SHARD:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        relabel_store(path, topomap, include_current=False, progress=interrupt)
    assert not partial_path(path).exists() and verify_store(path) == []
    assert ShardStore(path).attrs["label_params"]["include_current"]  # the old labels, untouched

"""A fleet's recordings: stores on a real S3 server (moto's server mode on 127.0.0.1), the engines (one real
local Ray), a kill -9 mid-write resumed, two writers on one store, bad endpoints, buckets, credentials and
clusters in one line each."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import make_lidar_drive
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.errors import StoreError
from topotraj.toolkit.ingest import IngestFailure, IngestOptions, IngestResult, ingest_recording, load_map
from topotraj.toolkit.shards import remote
from topotraj.toolkit.shards.store import ShardStore, find_stores, store_lock
from topotraj.toolkit.shards.verify import verify_store

moto_server = pytest.importorskip("moto.server", reason="needs moto[server] (the test extras) for the local S3 server")
boto3 = pytest.importorskip("boto3", reason="moto[server] brings boto3")

CREDS = {"AWS_ACCESS_KEY_ID": "fleet", "AWS_SECRET_ACCESS_KEY": "fleet-secret", "AWS_REGION": "us-east-1"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def s3():
    """A real S3 server (moto) on 127.0.0.1 for this module; AWS_* point every client at it."""
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one log line per request otherwise
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=_free_port(), verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {**CREDS, "AWS_ENDPOINT_URL": f"http://{host}:{port}"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    yield env
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    server.stop()


def new_bucket(s3: dict) -> str:
    name = f"fleet-{uuid.uuid4().hex[:10]}"
    boto3.client("s3", endpoint_url=s3["AWS_ENDPOINT_URL"], region_name="us-east-1").create_bucket(Bucket=name)
    return name


def bucket_keys(s3: dict, bucket: str) -> list[str]:
    client = boto3.client("s3", endpoint_url=s3["AWS_ENDPOINT_URL"], region_name="us-east-1")
    return [o["Key"] for o in client.list_objects_v2(Bucket=bucket).get("Contents", [])]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def one_error_line(result, contains: str) -> None:
    assert result.exit_code == 1, (result.exception, result.stdout, result.stderr)
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and contains in errors[0], result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def same_arrays(a: ShardStore, b: ShardStore) -> None:
    assert a.names() == b.names()
    for name in a.names():
        assert np.array_equal(a.read(name), b.read(name), equal_nan=True), name


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """Two small LiDAR drives (~100 keyframes each: one full BEV shard and a part) with their clicks."""
    root = tmp_path_factory.mktemp("fleet")
    return [make_lidar_drive(root / f"rec{i}", length_m=200, seed=20 + i, points=300, drive=9300 + i) for i in range(2)]


@pytest.fixture(scope="module")
def on_s3(s3, drives, tmp_path_factory):
    """Drive 0 ingested through the CLI into s3://BUCKET/shards, and locally for comparison."""
    bucket = new_bucket(s3)
    drive, clicks = drives[0]
    result = invoke("ingest", drive, "-o", f"s3://{bucket}/shards", "--map", clicks)
    assert result.exit_code == 0, (result.exception, result.stderr)
    local = ingest_recording(drive, tmp_path_factory.mktemp("local"), load_map(clicks)).store
    return f"s3://{bucket}/shards", local, clicks


def test_ingest_to_s3_verifies_and_equals_a_local_ingest(on_s3):
    url, local, clicks = on_s3
    [store] = find_stores(url)
    assert str(store) == f"{url}/{local.name}"
    same_arrays(ShardStore(store), ShardStore(local))
    result = invoke("inspect", "--verify", url)
    assert result.exit_code == 0 and "every chunk of every array read back intact" in result.stdout, result.stdout
    assert verify_store(store) == []
    again = ingest_recording(Path(ShardStore(local).attrs["source"]["path"]), url, load_map(clicks))
    assert again.skipped  # idempotent: a complete remote store is not rewritten


def test_train_eval_and_predict_read_s3_through_the_cache(on_s3, tmp_path):
    url, local, clicks = on_s3
    cache = tmp_path / "cache"
    run = tmp_path / "run"
    sets = ["--set", "train.batch_size=16", "--set", "train.val_batch_size=32"]
    result = invoke("train", "--data", url, "--out", run, "--epochs", "1", "--cache-dir", cache, *sets)
    assert result.exit_code == 0, (result.exception, result.stderr)
    assert (run / "checkpoints" / "last.pt").is_file() and any(cache.rglob("bev/c/*/0/0/0"))
    result = invoke("eval", "--model", "const-vel", "--data", url, "--cache-dir", cache, "--report", tmp_path / "r.json")
    assert result.exit_code == 0, (result.exception, result.stderr)
    remote_report = json.loads((tmp_path / "r.json").read_text())
    invoke("eval", "--model", "const-vel", "--data", local, "--report", tmp_path / "l.json")
    local_report = json.loads((tmp_path / "l.json").read_text())
    assert remote_report["metrics"] == local_report["metrics"] and remote_report["samples"] == local_report["samples"] > 0
    out = tmp_path / "pred.csv"
    result = invoke("predict", f"{url}/{local.name}", "--model", "const-vel", "--map", clicks, "-o", out)
    assert result.exit_code == 0, (result.exception, result.stderr)
    assert len(out.read_text().splitlines()) > 100


def test_a_second_epoch_downloads_nothing(on_s3, tmp_path):
    from topotraj.models.data import TrajectoryDataset
    from topotraj.toolkit.shards.cache import STATS

    url, local, _ = on_s3
    loc = remote.RemotePath.parse(url).with_cache(str(tmp_path / "cache"), 10**9)
    ds = TrajectoryDataset([loc])
    first = [ds[i]["bev"].copy() for i in range(len(ds))]
    misses, hits = STATS["misses"], STATS["hits"]
    ds = TrajectoryDataset([loc])  # a new epoch, new handles: only the cache is kept
    second = [ds[i]["bev"] for i in range(len(ds))]
    assert STATS["misses"] == misses and STATS["hits"] > hits
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    ref = TrajectoryDataset([local])
    assert np.array_equal(ref[5]["bev"], second[5])


CHILD = """
import sys
from pathlib import Path
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
ingest_recording(Path(sys.argv[1]), sys.argv[2], load_map(Path(sys.argv[3])), IngestOptions())
"""


def _bev_done(url: str) -> int:
    raw = remote.read_bytes(remote.RemotePath.parse(url), "zarr.json")
    if raw is None:
        return 0
    resume = json.loads(raw).get("attributes", {}).get("resume") or {}
    return int(resume.get("bev_done", 0))


def test_kill_9_of_an_ingest_writing_to_s3_resumes(s3, drives, on_s3):
    drive, clicks = drives[0]
    bucket = new_bucket(s3)
    out = f"s3://{bucket}/shards"
    final = f"{out}/{drive.name}.zarr"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(drive), out, str(clicks)], env={**os.environ, **s3})
    deadline = time.monotonic() + 120
    while _bev_done(final) < 64 and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert _bev_done(final) >= 64, "the ingest ended before it had written a BEV shard"
    with pytest.raises(StoreError, match="incomplete"):
        ShardStore(final)  # no completion marker: not a store yet
    assert f"shards/{drive.name}.zarr.lock" in bucket_keys(s3, bucket)  # the dead writer's lease is left
    res = ingest_recording(drive, out, load_map(clicks))  # its process is gone: the lease is taken over at once
    assert res.stats["resumed_at_keyframe"] >= 64
    assert verify_store(res.store) == []
    same_arrays(ShardStore(res.store), ShardStore(on_s3[1]))
    assert f"shards/{drive.name}.zarr.lock" not in bucket_keys(s3, bucket)


def test_two_writers_of_one_remote_store(s3, drives):
    """The lease: of writers racing for it, exactly one wins; an ingest into a leased store stops at once."""
    drive, clicks = drives[1]
    bucket = new_bucket(s3)
    out = remote.RemotePath.parse(f"s3://{bucket}/shards")
    final = out / f"{drive.name}.zarr"
    outcomes: list[str] = []
    barrier = threading.Barrier(4)

    def writer() -> None:
        barrier.wait()
        try:
            with store_lock(final):
                outcomes.append("won")
                time.sleep(1.0)
        except StoreError:
            outcomes.append("refused")

    threads = [threading.Thread(target=writer) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(outcomes) == ["refused"] * 3 + ["won"]
    with store_lock(final):
        with pytest.raises(StoreError, match="another topotraj ingest"):
            ingest_recording(drive, out, load_map(clicks))
    assert bucket_keys(s3, bucket) == [f"shards/{drive.name}.zarr.lock"] or bucket_keys(s3, bucket) == []


@pytest.fixture
def strict_s3(tmp_path):
    """A second moto server that checks credentials (no unauthenticated action allowed, no user known)."""
    port = _free_port()
    env = {**os.environ, "INITIAL_NO_AUTH_ACTION_COUNT": "0"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.1)
    yield f"http://127.0.0.1:{port}"
    proc.terminate()
    proc.wait()


@pytest.mark.parametrize("case", ["unreachable", "missing-bucket", "wrong-credentials"])
def test_bad_object_storage_is_one_line(s3, drives, case, request):
    drive, clicks = drives[1]
    if case == "unreachable":
        args, says = ["--storage-option", f"endpoint=http://127.0.0.1:{_free_port()}"], "cannot be reached"
        url = "s3://fleet-nowhere/shards"
    elif case == "missing-bucket":
        args, says, url = [], "bucket fleet-missing does not exist", "s3://fleet-missing/shards"
    else:
        endpoint = request.getfixturevalue("strict_s3")
        args, says, url = ["--storage-option", f"endpoint={endpoint}"], "credentials were refused", "s3://fleet-any/shards"
    result = invoke("ingest", drive, "-o", url, "--map", clicks, *args)
    one_error_line(result, says)
    if case == "missing-bucket":
        names = [b["Name"] for b in boto3.client("s3", endpoint_url=s3["AWS_ENDPOINT_URL"]).list_buckets()["Buckets"]]
        assert "fleet-missing" not in names  # nothing made up, nothing half-written
    one_error_line(invoke("inspect", url, *args), says)


def upload(s3: dict, bucket: str, key: str, path: Path) -> str:
    boto3.client("s3", endpoint_url=s3["AWS_ENDPOINT_URL"], region_name="us-east-1").upload_file(str(path), bucket, key)
    return f"s3://{bucket}/{key}"


@pytest.fixture(scope="module")
def mcap_drive(tmp_path_factory):
    """A 20-frame ROS 2 MCAP (9 MB): NavSatFix + Imu, 4000-point scans and a 400 KB camera image per frame (a
    topic ingest does not read), in 64 KiB chunks, so each scan and each image ends a chunk of its own (as a
    real 2-4 MB scan does in 1 MiB chunks)."""
    from topotraj.toolkit.synth.plain_drive import write_plain_recording

    root = tmp_path_factory.mktemp("mcap")
    return write_plain_recording(root / "camdrive.mcap", seed=4, points=4000, camera_bytes=400_000, chunk_size=65536, frames=20)


def test_an_mcap_on_s3_is_ingested_through_ranged_reads_equal_to_a_local_ingest(s3, mcap_drive, tmp_path):
    from topotraj.toolkit.sources import remote_file

    mcap, clicks = mcap_drive
    bucket = new_bucket(s3)
    url = upload(s3, bucket, "raw/camdrive.mcap", mcap)
    remote_file._segments.__init__()  # nothing kept from earlier tests: every byte read is counted
    before = dict(remote_file.STATS)
    result = invoke("ingest", url, "-o", f"s3://{bucket}/shards", "--map", clicks)
    assert result.exit_code == 0, (result.exception, result.stderr)
    fetched = remote_file.STATS["bytes"] - before["bytes"]
    requests = remote_file.STATS["requests"] - before["requests"]
    size = mcap.stat().st_size
    # header, summary, message indexes, the first bytes of each image chunk, the scan chunks: ~28 % (2.6 of 9.2 MB)
    assert 0 < fetched < 0.4 * size and remote_file.STATS["staged_bytes"] == before["staged_bytes"], (fetched, size)
    print(f"ranged reads: {fetched} of {size} bytes ({fetched / size:.0%}) in {requests} requests")
    local = ingest_recording(mcap, tmp_path / "local", load_map(clicks)).store
    [store] = find_stores(f"s3://{bucket}/shards")
    same_arrays(ShardStore(store), ShardStore(local))
    attrs = ShardStore(store).attrs["source"]
    assert attrs["path"] == url and attrs["files"] == [
        {"path": url, "bytes": size, "etag": attrs["files"][0]["etag"]}
    ]  # an ETag, not a SHA-256 of a file that was never read whole
    assert invoke("inspect", "--verify", f"s3://{bucket}/shards").exit_code == 0
    again = invoke("ingest", url, "-o", f"s3://{bucket}/shards", "--map", clicks)
    assert again.exit_code == 0 and "skipped" in again.stdout  # idempotent: the complete store is not rewritten


def test_a_bag_on_s3_is_staged_to_a_local_copy_with_a_note(s3, tmp_path):
    from topotraj.toolkit.sources import remote_file
    from topotraj.toolkit.synth.plain_drive import write_plain_recording

    bag, clicks = write_plain_recording(tmp_path / "bagdrive.bag", seed=6, points=500, frames=30)
    bucket = new_bucket(s3)
    url = upload(s3, bucket, "raw/bagdrive.bag", bag)
    staged = remote_file.STATS["staged_bytes"]
    res = ingest_recording(url, tmp_path / "remote", load_map(clicks))
    assert remote_file.STATS["staged_bytes"] - staged == bag.stat().st_size
    local = ingest_recording(bag, tmp_path / "local", load_map(clicks))
    same_arrays(ShardStore(res.store), ShardStore(local.store))
    source = ShardStore(res.store).attrs["source"]
    assert "local temporary copy" in source["notes"]["staged"] and source["path"] == url
    assert [f["path"] for f in source["files"]] == [url]  # named by its URL, not the temporary copy


@pytest.mark.parametrize("what", ["missing-object", "missing-bucket"])
def test_a_missing_recording_on_s3_is_one_line(s3, tmp_path, what):
    bucket = new_bucket(s3) if what == "missing-object" else "fleet-no-such-bucket"
    url = f"s3://{bucket}/drives/none.mcap"
    result = invoke("ingest", url, "-o", tmp_path / "s")
    one_error_line(result, "1 of 1 recording(s) failed")  # as a missing file among many: it fails alone
    failed = [line for line in result.stderr.splitlines() if line.startswith("failed:")]
    assert len(failed) == 1 and url in failed[0], result.stderr
    assert ("does not exist" if what == "missing-object" else "bucket fleet-no-such-bucket does not exist") in failed[0]
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())


def test_a_ray_cluster_that_cannot_be_reached_is_one_line(drives, tmp_path):
    pytest.importorskip("ray", reason="needs ray (the test extras)")
    drive, clicks = drives[1]
    result = invoke("ingest", drive, "-o", tmp_path / "s", "--engine", "ray", "--ray-address", "auto", "--map", clicks)
    one_error_line(result, "cannot start or reach the Ray cluster at auto")
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())


def test_engine_ray_without_ray_says_how_to_install(drives, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets where Ray is not installed
    drive, _ = drives[1]
    result = invoke("ingest", drive, "-o", tmp_path / "s", "--engine", "ray")
    one_error_line(result, "pip install 'topotraj[ray]'")


def test_engines_agree(drives, tmp_path):
    """local and process (2 workers) ingest the same stores, array for array."""
    from topotraj.toolkit.engine import make_engine
    from topotraj.toolkit.ingest import ingest_many

    sources = [d for d, _ in drives]
    maps = [load_map(c) for _, c in drives]
    opts = IngestOptions(lidar=False)
    a = ingest_many(sources, tmp_path / "a", maps, opts, engine=make_engine("local"))
    b = ingest_many(sources, tmp_path / "b", maps, opts, engine=make_engine("process", workers=2))
    for x, y in zip(a, b):
        assert isinstance(x, IngestResult) and isinstance(y, IngestResult)
        same_arrays(ShardStore(x.store), ShardStore(y.store))


def _die_once_mid_bev(marker: str, source, out, topomap, options, sink):
    """Engine job: the ingest, whose first attempt SIGKILLs its own worker once its first BEV shard is written
    (the store records it) — a worker lost mid-write, which Ray must retry."""
    from topotraj.toolkit.ingest import _ingest_job
    from topotraj.toolkit.sources import open_recording

    first = not Path(marker).exists()
    Path(marker).touch()
    final = f"{out}/{open_recording(source).info.name}.zarr"

    def watch(*event):
        sink(*event)
        if first and event[1] == "bev" and event[2] >= 64:
            while _bev_done(final) < 64:  # the shard is written by a background thread
                time.sleep(0.02)
            os.kill(os.getpid(), signal.SIGKILL)

    return _ingest_job(source, out, topomap, options, watch)


def test_ray_smoke_retries_a_killed_worker_into_s3(s3, drives, on_s3, tmp_path):
    """The one test with a real local Ray (2 CPUs): a recording whose worker is killed mid-write is retried and
    resumes, a bad recording fails alone, the stores verify and equal a local ingest."""
    ray = pytest.importorskip("ray", reason="needs ray (the test extras)")
    from ray import cloudpickle

    from topotraj.toolkit.engine import Job
    from topotraj.toolkit.engine.ray_engine import RayEngine
    from topotraj.toolkit.ingest import _ingest_job, job_memory_bytes

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import this test module
    bucket = new_bucket(s3)
    out = remote.RemotePath.parse(f"s3://{bucket}/shards")
    (drive, clicks) = drives[0]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    opts = IngestOptions()
    jobs = [
        Job(
            _die_once_mid_bev, (str(tmp_path / "died"), drive, out, load_map(clicks), opts), str(drive), 1, job_memory_bytes(150)
        ),
        Job(_ingest_job, (bad, out, None, opts), str(bad), 1, job_memory_bytes(10)),
    ]
    events: list[tuple] = []
    done: list[int] = []
    results = RayEngine(num_cpus=2).run(jobs, lambda *e: events.append(e), lambda i, _: done.append(i))
    assert not ray.is_initialized()  # the run's own Ray is shut down
    good, failed = results
    assert isinstance(good, IngestResult) and good.stats["resumed_at_keyframe"] >= 64, good
    assert isinstance(failed, IngestFailure) and "bad.mcap" in failed.message
    assert sorted(done) == [0, 1] and any(e[1] == "bev" for e in events)
    assert (tmp_path / "died").exists() and verify_store(good.store) == []
    same_arrays(ShardStore(good.store), ShardStore(on_s3[1]))


@pytest.fixture(scope="module")
def pose_stores(drives, tmp_path_factory):
    """The two drives ingested without LiDAR (labelled), and a copy of the first with a corrupt chunk."""
    import shutil

    root = tmp_path_factory.mktemp("pose-stores")
    maps = [load_map(c) for _, c in drives]
    for (drive, _), topomap in zip(drives, maps):
        ingest_recording(drive, root / "ok", topomap, IngestOptions(lidar=False))
    bad = root / "with-bad"
    shutil.copytree(root / "ok", bad)
    first = sorted(bad.glob("*.zarr"))[0]
    chunk = next(p for p in sorted((first / "past" / "c").rglob("*")) if p.is_file())
    chunk.write_bytes(b"\0" * chunk.stat().st_size)  # fails its crc32c when read
    return root / "ok", bad, first.name, drives[0][1]


def test_eval_on_the_process_engine_equals_local_and_a_bad_store_fails_alone(pose_stores, tmp_path):
    ok, bad, bad_name, _ = pose_stores
    reports = []
    for engine, data in (("local", ok), ("process", ok), ("process", bad)):
        report = tmp_path / f"{engine}-{data.name}.json"
        result = invoke("eval", "--model", "const-vel", "--data", data, "--engine", engine, "--workers", "2", "--report", report)
        reports.append((result, json.loads(report.read_text())))
    (a, ra), (b, rb), (c, rc) = reports
    assert a.exit_code == 0 and b.exit_code == 0, (a.stderr, b.stderr)
    assert ra["metrics"] == rb["metrics"] and ra["samples"] == rb["samples"] > 0
    one_error_line(c, "1 of 2 store(s) failed")
    failed = [line for line in c.stderr.splitlines() if line.startswith("failed:")]
    assert len(failed) == 1 and bad_name in failed[0]
    assert [r["name"] for r in rc["recordings"]] == [r["name"] for r in ra["recordings"] if r["name"] + ".zarr" != bad_name]


def test_label_and_predict_over_many_stores_on_the_process_engine(pose_stores, tmp_path):
    import shutil

    ok, _, _, clicks = pose_stores
    first = sorted(ok.glob("*.zarr"))[0]  # labelled against ``clicks``: two copies of it, relabelled with it
    for engine in ("local", "process"):
        for name in (first.name, "copy.zarr"):
            shutil.copytree(first, tmp_path / engine / name)
        result = invoke("label", tmp_path / engine, "--map", clicks, "--engine", engine, "--workers", "2")
        assert result.exit_code == 0 and result.stdout.count("samples labelled") == 2, (result.stderr, result.stdout)
        result = invoke(
            "predict",
            tmp_path / engine,
            "--model",
            "const-vel",
            "-o",
            tmp_path / f"pred-{engine}",
            "--engine",
            engine,
            "--workers",
            "2",
        )
        assert result.exit_code == 0, (result.exception, result.stderr)
    for a, b in zip(sorted((tmp_path / "local").glob("*.zarr")), sorted((tmp_path / "process").glob("*.zarr"))):
        same_arrays(ShardStore(a), ShardStore(b))
    files = sorted(p.name for p in (tmp_path / "pred-local").iterdir())
    assert files == sorted([first.name.removesuffix(".zarr") + ".csv", "copy.csv"])
    for name in files:
        assert (tmp_path / "pred-local" / name).read_text() == (tmp_path / "pred-process" / name).read_text()
        assert len((tmp_path / "pred-local" / name).read_text().splitlines()) > 50

"""obstore against fsspec (s3fs) as zarr's remote store, and ingest to local disk against S3, on a local S3 server.

    .venv/bin/python bench/bench_object_store.py [--km 0.6] [--points 2000] [--rounds 3]

Starts moto's S3 server in a subprocess on 127.0.0.1, ingests one generated LiDAR drive locally, then in
``--rounds`` alternating rounds: copies that store's objects to the server through each zarr store
(``zarr.storage.ObjectStore`` over obstore; ``zarr.storage.FsspecStore`` over s3fs) and reads every array
back through each (whole-shard reads, as training does). Last, times one ingest of the drive to local
disk and one to ``s3://`` (obstore, topotraj's path). Prints MB/s and requests' wall time per store. Needs
the ``fsspec`` extra (s3fs) besides the test extras (moto[server]).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server() -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    for _ in range(300):
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.1)
    return proc, f"http://127.0.0.1:{port}"


def obstore_store(bucket: str, prefix: str, endpoint: str, read_only: bool):
    from obstore.store import S3Store
    from zarr.storage import ObjectStore

    s3 = S3Store(
        bucket,
        prefix=prefix,
        config={"endpoint": endpoint, "access_key_id": "x", "secret_access_key": "y", "region": "us-east-1"},
        client_options={"allow_http": True},
    )
    return ObjectStore(s3, read_only=read_only)


def fsspec_store(bucket: str, prefix: str, endpoint: str, read_only: bool):
    from zarr.storage import FsspecStore

    opts = {
        "key": "x",
        "secret": "y",
        "endpoint_url": endpoint,
        "client_kwargs": {"region_name": "us-east-1"},
        "asynchronous": True,
    }
    return FsspecStore.from_url(f"s3://{bucket}/{prefix}", storage_options=opts, read_only=read_only)


async def copy_store(local: Path, dst) -> int:
    """Every object of the local store ``local`` written through ``dst``; returns the bytes."""
    from zarr.core.buffer import default_buffer_prototype

    proto = default_buffer_prototype()
    files = [p for p in local.rglob("*") if p.is_file()]
    total = 0
    sem = asyncio.Semaphore(16)

    async def put(p: Path) -> None:
        nonlocal total
        data = p.read_bytes()
        total += len(data)
        async with sem:
            await dst.set(str(p.relative_to(local)), proto.buffer.from_bytes(data))

    await asyncio.gather(*(put(p) for p in files))
    return total


def read_all(store) -> int:
    """Every array of the group in ``store`` read whole, 64 rows at a time; returns the decoded bytes."""
    import zarr

    g = zarr.open_group(store=store, mode="r", zarr_format=3, use_consolidated=False)
    total = 0
    for _, arr in g.members(max_depth=None):
        if isinstance(arr, zarr.Array):
            n = arr.shape[0] if arr.ndim else 1
            for a in range(0, n, 64):
                total += (arr[a : a + 64] if arr.ndim else arr[...]).nbytes
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--km", type=float, default=0.6)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import boto3
    from conftest import make_lidar_drive
    from zarr.core.sync import sync

    from topotraj.toolkit.ingest import ingest_recording, load_map

    proc, endpoint = start_server()
    os.environ.update(
        AWS_ACCESS_KEY_ID="x", AWS_SECRET_ACCESS_KEY="y", AWS_REGION="us-east-1", AWS_ENDPOINT_URL=endpoint, AWS_ALLOW_HTTP="true"
    )
    try:
        s3 = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1")
        s3.create_bucket(Bucket="bench")
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            drive, clicks = make_lidar_drive(root / "rec", length_m=args.km * 1000, points=args.points)
            topomap = load_map(clicks)
            t0 = time.perf_counter()
            local = ingest_recording(drive, root / "local", topomap)
            t_local = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in local.store.rglob("*") if p.is_file())
            files = sum(1 for p in local.store.rglob("*") if p.is_file())
            print(
                f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}"
            )
            print(f"store: {local.samples} samples, {files} objects, {size / 1e6:.1f} MB")
            rows: dict[str, list[tuple[float, float]]] = {"obstore": [], "fsspec": [], "obstore+whole": []}

            def whole(bucket: str, prefix: str, endpoint: str, read_only: bool):
                """topotraj's read path: obstore, each object fetched whole once (shards.cache.CachedStore)."""
                from topotraj.toolkit.shards.cache import CachedStore
                from topotraj.toolkit.shards.remote import RemotePath

                inner = obstore_store(bucket, prefix, endpoint, read_only)
                return CachedStore(inner, RemotePath.parse(f"s3://{bucket}/{prefix}"), None) if read_only else inner

            for r in range(args.rounds):
                for name, make in (("obstore", obstore_store), ("fsspec", fsspec_store), ("obstore+whole", whole)):
                    prefix = f"{name}-{r}/x.zarr"
                    t0 = time.perf_counter()
                    sync(copy_store(local.store, make("bench", prefix, endpoint, False)))  # zarr's own event loop
                    w = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    read_all(make("bench", prefix, endpoint, True))
                    rd = time.perf_counter() - t0
                    rows[name].append((w, rd))
            for name, rs in rows.items():
                ws, rds = [w for w, _ in rs], [r for _, r in rs]
                print(
                    f"{name:13s} write {min(ws):.2f}–{max(ws):.2f} s ({size / 1e6 / min(ws):.1f} MB/s best), "
                    f"read {min(rds):.2f}–{max(rds):.2f} s ({size / 1e6 / min(rds):.1f} MB/s best)"
                )
            t0 = time.perf_counter()
            res = ingest_recording(drive, "s3://bench/ingest", topomap)
            t_s3 = time.perf_counter() - t0
            print(
                f"ingest: local disk {t_local:.1f} s ({res.samples / t_local:.1f} samples/s), s3:// {t_s3:.1f} s ({res.samples / t_s3:.1f} samples/s)"
            )
    finally:
        proc.terminate()
        proc.wait()


if __name__ == "__main__":
    main()

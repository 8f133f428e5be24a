"""What the per-chunk crc32c costs: write and read a store's BEV with and without the checksum.

    .venv/bin/python bench/bench_store.py --store shards/X.zarr [--rounds 3]

Copies the ``bev`` array of a LiDAR store (real or synthetic) into two scratch arrays laid out as ingest
lays them out (64-keyframe shards, one chunk per keyframe, Blosc zstd 3), one with the crc32c codec
after Blosc, as topotraj writes every chunk now, and one without; then times writing and reading each
(best of ``--rounds``) on one thread and prints ms per keyframe and the size on disk.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

from topotraj.toolkit.shards.layout import SAMPLES_PER_SHARD
from topotraj.toolkit.shards.store import WRITE_CONFIG, ShardStore, compressor, compressors


def _write(path: Path, bev: np.ndarray, checked: bool) -> float:
    shutil.rmtree(path, ignore_errors=True)
    t0 = time.perf_counter()
    arr = zarr.create_array(
        str(path),
        shape=bev.shape,
        dtype=bev.dtype,
        chunks=(1, *bev.shape[1:]),
        shards=(min(SAMPLES_PER_SHARD, len(bev)), *bev.shape[1:]),
        compressors=compressors("uint8") if checked else compressor("uint8"),
        fill_value=0,
        config=WRITE_CONFIG,
    )
    for a in range(0, len(bev), SAMPLES_PER_SHARD):
        arr[a : a + SAMPLES_PER_SHARD] = bev[a : a + SAMPLES_PER_SHARD]
    return time.perf_counter() - t0


def _read(path: Path) -> float:
    arr = zarr.open_array(str(path), mode="r")
    t0 = time.perf_counter()
    for a in range(0, arr.shape[0], SAMPLES_PER_SHARD):
        np.asarray(arr[a : a + SAMPLES_PER_SHARD])
    return time.perf_counter() - t0


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True, type=Path)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    zarr.config.set({"threading.max_workers": 1})
    bev = np.asarray(ShardStore(args.store).read("bev"))
    print(
        f"{args.store}: {len(bev)} keyframes of {bev.shape[1:]} uint8; {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for checked in (False, True):
            path = Path(tmp) / ("crc" if checked else "plain")
            w = min(_write(path, bev, checked) for _ in range(args.rounds))
            r = min(_read(path) for _ in range(args.rounds))
            label = "blosc + crc32c" if checked else "blosc        "
            n = len(bev)
            print(
                f"{label}  write {1e3 * w / n:6.3f} ms/keyframe  read {1e3 * r / n:6.3f} ms/keyframe  {_size(path) / n / 1e3:7.1f} KB/keyframe"
            )


if __name__ == "__main__":
    main()

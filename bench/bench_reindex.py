"""What ``--salvage`` costs on a ROS1 bag that was never closed: rebuilding its index from its chunks.

    .venv/bin/python bench/bench_reindex.py [--frames 300]

Writes a kitti2bag-layout bag (lz4 chunks, rosbags' writer) of a generated drive whose Velodyne scans are the real
124k-point KITTI scans of ../shared/data/realdata (cycled), makes the copy ``rosbag record`` leaves when it is
killed (``index_pos = 0``, no index), then times ``rebuild_index`` on it against one rosbags read of every message
of the intact bag. Prints MB/s of the original, messages/s, and the size of the rebuilt (uncompressed) copy.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import struct
import time
from pathlib import Path

from bench_ingest import real_scans  # bench/ is on sys.path when a script in it runs

from topotraj.toolkit.sources.kitti import KittiRawDrive
from topotraj.toolkit.sources.ros.bag1_index import rebuild_index
from topotraj.toolkit.synth.plain_drive import write_plain_drive
from topotraj.toolkit.synth.ros_writers import SensorScan, write_bag


def unclosed(full: Path, out: Path) -> Path:
    """``full`` with ``index_pos = 0`` and its index cut off, as a killed ``rosbag record`` leaves it."""
    data = bytearray(full.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    (index_pos,) = struct.unpack_from("<Q", data, at)
    data[at : at + 8] = bytes(8)
    out.write_bytes(bytes(data[:index_pos]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="approximate LiDAR frames in the bag")
    ap.add_argument("--root", type=Path, default=Path("/tmp/topotraj-bench-reindex"))
    args = ap.parse_args()
    shutil.rmtree(args.root, ignore_errors=True)
    drive, _ = write_plain_drive(args.root / "drive", seed=0, length_m=args.frames * 0.9, drive=9100)
    track = KittiRawDrive(drive).pose_track()
    scans = real_scans()
    full = write_bag(args.root / "full.bag", track, (SensorScan(int(t), scans[k % len(scans)]) for k, t in enumerate(track.t_ns)))
    cut = unclosed(full, args.root / "killed.bag.active")

    from rosbags.rosbag1 import Reader

    t0 = time.perf_counter()
    with Reader(full) as r:
        n_read = sum(1 for _ in r.messages())
    read_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = rebuild_index(cut, args.root / "rebuilt.bag")
    rebuild_s = time.perf_counter() - t0
    mb = cut.stat().st_size / 1e6
    print(f"bag: {len(track)} LiDAR frames, {n_read} messages, {mb:.0f} MB (lz4), index cut off")
    print(f"rosbags reading every message of the intact bag: {read_s:.1f} s ({mb / read_s:.0f} MB/s)")
    print(
        f"rebuild_index: {res.messages} messages kept in {rebuild_s:.1f} s = {mb / rebuild_s:.0f} MB/s of the original, "
        f"{res.messages / rebuild_s:.0f} messages/s; rebuilt copy {res.path.stat().st_size / 1e6:.0f} MB (uncompressed)"
    )
    print(f"machine: {platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}")
    shutil.rmtree(args.root, ignore_errors=True)


if __name__ == "__main__":
    main()

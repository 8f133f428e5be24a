"""Peak memory of reading recordings whose chunks are decompression bombs (512 MiB of zeros behind a few KB).

    .venv/bin/python bench/bench_ros_bombs.py [--root /tmp/topotraj-bench-bombs]

Writes the files tests/test_ros_bounds.py builds (zstd MCAP indexed and not, declaring the bomb's size or
only their records; bz2 and lz4 ROS1 bags without an index, read with --salvage, and with their index, read
by rosbags; ROS 2 bags in zstd message and file compression mode, declaring the bomb's size or nothing, and
one with zstd MCAP storage chunks), reads each whole in a fresh process after a good recording of the same
kind, and prints how far the process's peak RSS rose above that good read, the bytes the read left in
TMPDIR at its largest (a ROS 2 bag in file mode is decompressed there) and what the reader said.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_ros_bounds import (  # noqa: E402
    bomb_mcap,
    drive,
    peak_reading,
    ros1_bomb,
    ros1_drive,
    ros2_file_bomb,
    ros2_mcap_storage_bomb,
    ros2_message_bomb,
)
from test_ros_sources import write_mcap_ros2, write_ros1_bag, write_ros2_bag  # noqa: E402


def size_of(path: Path) -> int:
    """Bytes of a file, or of the files under a folder."""
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def largest_tmp(folder: Path, stop: threading.Event, out: list[int]) -> None:
    """Poll the bytes under ``folder`` every 20 ms until ``stop``; the largest seen in ``out[0]``."""
    while not stop.is_set():
        try:
            out[0] = max(out[0], size_of(folder))
        except OSError:  # a file removed while walked
            pass
        time.sleep(0.02)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", type=Path, default=Path("/tmp/topotraj-bench-bombs"))
    root = ap.parse_args().root
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    mp = pytest.MonkeyPatch()
    good_mcap, good_bag = write_mcap_ros2(root / "good.mcap", drive()), write_ros1_bag(root / "good.bag", ros1_drive())
    cases = [
        (good_mcap, bomb_mcap(root / f"{i}-{d}.mcap", mp, declared=d, index=i))
        for i in ("all", "none")
        for d in ("all", "records")
    ]
    cases += [(good_bag, ros1_bomb(root / f"{c}-{d}.bag", c, declared=d)) for c in ("bz2", "lz4") for d in ("all", "records")]
    cases += [(good_bag, ros1_bomb(root / f"{c}-records-closed.bag", c, declared="records", closed=True)) for c in ("bz2", "lz4")]
    good_ros2 = write_ros2_bag(root / "good-ros2", drive())
    cases += [(good_ros2, ros2_message_bomb(root / f"message-{d}", declared=d == "declared")) for d in ("declared", "unsized")]
    cases += [(good_ros2, ros2_file_bomb(root / f"file-{d}", declared=d == "declared")) for d in ("declared", "unsized")]
    cases += [(good_ros2, ros2_mcap_storage_bomb(root / "mcap-split", mp))]
    tmp = root / "tmp"
    tmp.mkdir()
    os.environ["TMPDIR"] = str(tmp)  # the reading processes' temporary files, measured
    print(f"{'file':<24} {'bytes':>9} {'peak RSS rise':>14} {'TMPDIR peak':>12}  reader")
    for good, bomb in cases:
        stop, seen = threading.Event(), [0]
        poll = threading.Thread(target=largest_tmp, args=(tmp, stop, seen))
        poll.start()
        try:
            got = peak_reading(good, bomb)
        except subprocess.TimeoutExpired:
            print(f"{bomb.name:<24} {size_of(bomb):>9} {'?':>14}  still reading after 120 s")
            continue
        finally:
            stop.set()
            poll.join()
        rise = (got["peak"] - got["baseline"]) / 2**20
        said = got[str(bomb)].removeprefix(f"{bomb}").removeprefix(": ")[:110]
        print(f"{bomb.name:<24} {size_of(bomb):>9} {rise:>10.0f} MiB {seen[0] / 2**20:>8.0f} MiB  {said}")


if __name__ == "__main__":
    main()

"""Peak memory of reading recordings whose chunks are decompression bombs (512 MiB of zeros behind a few KB).

    .venv/bin/python bench/bench_ros_bombs.py [--root /tmp/topotraj-bench-bombs]

Writes the files tests/test_ros_bounds.py builds (zstd MCAP indexed and not, declaring the bomb's size or
only their records; bz2 and lz4 ROS1 bags without an index, read with --salvage), reads each whole in a fresh
process after a good recording of the same kind, and prints how far the process's peak RSS rose above that
good read and what the reader said.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_ros_bounds import bomb_mcap, drive, peak_reading, ros1_bomb, ros1_drive  # noqa: E402
from test_ros_sources import write_mcap_ros2, write_ros1_bag  # noqa: E402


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
    print(f"{'file':<20} {'bytes':>9} {'peak RSS rise':>14}  reader")
    for good, bomb in cases:
        try:
            got = peak_reading(good, bomb)
        except subprocess.TimeoutExpired:
            print(f"{bomb.name:<20} {bomb.stat().st_size:>9} {'?':>14}  still reading after 120 s")
            continue
        rise = (got["peak"] - got["baseline"]) / 2**20
        said = got[str(bomb)].removeprefix(f"{bomb}: ")[:110]
        print(f"{bomb.name:<20} {bomb.stat().st_size:>9} {rise:>10.0f} MiB  {said}")


if __name__ == "__main__":
    main()

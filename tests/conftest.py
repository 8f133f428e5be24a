"""Shared test fixtures: where the read-only real data lives, and skipping cleanly when it is absent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

PROJECT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT.parent / "shared" / "data"


def shared_path(*parts: str) -> Path:
    """Path under ``../shared/data``; skips the calling test with a reason when it is not there."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"needs ../shared/data/{'/'.join(parts)} (the project's shared real data), which is absent")
    return p


@pytest.fixture
def shared_data() -> Path:
    return shared_path()


def make_lidar_drive(root: Path, length_m: float = 400.0, seed: int = 5, points: int = 2000, drive: int = 9000):
    """A KITTI raw drive with OXTS (plain generated geometry) and uniform random Velodyne scans.

    The scans carry no scene; they exercise the real file formats and the BEV path. Returns
    (drive folder, clicks CSV).
    """
    from topotraj.toolkit.synth.plain_drive import write_plain_drive

    drive, clicks = write_plain_drive(root, seed=seed, length_m=length_m, drive=drive)
    rng = np.random.default_rng(seed)
    n = len(list((drive / "oxts" / "data").glob("*.txt")))
    (drive / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        pts = rng.uniform([-40, -40, -3.5, 0], [40, 40, 2, 1], size=(points, 4)).astype("<f4")
        pts.tofile(drive / "velodyne_points" / "data" / f"{i:010d}.bin")
    return drive, clicks

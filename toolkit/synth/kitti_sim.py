"""The ``kitti-sim`` recipe: synthetic LiDAR for the seven shared KITTI drives, along their real OXTS
tracks, paired with their real hand-clicked maps — the benchmark dataset (train 00/02/05/07, test 08/09/10)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Callable

from ..errors import SourceError
from ..files import atomic_write_text
from ..sources.kitti import ODOMETRY_TO_RAW, KittiRawDrive
from .recording import write_synthetic_kitti
from .world import world_from_track

SEQUENCES = ODOMETRY_TO_RAW  # the shared drives

SPLITS = {"train": ["00", "02", "05", "07"], "test": ["08", "09", "10"]}


def write_kitti_sim(
    out: Path | str,
    shared: Path | str,
    sequences: list[str],
    keyframes_only: bool = True,
    every: int = 1,
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Render each sequence's drive into ``out/<date>/<drive>_sync`` (same names as the real drives) and
    write ``out/kitti-sim.json`` listing drive, map and split per sequence. Finished drives are kept on a
    rerun (the manifest records them), so an interrupted recipe resumes."""
    out, shared = Path(out), Path(shared)
    manifest_path = out / "kitti-sim.json"
    done = {s["sequence"]: s for s in json.loads(manifest_path.read_text())["sequences"]} if manifest_path.exists() else {}
    entries = []
    for seq in sequences:
        if seq not in SEQUENCES:
            raise SourceError(f"sequence {seq!r} is not one of the shared drives ({', '.join(SEQUENCES)})")
        real = shared / "kitti-oxts" / SEQUENCES[seq]
        hmi = shared / "kitti-topometric" / f"kitti_{seq}_hmi.csv"
        if not real.is_dir() or not hmi.is_file():
            raise SourceError(
                f"{real} or {hmi} is missing; pass --shared with the folder that holds kitti-oxts/ and kitti-topometric/"
            )
        target = out / SEQUENCES[seq]
        if seq in done and target.is_dir():
            entries.append(done[seq])
            continue
        track = KittiRawDrive(real).pose_track()
        world = world_from_track(track, "urban", seed)
        drive_no = int(real.name.split("_drive_")[1][:4])
        tmp = out / ".partial"
        shutil.rmtree(tmp, ignore_errors=True)

        def tick(d: int, t: int, seq=seq) -> None:
            if progress is not None:
                progress(f"{seq} render", d, t)

        folder = write_synthetic_kitti(
            tmp, world, track, every=every, keyframes_only=keyframes_only, drive=drive_no, progress=tick
        )
        target.parent.mkdir(parents=True, exist_ok=True)
        for calib in folder.parent.glob("calib_*.txt"):
            shutil.copy2(calib, target.parent / calib.name)
        shutil.rmtree(target, ignore_errors=True)
        folder.rename(target)
        shutil.rmtree(tmp, ignore_errors=True)
        scans = len(list((target / "velodyne_points" / "data").glob("*.bin")))
        split = next(k for k, v in SPLITS.items() if seq in v)
        entries.append({"sequence": seq, "split": split, "drive": str(target), "map": str(hmi.resolve()), "scans": scans})
        atomic_write_text(manifest_path, json.dumps({"seed": seed, "sequences": entries}, indent=2) + "\n")
    manifest = {"seed": seed, "sequences": entries}
    atomic_write_text(manifest_path, json.dumps(manifest, indent=2) + "\n")
    return manifest

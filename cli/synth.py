"""``topotraj synth``: write realistic synthetic recordings and their clicked maps."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Literal, Optional, cast

import typer
from rich.markup import escape

from ._common import console, fail, positive, user_errors
from .progress import stage_bars

if TYPE_CHECKING:  # the renderer (numpy, zarr, the writers) is imported by the commands
    from topotraj.toolkit.synth.synthesise import Format

synth_app = typer.Typer(
    help="Write synthetic recordings (KITTI raw, MCAP, ROS1 bag) with a ray-cast LiDAR, plus noisy clicked maps.",
    invoke_without_command=True,
    no_args_is_help=False,
)


@synth_app.callback()
@user_errors
def synth_command(
    ctx: typer.Context,
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder."),
    fmt: str = typer.Option("kitti", "--format", help="kitti | mcap | bag | all (comma-separated also works)."),
    env: str = typer.Option("urban", "--env", help="urban (HDL-64E, streets) | rural (Pandar64, unpaved tracks)."),
    from_drive: Optional[Path] = typer.Option(
        None, "--from-drive", help="Lay the world under this recording's real pose track (e.g. a KITTI OXTS drive)."
    ),
    length_m: float = typer.Option(
        600.0, "--length-m", callback=positive, help="Length of the generated drive in metres (without --from-drive)."
    ),
    seed: int = typer.Option(
        0, "--seed", min=0, help="Seed of the world, drive, sensor noise and clicks: same seed, same bytes."
    ),
    every: int = typer.Option(1, "--every", help="Synthesise LiDAR only for every k-th frame."),
    keyframes: bool = typer.Option(False, "--keyframes", help="Synthesise LiDAR only for the ≥ 2 m keyframes."),
    name: str = typer.Option(
        "synth",
        "--name",
        help="Names the files: <name>_ros2.mcap, clicks/<name>_hmi.csv, kitti/<date>/<date>_drive_<name>-<seed>_sync.",
    ),
) -> None:
    """Render one recording (see also: topotraj synth kitti-sim)."""
    if ctx.invoked_subcommand is not None:
        return
    if out is None:
        fail("--out is required: the folder the recording is written to")
    from topotraj.toolkit.synth.synthesise import FORMATS, SynthRequest, synthesise

    names = FORMATS if fmt == "all" else tuple(f.strip() for f in fmt.split(",") if f.strip())
    bad = [f for f in names if f not in FORMATS]
    if bad or not names:
        fail(f"--format {fmt!r}: choose kitti, mcap, bag or all")
    formats = cast("tuple[Format, ...]", names)  # every name checked against FORMATS above
    if env not in ("urban", "rural"):
        fail(f"--env {env!r}: choose urban or rural")
    if every < 1:
        fail(f"--every must be at least 1 (got {every})")
    req = SynthRequest(
        out=out,
        formats=formats,
        env=cast(Literal["urban", "rural"], env),  # checked above
        from_drive=from_drive,
        length_m=length_m,
        seed=seed,
        every=every,
        keyframes_only=keyframes,
        name=name,
    )
    with stage_bars("synth") as progress:
        paths = synthesise(req, progress)
    for key, path in paths.items():
        console.print(f"{key:>8}: {escape(str(path))}")
    console.print(
        f"next: topotraj ingest {escape(str(paths.get('kitti') or paths.get('mcap') or paths.get('bag')))} "
        f"--map {escape(str(paths['hmi_csv']))} -o shards/"
    )


@synth_app.command("kitti-sim", epilog="\b\nExample:\n  topotraj synth kitti-sim --out kitti-sim/ --sequences 08,09,10")
@user_errors
def kitti_sim_command(
    out: Path = typer.Option(..., "--out", help="Output folder (a KITTI raw root: <date>/<drive>_sync)."),
    shared: Path = typer.Option(Path("../shared/data"), "--shared", help="Folder holding kitti-oxts/ and kitti-topometric/."),
    sequences: str = typer.Option("00,02,05,07,08,09,10", "--sequences", help="KITTI odometry sequences to render."),
    every: int = typer.Option(1, "--every", min=1, help="With --all-frames: every k-th frame."),
    all_frames: bool = typer.Option(False, "--all-frames", help="Render every frame, not only the keyframes."),
    seed: int = typer.Option(0, "--seed", min=0, help="World seed."),
) -> None:
    """LiDAR for the seven shared KITTI drives along their real OXTS, next to their real clicked maps."""
    from topotraj.toolkit.synth.kitti_sim import write_kitti_sim

    seqs = [s.strip() for s in sequences.split(",") if s.strip()]
    with stage_bars("kitti-sim") as progress:
        manifest = write_kitti_sim(out, shared, seqs, keyframes_only=not all_frames, every=every, seed=seed, progress=progress)
    console.print(f"wrote {len(manifest['sequences'])} drives; manifest: {escape(str(out / 'kitti-sim.json'))}")
    for s in manifest["sequences"]:
        console.print(f"  {s['sequence']}: {escape(s['drive'])}  map {escape(s['map'])}  ({s['scans']} scans)")

"""The ``topotraj`` command line: one Typer app, thin commands that call toolkit/models.

Start-up stays light: the command modules import typer and rich only; torch, zarr, matplotlib, cv2,
pyproj, mcap… are imported inside the command that needs them (tests/test_cli_startup.py checks it,
bench/bench_cli_startup.py measures it). Every command's help ends with an example (its epilog).
"""

from __future__ import annotations

from typing import Optional

import typer

app = typer.Typer(
    name="topotraj",
    help="LiDAR + topometric-map trajectory prediction: build maps, ingest recordings, train, evaluate, predict, synthesise.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
    epilog="\b\nExample: the whole pipeline on CPU (synthesise, build-map, ingest, train, eval):\n  topotraj demo --out demo-output",
)


def _version(value: bool) -> None:
    if value:
        from topotraj.toolkit.version import TOOL_VERSION  # importlib.metadata: here, not at every start

        typer.echo(f"topotraj {TOOL_VERSION}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Optional[bool] = typer.Option(
        None, "--version", "-V", callback=_version, is_eager=True, help="Print the topotraj version and exit."
    ),
) -> None:
    """LiDAR + topometric-map trajectory prediction: build maps, ingest recordings, train, evaluate, predict, synthesise."""


# Commands are registered explicitly so the imports show what the CLI depends on.
from topotraj.cli._common import examples  # noqa: E402
from topotraj.cli.build_map import build_map_command  # noqa: E402
from topotraj.cli.click_cmd import click_command  # noqa: E402
from topotraj.cli.demo import demo_command  # noqa: E402
from topotraj.cli.evaluate import eval_command  # noqa: E402
from topotraj.cli.ingest import ingest_command, label_command  # noqa: E402
from topotraj.cli.inspect_cmd import inspect_command  # noqa: E402
from topotraj.cli.predict import predict_command  # noqa: E402
from topotraj.cli.synth import synth_app  # noqa: E402
from topotraj.cli.track import track_command  # noqa: E402
from topotraj.cli.train import train_command, train_epilog  # noqa: E402

app.command("build-map", epilog=examples("topotraj build-map clicks.csv -o map.geojson --spacing 2"))(build_map_command)
app.command(
    "ingest",
    epilog=examples(
        "topotraj ingest 2011_09_30/2011_09_30_drive_0034_sync --map map.geojson -o shards/",
        "topotraj ingest drive.mcap other.bag --map map.geojson -o shards/ --workers 2",
    ),
)(ingest_command)
app.command("label", epilog=examples("topotraj label shards/ --map new-map.geojson"))(label_command)
app.command("train", epilog=train_epilog())(train_command)
app.command(
    "eval",
    epilog=examples(
        "topotraj eval --model runs/lite --model const-vel --data test_shards/ --perturb 0,1,2,3 --report eval.json",
    ),
)(eval_command)
app.command(
    "predict",
    epilog=examples("topotraj predict drive.mcap --model runs/lite --map map.geojson -o predictions.csv --export-mcap p.mcap"),
)(predict_command)
app.command("inspect", epilog=examples("topotraj inspect shards/ --verify", "topotraj inspect drive.mcap"))(inspect_command)
app.command("demo", epilog=examples("topotraj demo --out demo-output --epochs 16"))(demo_command)
app.command(
    "track", epilog=examples("topotraj track drive.mcap -o track.gpx", "topotraj track shards/drive.zarr -o track.geojson")
)(track_command)
app.command(
    "click", epilog=examples("topotraj click shards/drive.zarr -o map.geojson", "topotraj click drive.mcap --map map.geojson")
)(click_command)
app.add_typer(
    synth_app,
    name="synth",
    epilog=examples(
        "topotraj synth --out d --format all --length-m 600 --seed 1 --name town1",
        "topotraj synth kitti-sim --out kitti-sim/",
    ),
)


def main() -> None:
    app()


if __name__ == "__main__":
    main()

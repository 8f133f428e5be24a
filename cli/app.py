"""The ``topotraj`` command line: one Typer app, thin commands that call toolkit/models."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="topotraj",
    help="LiDAR + topometric-map trajectory prediction: build maps, ingest recordings, train, evaluate, predict, synthesise.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Commands are registered explicitly so the imports show what the CLI depends on.
from topotraj.cli.build_map import build_map_command  # noqa: E402
from topotraj.cli.click_cmd import click_command  # noqa: E402
from topotraj.cli.demo import demo_command  # noqa: E402
from topotraj.cli.evaluate import eval_command  # noqa: E402
from topotraj.cli.ingest import ingest_command, label_command  # noqa: E402
from topotraj.cli.inspect_cmd import inspect_command  # noqa: E402
from topotraj.cli.predict import predict_command  # noqa: E402
from topotraj.cli.synth import synth_app  # noqa: E402
from topotraj.cli.track import track_command  # noqa: E402
from topotraj.cli.train import train_command  # noqa: E402

app.command("build-map")(build_map_command)
app.command("ingest")(ingest_command)
app.command("label")(label_command)
app.command("train")(train_command)
app.command("eval")(eval_command)
app.command("predict")(predict_command)
app.command("inspect")(inspect_command)
app.command("demo")(demo_command)
app.command("track")(track_command)
app.command("click")(click_command)
app.add_typer(synth_app, name="synth")


def main() -> None:
    app()


if __name__ == "__main__":
    main()

"""The ``topotraj`` command line: one Typer app, thin commands that call toolkit/models."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="topotraj",
    help="LiDAR + topometric-map trajectory prediction: ingest recordings, build maps, train, evaluate.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Commands are registered explicitly so the imports show what the CLI depends on.


def main() -> None:
    app()


if __name__ == "__main__":
    main()

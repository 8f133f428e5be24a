"""What every command shares: turning topotraj errors into one clear line and a non-zero exit."""

from __future__ import annotations

import functools
import math
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, NoReturn, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from topotraj.toolkit.errors import TopotrajError, output_error
from topotraj.toolkit.files import WRITE_ERRNOS
from topotraj.toolkit.shards.remote import RemotePath

# Tables stay readable when output goes to a file or a CI log (rich would fall back to 80 columns).
_WIDTH = None if sys.stdout.isatty() else 140
console = Console(width=_WIDTH)
err_console = Console(stderr=True, width=_WIDTH)

F = TypeVar("F", bound=Callable)


def examples(*lines: str) -> str:
    """A command's epilog: ``Examples:`` and one command a line (click's ``\\b`` keeps the paragraph unwrapped)."""
    return "\b\nExamples:\n" + "\n".join(f"  {line}" for line in lines)


def positive(value: float | None) -> float | None:
    """Option callback: a finite number > 0 (None passes: the option was not given)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"must be a positive finite number (got {value:g})")
    return value


def finite(value: float | None) -> float | None:
    """Option callback: a finite number (None passes)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"must be a finite number (got {value:g})")
    return value


def fail(message: str, code: int = 1) -> NoReturn:
    """Print ``message`` as one line on stderr and exit with ``code``."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def require_paths(paths: Iterable[Path | RemotePath], what: str) -> None:
    """Refuse the first local path that does not exist, in one line naming it and ``what`` it should be — before a
    command imports its libraries, so a mistyped path is refused at once. A location on object storage
    (``s3://``, ``gs://``, ``az://``: a :class:`RemotePath`) is not checked here; its reader refuses a missing one."""
    for p in paths:
        if isinstance(p, Path) and not p.exists():
            fail(f"{p} does not exist; pass {what}")


def user_errors(fn: F) -> F:
    """Decorator for command functions: a :class:`TopotrajError` becomes one line, not a traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except TopotrajError as e:
            fail(str(e))
        except OSError as e:  # a writer that does not name its file yet: still one line, not a traceback
            if e.errno not in WRITE_ERRNOS:
                raise
            fail(str(output_error(e.filename or "an output", e)))
        except KeyboardInterrupt:
            err_console.print("interrupted; rerun the same command to resume", highlight=False)
            sys.exit(130)

    return wrapper  # type: ignore[return-value]


IMAGE_CHOICES = ("png", "jpeg")
"""``--image`` of eval/predict's MCAP export: encodings of ``toolkit.export.foxglove.IMAGE_FORMATS`` that Foxglove's
Image panel shows (written out so the CLI need not import the exporter to check the flag)."""


def store_samples(store: Any) -> tuple[str, dict, int]:
    """(name, attributes, samples) of a ``ShardStore`` for :func:`topotraj.toolkit.verdict.require_samples`
    (an unlabelled store has 0 samples)."""
    attrs = dict(store.attrs)
    return store.name, attrs, len(store) if attrs.get("labelled") else 0

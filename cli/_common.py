"""What every command shares: turning topotraj errors into one clear line and a non-zero exit."""

from __future__ import annotations

import functools
import math
import sys
from typing import Callable, NoReturn, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from topotraj.toolkit.errors import TopotrajError, output_error
from topotraj.toolkit.files import WRITE_ERRNOS

# Tables stay readable when output goes to a file or a CI log (rich would fall back to 80 columns).
_WIDTH = None if sys.stdout.isatty() else 140
console = Console(width=_WIDTH)
err_console = Console(stderr=True, width=_WIDTH)

F = TypeVar("F", bound=Callable)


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

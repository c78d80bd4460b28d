"""Console output shared by commands: rich consoles, error reporting, exit codes, progress."""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from functools import wraps
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from ..errors import EXIT_INTERNAL, CtxlogError, InputError

console = Console(width=None if sys.stdout.isatty() else 160)
err_console = Console(stderr=True)
STATE = {"debug": False, "quiet": False}
F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")


def handle_errors(fn: F) -> F:
    """Turn ctxlog errors into a one-line message and their documented exit code."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except CtxlogError as err:
            if STATE["debug"]:
                traceback.print_exc()
            err_console.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt:
            err_console.print("[yellow]interrupted[/]")
            raise typer.Exit(130) from None
        except Exception as err:  # a bug: say so, and how to see more
            if STATE["debug"]:
                traceback.print_exc()
            err_console.print(f"[bold red]internal error:[/] {type(err).__name__}: {err} "
                              "(run with --debug for the traceback)", highlight=False)
            raise typer.Exit(EXIT_INTERNAL) from None

    return wrapper  # type: ignore[return-value]


def progress_shown() -> bool:
    """Progress bars go to stderr, only when it is a terminal and --quiet was not given."""
    return not (STATE["quiet"] or not sys.stderr.isatty())


@contextmanager
def progress_bar(description: str, total: int | None = None,
                 steps: bool = True) -> Iterator[tuple[Progress, Any, bool]]:
    """A rich progress bar for work reported by callbacks: yields (bar, task id, shown).
    ``steps=False``: work with no step count known ahead (a spinner, the description and the
    time so far)."""
    show = progress_shown()
    cols = ((TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()) if steps
            else (SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn()))
    with Progress(*cols, console=err_console, transient=True, disable=not show) as bar:
        yield bar, bar.add_task(description, total=total), show


def progress(items: Iterable[T], total: int | None = None, description: str = "") -> Iterator[T]:
    """A progress bar on stderr (hidden with --quiet or when stderr is not a terminal)."""
    if not progress_shown():
        yield from items
        return
    with progress_bar(description, total) as (bar, task, _):
        for it in items:
            yield it
            bar.advance(task)


def workers_option(workers: int | None, error: type[CtxlogError] = InputError) -> int | None:
    """A command's ``--workers N``: N threads, 0 one per CPU (resolved to the number), None (the
    option not given) stays None; a negative N raises ``error`` naming the option."""
    # imported here: the analysis stack is not imported at start-up
    from ..analysis.threads import resolve_workers

    if workers is None:
        return None
    try:
        return resolve_workers(workers)
    except ValueError as err:
        raise error(f"--workers: {err}") from None


def segment_options(normalize: str, emission: str, error: type[CtxlogError] = InputError) -> None:
    """A command's ``--segment-normalize`` and ``--segment-emission`` (learn, evaluate --errors):
    raise ``error`` naming the option and the values it takes."""
    from ..analysis.segment import NORMALIZE  # the analysis stack is not imported at start-up

    if normalize not in (*NORMALIZE, "auto"):
        raise error(f"--segment-normalize: expected {', '.join(NORMALIZE)} or auto, got {normalize!r}")
    if emission not in ("boosted", "gaussian"):
        raise error(f"--segment-emission: expected boosted or gaussian, got {emission!r}")


def fmt_ns(t_ns: int) -> str:
    """UTC ISO time with ms, for tables."""
    import datetime as dt

    return dt.datetime.fromtimestamp(t_ns / 1e9, tz=dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]

"""`ctxlog cut`: a time window, a subtask or gesture, or a violation -> a smaller valid log."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ..errors import EXIT_USAGE, InputError
from .output import console, err_console, handle_errors


def register(app: typer.Typer) -> None:
    app.command("cut")(cut)


@handle_errors
def cut(
    log: Path = typer.Argument(..., metavar="LOG", help="Canonical ctxlog log (.mcap); never modified.",
                               show_default=False),
    out: Path = typer.Option(..., "--output", "-o", metavar="OUT", help="The cut log to write (.mcap).",
                             show_default=False),
    start: str = typer.Option(None, "--start", metavar="TIME", help="Window start: seconds from the log "
                              "start (12.5, 12.5s, 800ms) or ns since the Unix epoch (…ns, or 16+ "
                              "digits). Default: the log start.", show_default=False),
    end: str = typer.Option(None, "--end", metavar="TIME", help="Window end (inclusive), same forms. "
                            "Default: the log end.", show_default=False),
    subtask: str = typer.Option(None, "--subtask", "--gesture", metavar="NAME", help="Keep the span of "
                                "this subtask or gesture (\"Moving up\", \"G12\"; ground truth first, "
                                "then ctxlog's offline segmentation).", show_default=False),
    occurrence: int = typer.Option(1, "--occurrence", metavar="K", help="With --subtask: the K-th span "
                                   "of that name (1 = the first)."),
    around: int = typer.Option(None, "--around", metavar="N", help="Keep the N-th violation (1 = the "
                               "first, by start time; needs `ctxlog annotate`) with --pad around it.",
                               show_default=False),
    pad: str = typer.Option("2s", "--pad", metavar="DURATION", help="With --around: time kept before "
                            "the violation's start and after its end (2, 2s, 500ms)."),
    decoding: str = typer.Option("offline", "--decoding", "--path", metavar="DECODING", help="With "
                                 "--around: which violations to count, by the decoding of the "
                                 "context they were found on: offline or causal (--path: its "
                                 "former name)."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite OUT if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the cut report as JSON on stdout."),
) -> None:
    """Cut LOG down to a window and write it to OUT: a valid canonical log with every channel,
    attachment and metadata record of LOG, the messages inside the window, and what was in force
    at its start (the current subtask and gesture labels, events still going on). Chunks wholly
    inside the window are copied as compressed bytes; OUT records the window in its `ctxlog.cut`
    metadata.

    Choose the window with one of: `--start/--end` (either may be left out), `--subtask NAME`
    (or `--gesture NAME`), `--around N [--pad 2s]`. Times printed are seconds from LOG's start.

    Exit codes: 0 ok, 2 usage, 3 unreadable input or no such window, 4 truncated input,
    5 output exists (use --force) or not writable.
    """
    from ..log import Analysis, LogReader
    from ..log.cut import (
        cut_log,
        parse_duration,
        window_around_violation,
        window_from_label,
        window_from_times,
    )

    chosen = [name for name, given in (("--start/--end", start is not None or end is not None),
                                       ("--subtask", subtask is not None), ("--around", around is not None))
              if given]
    usage = (f"choose one window: {' or '.join(chosen)}, not several" if len(chosen) > 1 else
             f"--decoding must be offline or causal, got {decoding!r}" if decoding not in Analysis.DECODINGS
             else "")
    if usage:
        err_console.print(f"[bold red]usage error:[/] {usage}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_USAGE)
    with LogReader(log) as r:
        if subtask is not None:
            window = window_from_label(r, subtask, occurrence)
        elif around is not None:
            window = window_around_violation(r, around, parse_duration(pad), decoding)
        elif start is not None or end is not None:
            window = window_from_times(r, start, end)
        else:
            raise InputError("no window given: pass --start/--end, --subtask NAME or --around N")
    rep = cut_log(log, out, window, overwrite=force)
    if as_json:
        typer.echo(json.dumps(rep.to_dict(), indent=2))
        return
    console.print(f"wrote {rep.output}  ({rep.size_bytes / 1e6:.2f} MB): {rep.start_s:.3f} s .. "
                  f"{rep.stop_s:.3f} s of {log.name} ({rep.reason})", highlight=False)
    console.print(f"  {rep.messages} of {rep.messages_in} messages on {rep.channels} channels, "
                  f"{rep.attachments} attachments; chunks: {rep.chunks_copied} copied as bytes, "
                  f"{rep.chunks_repacked} re-packed, {rep.chunks_skipped} outside the window", highlight=False)
    if rep.carried:
        console.print("  in force at the start, repeated there: " + ", ".join(
            f"{t} ({n})" for t, n in sorted(rep.carried.items())), highlight=False)

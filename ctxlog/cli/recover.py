"""`ctxlog recover`: salvage a truncated MCAP."""

from __future__ import annotations

from pathlib import Path

import typer

from ..log import recover as recover_log
from .output import console, fmt_ns, handle_errors


def register(app: typer.Typer) -> None:
    app.command("recover")(recover)


@handle_errors
def recover(
    src: Path = typer.Argument(..., help="Truncated (or damaged) MCAP file; never modified."),
    dst: Path = typer.Argument(..., help="Recovered MCAP to write (complete, indexed)."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite DST if it exists."),
) -> None:
    """Salvage every complete chunk of a crashed recording into a new, indexed MCAP.

    Prints how many messages were saved per topic and the last good timestamp. Corrupt chunks
    (CRC mismatch) are skipped and counted.
    """
    rep = recover_log(src, dst, overwrite=force)
    console.print(f"recovered {rep.messages} messages from {rep.chunks} complete chunks "
                  f"({rep.bad_chunks} corrupt skipped) into {dst}")
    for topic, n in sorted(rep.per_topic.items()):
        console.print(f"  {topic}: {n}")
    if rep.last_good_ns is not None:
        console.print(f"last good timestamp: {rep.last_good_ns} ns ({fmt_ns(rep.last_good_ns)} UTC)")
    console.print(f"stopped: {rep.reason}")

"""`ctxlog recover`: salvage a truncated MCAP."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import typer

from ..log import LogReader
from ..log import recover as recover_log
from .output import console, fmt_ns, handle_errors


def register(app: typer.Typer) -> None:
    app.command("recover")(recover)


@handle_errors
def recover(
    src: Path = typer.Argument(..., help="Truncated (or damaged) MCAP file; never modified."),
    dst: Path = typer.Argument(..., help="Recovered MCAP to write (complete, indexed)."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite DST if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the recovery report as JSON (times in ns)."),
) -> None:
    """Salvage every complete chunk of a crashed recording into a new, indexed MCAP.

    Prints how many messages were saved per topic and the last good timestamp. Damaged chunks
    (CRC mismatch, data that does not decompress, broken records) are skipped; the messages
    they held are counted from their message indexes, and the gaps are recorded in DST's
    ctxlog.damage metadata record. Times printed are seconds from the log's start (its first
    message, recovered or lost), as `ctxlog info` shows them; --json gives them in ns.
    """
    rep = recover_log(src, dst, overwrite=force)
    if as_json:
        typer.echo(json.dumps({**dataclasses.asdict(rep), "output": str(dst), "lost_messages": rep.lost_messages,
                               "lost_per_topic": rep.lost_per_topic()}, indent=1))
        return
    with LogReader(dst) as r:  # DST is complete and indexed: its statistics give the first message
        t0 = min([r.start_ns, *(c.start_ns for c in rep.lost)])

    def rel(t_ns: int) -> str:
        return f"{(t_ns - t0) / 1e9:.3f} s"

    console.print(f"recovered {rep.messages} messages from {rep.chunks} complete chunks "
                  f"({rep.bad_chunks} corrupt skipped) into {dst}")
    console.print(f"  log start {fmt_ns(t0)} UTC; times below are seconds from it", highlight=False)
    if rep.lost:
        per = ", ".join(f"{t}: {n}" for t, n in sorted(rep.lost_per_topic().items()))
        console.print(f"lost {rep.lost_messages} messages in {rep.bad_chunks} damaged chunks"
                      + (f" ({per})" if per else " (their message indexes are gone too)"), highlight=False)
        for c in rep.lost:
            console.print(f"  chunk at byte {c.offset}: {rel(c.start_ns)} -> {rel(c.end_ns)}: {c.reason}",
                          highlight=False)
    for topic, n in sorted(rep.per_topic.items()):
        console.print(f"  {topic}: {n}")
    if rep.last_good_ns is not None:
        console.print(f"last good timestamp: {rel(rep.last_good_ns)}", highlight=False)
    console.print(f"stopped: {rep.reason}")

"""`ctxlog info`: what is in a log, and whether its clocks can be trusted."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from ..errors import EXIT_INPUT
from ..log import inspect_log
from .output import console, err_console, fmt_ns, handle_errors


def register(app: typer.Typer) -> None:
    app.command("info")(info)


@handle_errors
def info(
    files: list[Path] = typer.Argument(..., help="MCAP log files.", show_default=False),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable JSON on stdout."),
    verify: bool = typer.Option(True, "--verify/--no-verify", help="Decompress and CRC-check every chunk "
                                "(default); --no-verify reads only the summary and indexes."),
) -> None:
    """Per channel: schema, message count, mean rate, start/end, duration and largest gap;
    clock sanity (stamps before 2000, going backwards, duplicated); kinematics/video offsets.

    Every chunk is decompressed and CRC-checked (payloads are not decoded); damaged chunks are
    listed by byte offset and channel, and the command then exits with code 3 after the report.
    A chunk stored with CRC 0 was written without one: info counts them, as damage in them
    cannot be detected. --no-verify reads only the summary and message indexes (fast on large
    logs). A truncated file (no footer) exits with code 4 and tells how to recover it.
    """
    from ..errors import CtxlogError

    reports, failed = [], 0
    for f in files:
        try:
            reports.append(inspect_log(f, verify=verify))
        except CtxlogError as err:
            if len(files) == 1:
                raise
            failed += 1
            err_console.print(f"[bold red]error:[/] {err}", highlight=False)
    if as_json:
        typer.echo(json.dumps([r.to_dict() for r in reports] if len(files) > 1 else reports[0].to_dict(),
                              indent=2))
    else:
        for r in reports:
            _render(r)
    if failed or any(r.damaged for r in reports):
        raise typer.Exit(EXIT_INPUT)


def _render(r) -> None:  # type: ignore[no-untyped-def]
    dur = (r.end_ns - r.start_ns) / 1e9
    console.print(f"[bold]{r.path}[/]  {r.size_bytes / 1e6:.1f} MB  profile={r.profile or '-'}  "
                  f"library={r.library}")
    console.print(f"  {fmt_ns(r.start_ns)} -> {fmt_ns(r.end_ns)} UTC  ({dur:.3f} s)")
    t = Table(show_edge=False, header_style="bold")
    for col in ("topic", "schema", "messages", "rate Hz", "start s", "end s", "duration s",
                "largest gap s", "clock"):
        t.add_column(col, justify="right" if col not in ("topic", "schema", "clock") else "left")
    for c in r.channels:
        clock = []
        if c.before_2000:
            clock.append(f"{c.before_2000} <2000")
        if c.non_monotonic:
            clock.append(f"{c.non_monotonic} backwards")
        if c.duplicated:
            clock.append(f"{c.duplicated} dup")
        t.add_row(c.topic, c.schema, str(c.count), f"{c.rate_hz:.2f}",
                  f"{(c.start_ns - r.start_ns) / 1e9:.3f}", f"{(c.end_ns - r.start_ns) / 1e9:.3f}",
                  f"{c.duration_s:.3f}", f"{c.largest_gap_s:.4f}", ", ".join(clock) or "ok")
    console.print(t)
    for a in r.alignment:
        console.print(f"  sync {a['video']} ~ {a['kinematics']}: video starts {a['start_offset_s']:+.3f} s, "
                      f"ends {a['end_offset_s']:+.3f} s; {a['frames_inside_kinematics']}/{a['frames']} "
                      f"frames inside kinematics; nearest sample median {a['median_nearest_sample_s'] * 1e3:.2f} ms, "
                      f"max {a['max_nearest_sample_s'] * 1e3:.2f} ms")
    for name, md in r.metadata.items():
        console.print(f"  metadata {name}: " + ", ".join(f"{k}={v}" for k, v in list(md.items())[:12]),
                      highlight=False)
    if r.attachments:
        console.print(f"  attachments: {', '.join(r.attachments)}")
    if r.chunks is not None:
        c = r.chunks
        console.print(f"  chunks: {c.chunks}, CRC checked {c.crc_checked}, CRC not computed (0) "
                      f"{c.crc_not_computed}, damaged {len(c.damaged)}", highlight=False)
    for w in r.warnings:
        console.print(f"  [yellow]warning:[/] {w}", highlight=False)

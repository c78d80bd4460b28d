"""`ctxlog monitor`: the live safety monitor on a recording that is still being written."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import typer

from ..errors import EXIT_FINDINGS, EXIT_OK
from ..live import Alert, Monitor
from ..live.follow import McapTail, Recording, copy_open_file, follow
from ..live.record import annotated_path, write_annotated
from .output import console, err_console, handle_errors

STYLE = {"subtask": "cyan", "violation_start": "bold yellow", "violation_end": "yellow",
         "predicted_failure": "bold red"}


def register(app: typer.Typer) -> None:
    app.command("monitor")(monitor)


@handle_errors
def monitor(
    log: Path = typer.Argument(..., help="MCAP file a recorder is writing (or has written); never modified.",
                               show_default=False),
    model: Path = typer.Option(..., "--model", "-m", help="Model file written by `ctxlog learn`."),
    follow_: bool = typer.Option(False, "--follow", "-F", help="Keep reading as the file grows (chunk by chunk, "
                                 "no footer needed) until the recorder ends it, --idle-timeout or Ctrl-C."),
    margin: str = typer.Option("auto", "--margin", help="Margin in sd (e.g. 0 or 1), or 'auto' for the model's "
                               "calibrated causal margins."),
    risk: Path | None = typer.Option(None, "--risk", help="Failure-risk model (from `ctxlog evaluate`) fitted at "
                                     "this margin: its alarm is the predicted failure."),
    output: Path | None = typer.Option(None, "--output", "-o", help="Annotated copy to write on exit "
                                       "(default FILE.annotated.mcap beside FILE)."),
    idle_timeout: float | None = typer.Option(None, "--idle-timeout", min=0.0, help="Stop after this many seconds "
                                              "without the file growing (default: wait until Ctrl-C)."),
    poll_ms: float = typer.Option(2.0, "--poll-ms", min=0.1, help="How often to look for new bytes (ms)."),
    as_json: bool = typer.Option(False, "--json", help="Print each alert as one JSON line (with wall_ns, the "
                                 "wall-clock time it was printed)."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite the annotated copy if it exists."),
    foxglove: bool = typer.Option(False, "--foxglove", help="Serve the live kinematics and alerts to the Foxglove "
                                  "app (WebSocket, extra ctxlog[foxglove]); connect it to ws://HOST:PORT."),
    foxglove_port: int = typer.Option(8765, "--foxglove-port", min=0, max=65535, help="Port of --foxglove."),
    foxglove_host: str = typer.Option("127.0.0.1", "--foxglove-host", help="Address of --foxglove (loopback by "
                                      "default; 0.0.0.0 serves the network)."),
    rerun: str | None = typer.Option(None, "--rerun", help="Stream the monitor view to a Rerun viewer's gRPC proxy: "
                                     "'default' or a URL like rerun+http://127.0.0.1:9876/proxy."),
) -> None:
    """Watch a recording as it is written: causal subtask, violations and predicted failures, live.

    Reads FILE's complete chunks as the recorder appends them (a chunk still being written, or
    cut short by a recorder that stopped, waits; with --follow FILE may appear later), runs the live monitor (the causal decoding of
    `ctxlog annotate`: the same violations), and prints each alert as it becomes true. When the
    file is replaced under its name (rotation) the old recording is finished and written as
    FILE.N.annotated.mcap, and the new one is followed. On exit (the recorder's footer,
    --idle-timeout, or Ctrl-C: exit 130) the alerts go into FILE.annotated.mcap as the usual
    /ctxlog/ channels. Exit codes: 0 no violation, 6 violations or a predicted failure,
    3 unreadable input, 5 output exists, 130 interrupted.
    """
    m: float | str | None = None if margin == "auto" else margin
    if m is not None:
        try:
            m = float(m)
        except ValueError:
            raise typer.BadParameter(f"--margin must be a number of sd or 'auto', got {margin!r}") from None
    out = output or annotated_path(log)
    if out.exists() and not force:
        from ..errors import OutputError

        raise OutputError(f"{out}: exists (pass --force to replace it)")
    def make() -> Monitor:
        return Monitor(model, margin=m, risk=risk)

    make()  # a bad model / risk file fails before anything is read
    rotations: list[Path] = []

    def show(rec: Recording, alerts: list[Alert]) -> None:
        wall = time.time_ns()
        for a in alerts:
            if as_json:
                sys.stdout.write(json.dumps({**a.to_dict(), "wall_ns": wall}) + "\n")
            else:
                t0 = rec.monitor.t_first
                rel = (a.t_ns - t0) / 1e9 if t0 is not None else 0.0
                known = f" [dim](known at {(a.detected_ns - t0) / 1e9:.3f} s)[/]" \
                    if t0 is not None and a.detected_ns != a.t_ns else ""
                console.print(f"[{STYLE.get(a.kind, '')}]{rel:9.3f} s  {a.kind:<17}[/] {a.message}{known}",
                              highlight=False)
        sys.stdout.flush()

    def rotate(rec: Recording, tail: McapTail) -> None:
        k = len(rotations) + 1
        dst = out.with_name(f"{log.stem}.{k}.annotated{log.suffix}")
        copy = copy_open_file(tail, out.with_name(f".{log.stem}.{k}.rotated.mcap"))
        try:
            write_annotated(copy, dst, rec.monitor, complete=tail.ended, overwrite=force)
        finally:
            copy.unlink(missing_ok=True)
        rotations.append(dst)
        err_console.print(f"rotated: the previous {log.name} is annotated in {dst}")

    streams: list = []
    if foxglove:
        from ..live.streams import FoxgloveStream

        fs = FoxgloveStream(foxglove_host, foxglove_port)
        streams.append(fs)
        err_console.print(f"foxglove: serving on ws://{foxglove_host}:{fs.port}")
    if rerun is not None:
        from ..live.streams import RerunStream

        streams.append(RerunStream(None if rerun == "default" else rerun))

    def alerts_out(rec: Recording, alerts: list[Alert]) -> None:
        show(rec, alerts)
        for s in streams:
            s.alerts(alerts)

    def samples_out(rec: Recording, arms: dict) -> None:
        for s in streams:
            s.kinematics(arms, rec.monitor.subtask, rec.monitor.rate_hz)

    if follow_:
        err_console.print(f"following {log} (Ctrl-C to stop)", highlight=False)
    live = None
    if not as_json and console.is_terminal:  # a status line under the alerts, redrawn ~10 times a second
        from rich.live import Live

        live = Live("", console=console, refresh_per_second=10, transient=True)
        live.start()
    last_draw = [0.0]

    def status(rec: Recording) -> None:
        now = time.monotonic()
        if live is None or now - last_draw[0] < 0.1:
            return
        last_draw[0] = now
        mon = rec.monitor
        sub = mon.names.get(mon.subtask, "-") if mon.subtask is not None else "-"
        t = (mon.t_last - mon.t_first) / 1e9 if mon.t_first is not None and mon.t_last is not None else 0.0
        live.update(f"[bold]{log.name}[/] {t:8.3f} s  subtask [cyan]{sub}[/]  {rec.samples} samples, "
                    f"{rec.chunks} chunks, {len(mon.violations)} violations ended"
                    + ("  [bold red]predicted failure[/]" if mon.alarm else ""))

    interrupted = False
    try:
        rec = follow(log, make, on_alerts=alerts_out, wait=follow_, poll_s=poll_ms / 1000,
                     idle_timeout_s=idle_timeout, on_rotate=rotate, on_samples=samples_out if streams else None,
                     on_poll=status)
    except KeyboardInterrupt as err:
        rec = err.recording  # type: ignore[attr-defined]
        interrupted = True
    finally:
        if live is not None:
            live.stop()
        for s in streams:
            s.close()
    if rec.samples == 0:
        err_console.print(f"{log}: no kinematics samples read; nothing to annotate")
        raise typer.Exit(130 if interrupted else 3)
    write_annotated(log, out, rec.monitor, complete=rec.ended, overwrite=force)
    mon = rec.monitor
    msg = (f"{rec.samples} samples, {rec.chunks} chunks, {len(mon.violations)} violations"
           f"{', predicted failure' if mon.alarm else ''}; annotated copy: {out}")
    err_console.print(msg)
    if interrupted:
        raise typer.Exit(130)
    raise typer.Exit(EXIT_FINDINGS if mon.violations or mon.alarm else EXIT_OK)

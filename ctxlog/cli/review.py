"""`ctxlog review`: a log (plain or annotated) -> a Rerun recording for post-operative review."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import typer

from .output import console, err_console, handle_errors


def register(app: typer.Typer) -> None:
    app.command("review")(review)


def rerun_executable() -> str | None:
    """The ``rerun`` viewer next to this Python (the venv) or on PATH, or None."""
    here = Path(sys.executable).parent / "rerun"
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    return shutil.which("rerun")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@handle_errors
def review(
    log: Path = typer.Argument(..., help="Canonical ctxlog log (.mcap), plain or annotated; never modified.",
                               show_default=False),
    out: Path = typer.Option(None, "--output", "-o", help="Rerun recording to write (.rrd). "
                             "Default: LOG with the suffix .rrd.", show_default=False),
    open_viewer: bool = typer.Option(False, "--open", help="Start the Rerun viewer on the result when "
                                     "a display exists (DISPLAY/WAYLAND_DISPLAY); otherwise print the "
                                     "command that opens it."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite OUT if it exists."),
    no_video: bool = typer.Option(False, "--no-video", help="Leave the camera frames out (smaller file)."),
    recording_id: str = typer.Option(None, "--recording-id", help="Rerun recording id (default: the "
                                     "log's file stem).", show_default=False),
    as_json: bool = typer.Option(False, "--json", help="Print the export summary as JSON on stdout."),
) -> None:
    """Export LOG to a Rerun recording with a default one-screen layout: video, per-arm x/y/z and
    grasper plots with the current subtask's lower/upper bounds, subtask lanes (ctxlog and ground
    truth), a monitor plot (violation 0/1, vision failures, the time-to-react span, SSIM) and an
    event log (violation warnings, failure errors, "time to react N s").

    Plain converted logs (no /ctxlog channels) show the data and ground-truth labels only; run
    `ctxlog annotate` first for the analysis. Timelines: `time` (duration since the log's first
    message) and `frame` (video frame counter). Opens in the Rerun viewer of rerun-sdk 0.41:
    `rerun OUT.rrd`.

    Exit codes: 0 ok, 3 unreadable input, 4 truncated input, 5 output exists or not writable.
    """
    from viewers.review import export_review

    dst = out if out is not None else log.with_suffix(".rrd")
    s = export_review(log, dst, overwrite=force, recording_id=recording_id, video=not no_video)
    if as_json:
        typer.echo(json.dumps(s.to_dict(), indent=2))
    else:
        console.print(f"wrote {dst}  ({s.size_bytes / 1e6:.1f} MB, {s.elapsed_s:.2f} s): "
                      f"{s.duration_s:.1f} s of log, {len(s.arms)} arms ({s.kinematic_samples} samples), "
                      f"{s.frames} frames from {len(s.cameras)} cameras", highlight=False)
        if s.annotated:
            ttr = ", ".join(f"{v:.2f} s" for v in s.time_to_react_s) or "-"
            first_v = f"{s.first_violation_s:.3f} s" if s.first_violation_s is not None else "-"
            first_f = f"{s.first_failure_s:.3f} s" if s.first_failure_s is not None else "-"
            console.print(f"  subtasks: {s.segments} segments from {s.subtask_track or '-'}; bounds "
                          f"drawn: {', '.join(s.bounds_drawn) or '-'}", highlight=False)
            console.print(f"  violations: {s.violations} (first at {first_v}); failures: {s.failures} "
                          f"(first at {first_f}); time to react: {ttr}", highlight=False)
        else:
            console.print("  plain log (no /ctxlog analysis channels): run `ctxlog annotate` to add "
                          "subtasks, bounds, violations and failures", highlight=False)
        for w in s.warnings:
            err_console.print(f"[yellow]warning:[/] {w}", highlight=False)
    exe = rerun_executable()
    if open_viewer and has_display() and exe:
        subprocess.Popen([exe, str(dst)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
        err_console.print(f"started the Rerun viewer: {exe} {dst}", highlight=False)
    elif open_viewer:
        why = "no display (DISPLAY/WAYLAND_DISPLAY unset)" if not has_display() else \
            "the `rerun` executable was not found"
        err_console.print(f"not starting the viewer: {why}. Open the file with:", highlight=False)
        typer.echo(f"rerun {dst}")
    elif not as_json:
        console.print(f"  open with: rerun {dst}", highlight=False)

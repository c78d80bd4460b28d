"""`ctxlog review`: a log (plain or annotated) -> a Rerun recording for post-operative review."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import typer

from ctxlog.errors import OutputError

from .output import console, err_console, handle_errors


def register(app: typer.Typer) -> None:
    app.command("review")(review)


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
    screenshot: Path = typer.Option(None, "--screenshot", metavar="PNG", help="Also save a picture of "
                                    "the recording in the real Rerun viewer (headless, under Xvfb; needs "
                                    "the Debian packages xvfb and mesa-vulkan-drivers; 20-40 s on 2 cores).",
                                    show_default=False),
    foxglove_layout: Path = typer.Option(None, "--foxglove-layout", metavar="JSON", help="Also write a "
                                         "Foxglove layout for LOG's channels (import it in Foxglove: "
                                         "Layouts -> Import from file; see docs/foxglove.md).",
                                         show_default=False),
    as_json: bool = typer.Option(False, "--json", help="Print the export summary as JSON on stdout."),
    salvage: bool = typer.Option(False, "--salvage", help="A log with damaged chunks (or truncated): show "
                                 "its intact chunks and report the gap (without it such a log is refused "
                                 "with exit 3)."),
) -> None:
    """Export LOG to a Rerun recording with a default one-screen layout: video, per-arm x/y/z and
    grasper plots with the current subtask's lower/upper bounds, subtask lanes (ctxlog and ground
    truth), a monitor plot (violation 0/1, vision failures, the time-to-react span, SSIM) and an
    event log (violation warnings, failure errors, "time to react N s").

    Plain converted logs (no /ctxlog channels) show the data and ground-truth labels only; run
    `ctxlog annotate` first for the analysis. Timelines: `time` (duration since the log's first
    message) and `frame` (video frame counter). Opens in the Rerun viewer of rerun-sdk 0.41:
    `rerun OUT.rrd`.

    `--screenshot PNG` opens the recording in that viewer under a private Xvfb and saves its
    window (1600x1000 points, PNG at 2 px per point). `--foxglove-layout JSON` writes a Foxglove
    layout (video, subtask lanes, monitor and excess plots, per-arm plots with their bounds, the
    violation log) with only the message paths LOG has.

    A log with a damaged chunk (CRC mismatch, data that does not decompress) is refused with
    exit 3 and the hint to `ctxlog recover`; --salvage exports its intact chunks and names the gap.

    Exit codes: 0 ok, 3 unreadable input, 4 truncated input, 5 output exists or not writable
    (or the screenshot failed: the message says what to install).
    """
    from viewers.foxglove import layout_for_log, write_layout
    from viewers.review import export_review
    from viewers.screenshot import (
        INSTALL_HINT,
        ScreenshotError,
        missing_tools,
        rerun_executable,
        take_screenshot,
    )

    dst = out if out is not None else log.with_suffix(".rrd")
    for extra, name in ((screenshot, "--screenshot"), (foxglove_layout, "--foxglove-layout")):
        if extra is not None and extra.exists() and not force:  # checked before any work
            raise OutputError(f"{extra} ({name}): exists (pass --force to replace it)")
    missing = missing_tools() if screenshot is not None else []
    if missing:  # said before the export, which may take a while
        raise ScreenshotError(f"--screenshot needs Xvfb and Mesa's Vulkan driver: {INSTALL_HINT}"
                              if "Xvfb" in missing else
                              "--screenshot needs the Rerun viewer (`rerun`, from rerun-sdk) next to "
                              "this Python or on PATH")
    kw = dict(overwrite=force, recording_id=recording_id or log.stem, video=not no_video)
    if salvage:
        import tempfile

        from ..log import data_quality
        from ..log import salvage as salvage_log

        with tempfile.TemporaryDirectory(prefix=".ctxlog-salvage-", dir=dst.parent if dst.parent.is_dir()
                                         else None) as td:
            src, lost = salvage_log(log, td)
            s = export_review(src, dst, **kw)  # type: ignore[arg-type]
            layout = write_layout(layout_for_log(src), foxglove_layout, overwrite=force) \
                if foxglove_layout is not None else None
        if lost is not None:
            dq = data_quality(log, lost)
            cut = f"; the file is cut short after byte {lost.stopped_at_byte}" if lost.truncated else ""
            s.warnings.append(f"data quality: {dq['chunks_lost']} damaged chunk(s) left out, "
                              f"{dq['messages_lost']} messages lost ({dq['messages_lost_per_topic']}){cut}; "
                              f"the review shows the intact part only")
    else:
        s = export_review(log, dst, **kw)  # type: ignore[arg-type]
        layout = write_layout(layout_for_log(log), foxglove_layout, overwrite=force) \
            if foxglove_layout is not None else None
    shot = take_screenshot(dst, screenshot, overwrite=force) if screenshot is not None else None
    if as_json:
        doc = s.to_dict()
        doc["screenshot"] = shot.png if shot else None
        doc["foxglove_layout"] = str(layout) if layout else None
        typer.echo(json.dumps(doc, indent=2))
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
        if shot is not None:
            console.print(f"  screenshot: {shot.png} (real Rerun viewer under Xvfb, {shot.elapsed_s:.0f} s)",
                          highlight=False)
        if layout is not None:
            console.print(f"  Foxglove layout: {layout} (open LOG in Foxglove, then Layouts -> Import "
                          "from file)", highlight=False)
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

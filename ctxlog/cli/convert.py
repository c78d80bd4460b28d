"""`ctxlog convert`: Raven CSV / ROS bags / JIGSAWS / COMPASS (+ video) -> canonical MCAP logs."""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict
from pathlib import Path

import typer

from ..errors import InputError
from .output import console, err_console, handle_errors, progress


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)


def _runlevels(text: str) -> tuple[int, ...] | None:
    if text.strip().lower() in ("all", "any", ""):
        return None
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise InputError(f"--runlevels: expected comma-separated integers like 2,3 or 'all', got {text!r}") from None


@handle_errors
def convert(
    sources: list[Path] = typer.Argument(..., help="Source file(s) or folder: a Raven `rostopic echo -p` "
                                         "CSV, ROS 1 .bag file(s), a ROS 2 bag folder, a JIGSAWS trial "
                                         "(kinematics .txt) or task folder, or a COMPASS CSV.",
                                         show_default=False),
    output: Path = typer.Option(..., "--output", "-o", help="Output .mcap file (a directory for a "
                                "JIGSAWS task folder: one <trial>.mcap per trial).", show_default=False),
    fmt: str = typer.Option("auto", "--format",
                            help="auto | raven-csv | rosbag | jigsaws | compass."),
    video: Path | None = typer.Option(None, "--video", help="Video file to add as /camera/<name> "
                                      "(default: <stem>.mp4|.avi next to a Raven CSV)."),
    frame_times: Path | None = typer.Option(None, "--frame-times", help="CSV of per-frame capture "
                                            "times (`frame,t_ns`; default <stem>_frames.csv)."),
    video_start_ns: int | None = typer.Option(None, "--video-start-ns", help="Capture time of the "
                                              "first frame (ns since the Unix epoch), with --video-fps."),
    video_fps: float | None = typer.Option(None, "--video-fps", help="Frame rate for --video-start-ns "
                                           "(default: the rate stored in the video)."),
    camera: str = typer.Option("endoscope", "--camera", help="Camera name: frames go to /camera/<name>."),
    time_source: str = typer.Option("stamp", "--time-source", help="stamp (message header stamp; Raven "
                                    "field.hdr.stamp) or receive (%time / bag time)."),
    runlevels: str = typer.Option("2,3", "--runlevels", help="Raven runlevels to keep (comma list, "
                                  "or 'all'); 2 = pedal up, 3 = pedal down."),
    topic_map: Path | None = typer.Option(None, "--topic-map", help="TOML file mapping bag topics to "
                                          "arms and cameras (see docs/converters.md)."),
    t0_ns: int | None = typer.Option(None, "--t0-ns", help="JIGSAWS: time of frame 1 in ns since the "
                                     "Unix epoch (default 2013-01-01T00:00:00Z)."),
    data_rows_only: bool = typer.Option(False, "--data-rows-only", help="COMPASS: convert only the rows "
                                        "that hold values instead of refusing a file with empty rows."),
    strict: bool = typer.Option(False, "--strict", help="Refuse repairable problems (duplicated or "
                                "unsorted stamps, NaN rows, short video) instead of repairing them."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite existing output."),
    jpeg_quality: int = typer.Option(90, "--jpeg-quality", min=1, max=100, help="JPEG quality of "
                                     "re-encoded video frames."),
    as_json: bool = typer.Option(False, "--json", help="Print the conversion report(s) as JSON on stdout "
                                 "(a list for a JIGSAWS task folder) instead of the summary."),
) -> None:
    """Convert recordings to canonical ctxlog MCAP logs (SI units, one ns clock for every channel).

    Formats are detected from file contents. Repairs made to the input (dropped duplicated stamps, sorted rows, dropped NaN rows, short video, ...) are printed and stored in the log's ctxlog.repairs metadata; --strict makes them errors. Inputs are never modified; the output appears only when the conversion succeeded. Check the result with `ctxlog info OUT`. Details: docs/converters.md.
    """
    from converters import api as converters
    from converters.jigsaws import is_jigsaws_task, trials

    opts = dict(strict=strict, force=force, time_source=time_source, runlevels=_runlevels(runlevels),
                topic_map=topic_map, video=video, frame_times=frame_times,
                video_start_ns=video_start_ns, video_fps=video_fps, camera=camera,
                jpeg_quality=jpeg_quality, t0_ns=t0_ns, data_rows_only=data_rows_only)
    if time_source not in ("stamp", "receive"):
        raise InputError(f"--time-source: expected stamp or receive, got {time_source!r}")
    if len(sources) == 1 and sources[0].is_dir() and fmt in ("auto", "jigsaws") \
            and is_jigsaws_task(sources[0]):
        output.mkdir(parents=True, exist_ok=True)
        ts = trials(sources[0])
        reports = []
        for trial in progress(ts, total=len(ts), description="JIGSAWS trials"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                rep = converters.convert(trial, output / f"{trial.stem}.mcap", format="jigsaws", **opts)
            reports.append(rep)
            if not as_json:
                console.print(rep.summary(), highlight=False, soft_wrap=True)
        if as_json:
            typer.echo(json.dumps([asdict(r) for r in reports], indent=2))
        else:
            console.print(f"[bold]{len(ts)} trials -> {output}[/]")
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # repairs are in the report, printed below
        rep = converters.convert(list(sources) if len(sources) > 1 else sources[0], output,
                                 format=fmt, **opts)
    if as_json:
        typer.echo(json.dumps(asdict(rep), indent=2))
    else:
        console.print(rep.summary(), highlight=False, soft_wrap=True)
    if rep.repairs:
        err_console.print(f"[yellow]{len(rep.repairs)} repair(s) recorded in ctxlog.repairs[/]",
                          highlight=False)

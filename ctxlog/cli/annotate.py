"""`ctxlog annotate`: segment a log, flag violations and video failures, write /ctxlog/ channels."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from ..errors import InputError
from ..log import Analysis, Key
from .output import console, err_console, handle_errors


def register(app: typer.Typer) -> None:
    app.command("annotate")(annotate)


@handle_errors
def annotate(
    log: Path = typer.Argument(..., help="Canonical log to analyse (.mcap); never modified.", show_default=False),
    model: Path = typer.Option(..., "--model", "-m", help="Model file written by `ctxlog learn`."),
    output: Path = typer.Option(..., "--output", "-o", help="Annotated copy to write (.mcap)."),
    margin: str = typer.Option("auto", "--margin", help="Margin in sd applied to every parameter (e.g. 0 "
                               "or 1, the study's settings) or 'auto' for the model's calibrated "
                               "per-decoding, per-parameter margins."),
    no_vision: bool = typer.Option(False, "--no-vision", help="Skip the video detectors."),
    reference: Path | None = typer.Option(None, "--reference", help="Fault-free log of the same task whose "
                                          "block track is the DTW reference (default: the model's)."),
    vision_stride: int = typer.Option(1, "--vision-stride", min=1, help="Analyse every n-th video frame."),
    vision_mode: str = typer.Option("full", "--vision-mode", help="full: every (--vision-stride) frame; "
                                    "coarse: the frames the 10 Hz block track reads plus every frame where "
                                    "the block is hidden or the picture changes sharply (same DTW track, "
                                    "SSIM approximated; about 2x faster, see docs/analysis.md)."),
    risk: Path | None = typer.Option(None, "--risk", help="Failure-risk model (risk-NAME-mMARGIN.json "
                                     "from `ctxlog evaluate`) fitted with this MODEL and --margin: predict "
                                     "which violations lead to a failure (/ctxlog/risk_alarms)."),
    oracle_context: bool = typer.Option(False, "--oracle-context", help="Use the log's ground-truth "
                                        "gestures/subtasks as the context instead of ctxlog's segmentation "
                                        "(for comparison; the log needs /labels/gesture or /labels/subtask)."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite OUTPUT if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    salvage: bool = typer.Option(False, "--salvage", help="A log with damaged chunks (or truncated): "
                                 "analyse its intact chunks and record the gap as a data-quality finding "
                                 "(without it such a log is refused with exit 3)."),
) -> None:
    """Annotate LOG: subtasks (offline and causal segmentation), context-specific violations,
    vision failures (SSIM drops, block-trajectory DTW deviation) and time to react, written as
    the /ctxlog/ channels of docs/log-format.md into OUTPUT (earlier /ctxlog/ channels are
    replaced), with the bounds and the model attached. With --risk, a failure-risk model grades
    the causal violations: the first time one of its rules holds is a predicted failure.
    With a model learned from logs with executional-error labels (JIGSAWS errors/), the predicted
    executional errors go in too: per sample and per gesture, with the reasons.

    A log whose kinematics or video sit in a damaged chunk (CRC mismatch, data that does not
    decompress) is refused with exit 3 and the hint to `ctxlog recover`; with --salvage only the
    intact chunks are analysed and the lost part is reported (data_quality in --json).
    """
    from ..analysis import annotate_log, load_model
    from ..analysis.vision import VISION_MODES

    if not log.is_file():
        raise InputError(f"{log}: no such log file")
    if reference is not None and not reference.is_file():
        raise InputError(f"--reference {reference}: no such log file")
    if vision_mode not in VISION_MODES:
        raise InputError(f"--vision-mode: expected full or coarse, got {vision_mode!r}")
    m = load_model(model)
    kw = dict(margin=margin, vision=not no_vision, overwrite=force, reference=reference,
              vision_stride=vision_stride, vision_mode=vision_mode, risk=risk,
              oracle_context=oracle_context)
    if salvage:
        import tempfile

        from ..log import data_quality
        from ..log import salvage as salvage_log

        if output.exists() and not force:
            from ..errors import OutputError

            raise OutputError(f"{output}: exists (pass --force to replace it)")
        with tempfile.TemporaryDirectory(prefix=".ctxlog-salvage-", dir=output.parent if output.parent.is_dir()
                                         else None) as td:
            src, lost = salvage_log(log, td)
            s = annotate_log(src, output, m, **kw)  # type: ignore[arg-type]
        s.input = str(log)
        if lost is not None:
            s.extra["data_quality"] = data_quality(log, lost)
            cut = f"; the file is cut short after byte {lost.stopped_at_byte}" if lost.truncated else ""
            err_console.print(f"[yellow]data quality:[/] {lost.bad_chunks} damaged chunk(s) left out, "
                              f"{lost.lost_messages} messages lost{cut}; the analysis covers the intact part only",
                              highlight=False)
    else:
        s = annotate_log(log, output, m, **kw)  # type: ignore[arg-type]
    cr = s.extra.get("context_reliability")
    if cr and not cr["reliable"]:  # the monitor's per-subtask bounds mean little on this log
        err_console.print(f"[yellow]warning:[/] {s.input}: {cr['message']}", highlight=False, soft_wrap=True)
    if as_json:
        typer.echo(json.dumps(s.to_dict(), indent=1))
        return
    t0 = s.start_ns

    def rel(t: int) -> str:
        return f"{(t - t0) / 1e9:8.3f}"

    mtxt = ("auto, calibrated per decoding and parameter (see ctxlog.bounds.json)" if isinstance(s.margin_sd, dict)
            else f"{s.margin_sd:g} sd")
    console.print(f"[bold]{output}[/]: method {s.method}, margin {mtxt}, model {s.model_sha256[:12]}", highlight=False)
    console.print("subtasks (offline): " + " | ".join(f"{x['name']} @{rel(x['start_ns']).strip()}s"
                                                     for x in s.subtasks["offline"]), highlight=False)
    for p in Analysis.DECODINGS:
        vs = [v for v in s.violations if v.decoding == p]
        console.print(f"{p} violations: {len(vs)}")
        if vs:
            tb = Table(show_edge=False, header_style="bold")
            for c in ("start s", "end s", "arm", "parameter", "subtask", "bound", "limit", "extreme"):
                tb.add_column(c)
            for v in vs[:20]:
                tb.add_row(rel(v.start_ns), rel(v.end_ns), v.arm, v.parameter,
                           " -> ".join(v.subtask_names or (v.subtask_name,)), v.bound,
                           f"{v.limit:.4g}", f"{v.extreme:.4g}")
            console.print(tb)
            if len(vs) > 20:
                console.print(f"  ... {len(vs) - 20} more")
    if not s.vision.get("ran"):
        console.print(f"vision: not run ({s.vision.get('reason')})")
    console.print(f"failures: {len(s.failures)}")
    for f in s.failures:
        console.print(f"  {rel(f.time_ns)} s  {f.type} ({f.method}, confidence {f.confidence:.2f})")
    if risk is not None:
        a = s.extra.get("risk_alarm")
        console.print("risk: " + (f"[bold red]predicted failure[/] {a['failure']} at {rel(a['t_ns']).strip()} s "
                                  f"during '{a['subtask_name']}' ({a['rule']})" if a else "no failure predicted"),
                      highlight=False)
    if "predicted_errors" in s.extra:
        for p in Analysis.DECODINGS:
            evs = [e for e in s.extra["predicted_errors"] if e[Key.DECODING] == p]
            console.print(f"{p} predicted executional errors ({s.extra['context']} context): {len(evs)} gestures")
            for e in evs[:20]:
                console.print(f"  {rel(e['start_ns'])} - {rel(e['end_ns']).strip()} s  {e['gesture']}  "
                              f"p={e['max_probability']:.2f}: {'; '.join(e['reasons'])}", highlight=False)
            if len(evs) > 20:
                console.print(f"  ... {len(evs) - 20} more")
    for r in s.reactions:
        console.print(f"  time to react ({r.decoding}): {r.seconds:.3f} s  from {r.violation.arm} "
                      f"{r.violation.parameter} violation at {rel(r.violation.start_ns).strip()} s "
                      f"to {r.failure.type} at {rel(r.failure.time_ns).strip()} s")
    err_console.print(f"wrote {output}")

"""`ctxlog learn`: learn a context model (segmenter, per-subtask constraints, calibrated margin)."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from ..errors import InputError
from .output import (
    console,
    err_console,
    handle_errors,
    progress_bar,
    segment_options,
    workers_option,
)


def register(app: typer.Typer) -> None:
    app.command("learn")(learn)


def _margin_sentence(k: float, free: bool) -> str:
    """What a margin means for a reader of the monitor's output, in one plain sentence."""
    if not free:
        return (f"In plain words: even bounds widened by {k:g} sd of the demonstrations raised alarms on held-out "
                "demonstrations, so these demonstrations differ more from one another (or are segmented worse) "
                "than any margin covers; expect violations on normal use, and read them with the subtask shown.")
    if k >= 10:
        return (f"In plain words: bounds widened by {k:g} sd of the demonstrations: only very large deviations "
                "will be flagged.")
    return (f"In plain words: bounds widened by {k:g} sd of the demonstrations keep every held-out "
            "demonstration free of alarms; deviations beyond that are flagged.")


def _margins(text: str) -> list[float]:
    try:
        vals = sorted({float(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise InputError(f"--margins: expected comma-separated numbers of sd (e.g. 0,1,2), got {text!r}") from None
    if not vals or any(v < 0 for v in vals):
        raise InputError(f"--margins: need at least one margin >= 0, got {text!r}")
    return vals


@handle_errors
def learn(
    logs: list[Path] = typer.Argument(..., help="Fault-free canonical logs of one task (.mcap), with "
                                      "ground-truth labels (/labels/subtask or /labels/gesture). Logs "
                                      "with executional-error labels (/labels/error, JIGSAWS errors/) "
                                      "may hold errors: the constraints then use error-free clips only "
                                      "and an error detector is learned from the labels (a labelled log "
                                      "without them beside such logs counts as error-free throughout: "
                                      "learn warns, naming it). Logs without labels "
                                      "(recording the signals the segmenter reads) add their samples to the "
                                      "constraints, labelled by the segmenter fitted on the labelled ones.",
                                      show_default=False),
    output: Path = typer.Option(..., "--output", "-o", help="Model file to write (JSON)."),
    method: str = typer.Option("hmm", "--method", help="Segmentation method: hmm (hidden semi-Markov, "
                               "default) or paper (the study's DP-GMM baseline)."),
    margins: str = typer.Option("0,0.5,1,1.5,2,3,4,5,6,8,10,15,20,30", "--margins",
                                help="Margins (sd) measured by the held-out calibration; `annotate --margin "
                                "auto` then uses, per decoding and parameter, 1.5 x the smallest alarm-free "
                                "margin + 0.5."),
    persistence_ms: float = typer.Option(10.0, "--persistence-ms", help="Minimum violation duration (ms)."),
    no_vision: bool = typer.Option(False, "--no-vision", help="Do not learn the video reference track."),
    exclude: str = typer.Option("", "--segment-exclude",
                                help="Signals the hmm segmenter ignores (comma-separated: grasper, joints, "
                                "orientation, path = the cumulative path length, which keeps a position "
                                "fault for the rest of the log; default none). grasper also leaves out the "
                                "jaw joints and switches the grasper gate off."),
    grasper_gate: bool = typer.Option(True, "--grasper-gate/--no-grasper-gate",
                                      help="hmm: read the grasper for context only where its angle is "
                                      "plausible for the context decoded without it, so a grasper fault "
                                      "cannot re-segment the log around itself (docs/analysis.md). "
                                      "--no-grasper-gate reads it everywhere."),
    relative: bool = typer.Option(True, "--segment-relative/--no-segment-relative",
                                  help="hmm features: also each arm's position relative to where it "
                                  "started and the vector between the tool tips (better context on "
                                  "surgeons left out, docs/results.md)."),
    emission: str = typer.Option("boosted", "--segment-emission",
                                 help="hmm emissions: boosted (gradient-boosted trees on the features and "
                                 "their changes over the last 1/3 s and 1 s, default) or gaussian (LDA-Gaussian, "
                                 "faster to learn, less accurate on surgeons left out; docs/results.md)."),
    normalize: str = typer.Option("none", "--segment-normalize",
                                  help="hmm features: none (raw), log (each feature standardized by the "
                                  "log's own running mean and sd, causal: a surgeon whose tools work "
                                  "elsewhere or faster is compared by the shape of the motion), both (the "
                                  "raw and the standardized features side by side), ensemble (the none, "
                                  "log and both segmenters fitted alike, their emissions averaged: the best "
                                  "measured on surgeons left out, docs/results.md; 3x the fitting and "
                                  "emission time) or auto (whichever of none, log and both segments the "
                                  "training subjects best when each is left out in turn: 3 fits more per "
                                  "subject, needs >= 2 subjects)."),
    parameters: str = typer.Option("x,y,z,grasper", "--parameters",
                                   help="Monitored parameters per arm (comma-separated): x, y, z (m), "
                                   "grasper (rad), vx, vy, vz, speed (m/s, causal 10 ms difference), grasper_rate "
                                   "(rad/s), "
                                   "j0..j7 (joint positions)."),
    workers: int = typer.Option(0, "--workers", "-j", help="Segmenters fitted at a time, on threads (default 0: one "
                             "per CPU), beside the one on every log. The model is the same with any number."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite OUTPUT if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the calibration as JSON."),
) -> None:
    """Learn from fault-free demonstrations: the task's subtasks, a segmentation model, reference
    transitions, per-subtask min/max/mean/sd of each monitored parameter (x, y, z, grasper per
    arm) and default margins calibrated by leaving each demonstration out in turn (with its
    subject when there are >= 3 subjects).

    Prints the false-alarm rate measured at each margin (fraction of held-out fault-free logs
    with at least one violation, offline / causal decoding), the per-parameter default margins and
    the boundary tolerance; all are stored in the model too.
    """
    from ..analysis import learn as learn_model
    from ..analysis.segment import METHODS

    if method not in METHODS:
        raise InputError(f"--method: unknown method {method!r}; choose one of {sorted(METHODS)}")
    grid = _margins(margins)
    workers_option(workers)  # a negative --workers is refused before anything is read
    segment_options(normalize, emission)
    if normalize == "auto" and method != "hmm":
        raise InputError(f"--segment-normalize auto: an option of the hmm segmenter, not of --method {method}")
    from ..analysis.constraints import PARAMETERS

    params = [x.strip() for x in parameters.split(",") if x.strip()]
    unknown = [x for x in params if x not in PARAMETERS]
    if not params or unknown:
        raise InputError(f"--parameters: unknown {unknown or parameters!r}; known: {', '.join(PARAMETERS)}")
    if output.exists() and not force:
        from ..errors import OutputError

        raise OutputError(f"{output}: exists (pass --force to replace it)")
    for p in logs:
        if not p.is_file():
            raise InputError(f"{p}: no such log file")
    err_console.print(f"learning from {len(logs)} logs (method {method}, leave-one-out calibration)...")
    excl = [x.strip() for x in exclude.split(",") if x.strip()]
    seg_params = ({"exclude": excl, "normalize": normalize, "grasper_gate": grasper_gate, "relative": relative,
                   "emission": emission} if method == "hmm" else {})
    with progress_bar("learning", steps=False) as (bar, task, _):
        model = learn_model(logs, method=method, margins=grid, persistence_ms=persistence_ms, vision=not no_vision,
                            segmenter_params=seg_params, parameters=params, workers=workers,
                            on_progress=lambda m: bar.update(task, description=f"learning: {m}"))
    model.save(output, overwrite=force)
    cal = model.calibration
    for copied in cal.label_copies or []:  # on stderr, with --json too
        err_console.print(f"[yellow]warning:[/] {copied['message']}", highlight=False, soft_wrap=True)
    unlabelled = (cal.error_labels or {}).get("logs_without_error_labels") or []  # None: no log has error labels
    if unlabelled:  # on stderr, with --json too: the constraints are not what error-free clips do alone
        verb = "has" if len(unlabelled) == 1 else "have"
        err_console.print(f"[yellow]warning:[/] {len(unlabelled)} of the labelled logs {verb} no executional-error "
                          f"labels (/labels/error): {', '.join(unlabelled)}. Every clip of a log without them is "
                          "taken as error-free for the constraints and the error envelope (the error detector's "
                          "forests learn from the other logs only); leave such logs out to learn from known "
                          "error-free clips alone.", highlight=False, soft_wrap=True)
    if as_json:
        typer.echo(json.dumps(cal.to_json(), indent=1))
        return
    console.print(f"[bold]{output}[/]: {len(model.subtasks)} {model.label_kind}s "
                  f"({', '.join(model.subtasks.values())}), method {method}")
    rate = cal.false_alarm_rate
    if rate:
        t = Table(show_edge=False, header_style="bold", title="false alarms on held-out fault-free logs")
        for c in ("margin sd", "offline", "causal", "any"):
            t.add_column(c, justify="right")
        for i, m in enumerate(cal.margins):
            t.add_row(f"{m:g}", *(f"{rate[p][i]:.0%}" for p in ("offline", "causal", "any")))
        console.print(t)
        console.print(f"leave-one-out segment overlap: {cal.loo_overlap if cal.loo_overlap is not None else float('nan'):.3f}")
    segs = cal.segmentation or {}
    if segs:
        t = Table(show_edge=False, header_style="bold",
                  title="segmentation of held-out logs (each scored by a segmenter fitted without it)")
        for c in ("segmenter", "overlap", "causal overlap", "frame accuracy", "causal accuracy", "IoU",
                  "max |jitter| s (causal)"):
            t.add_column(c, justify="right")
        label = {"monitor": "the monitor's (used by annotate)", "all_signals": "hmm on every signal"}
        for k, m in segs.items():
            t.add_row(label.get(k, k), *("–" if m[x] is None else f"{m[x]:.3f}"
                                         for x in ("overlap", "overlap_causal", "accuracy", "accuracy_causal", "iou")),
                      "–" if m["max_abs_jitter_s_causal"] is None else f"{m['max_abs_jitter_s_causal']:.2f}")
        console.print(t)
    ch = cal.segmenter_choice
    if ch:
        got = ", ".join(f"{v} {'–' if x is None else f'{x:.3f}'}" for v, x in zip(ch["values"], ch["causal_overlap"],
                                                                                strict=True))
        console.print(f"segmenter {ch['parameter']}: {ch['chosen']} (causal overlap, {ch['folds']}: {got})",
                      highlight=False)
    console.print(f"smallest uniform margin free of false alarms: {model.default_margin_sd:g} sd"
                  + ("" if cal.uniform_margin_free_of_alarms else " (none in the grid: largest)"))
    console.print(_margin_sentence(model.default_margin_sd, cal.uniform_margin_free_of_alarms),
                  highlight=False)
    per = cal.per_parameter
    for dec, d in per.items():
        console.print(f"default (--margin auto), {dec} decoding: " + ", ".join(f"{k} {v:g}" for k, v in d.items())
                      + " sd", highlight=False)
    console.print(f"({cal.note})", highlight=False)
    el = cal.error_labels
    if el and model.errors is not None:
        thr = model.errors.threshold_
        bare = len(unlabelled)
        console.print(f"executional-error labels in {el['logs_with_error_labels']} logs: constraints learned from "
                      f"{el['error_free_clips']} error-free clips"
                      + (f" and every clip of the {bare} log{'' if bare == 1 else 's'} without such labels" if bare else "")
                      + f"; {el['erroneous_clips_left_out']} erroneous clips "
                      "left out (the segmenter still learns every gesture)", highlight=False)
        console.print(f"error detector: random forest on gesture context, threshold causal {thr['causal']:g} / "
                      f"offline {thr['offline']:g} (chosen by leave-one-subject-out on the training subjects)",
                      highlight=False)
    v = model.vision
    if v and v.get("reference_track"):
        console.print(f"video reference: {v['camera']}, {len(v['reference_track'])} points at {v['rate_hz']:g} Hz, "
                      f"DTW threshold {v['dtw_threshold']:.3f}")
    elif not no_vision:
        console.print("video reference: none (" + ((v or {}).get("note") or "no camera channel in the training logs") + ")")

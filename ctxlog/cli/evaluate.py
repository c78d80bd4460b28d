"""`ctxlog evaluate`: segmentation (leave one subject out) and detection tables of a campaign."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from ..errors import InputError
from .output import (
    STATE,
    console,
    err_console,
    handle_errors,
    progress_bar,
    segment_options,
    workers_option,
)

REPO_GRID = Path(__file__).resolve().parents[2] / "docs" / "campaign_study.toml"


class EvaluateUsageError(InputError):
    """Nothing to evaluate, or inconsistent inputs."""


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)


def _say(msg: str) -> None:
    if not STATE["quiet"]:
        err_console.print(msg, highlight=False)


@handle_errors
def evaluate(
    sample_logs: Path = typer.Option(None, "--sample-logs", help="Directory of fault-free demos "
                                     "(S*_T*.mcap): segmentation LOSO + the study campaign + tables."),
    campaign_dir: Path = typer.Option(None, "--campaign", help="Report on an existing campaign directory "
                                      "(with --sample-logs: segmentation of those demos, no new campaign)."),
    grid: Path = typer.Option(None, "--grid", help=f"Campaign grid for --sample-logs (default {REPO_GRID.name} "
                              "in docs/)."),
    logs: list[Path] = typer.Option(None, "--log", help="Labelled logs for the segmentation evaluation."),
    out: Path = typer.Option(Path("eval_out"), "--out", "-o", help="Output directory (results.md, "
                             "detection.csv, evaluation.json, eval_*.png; campaign/ with --sample-logs)."),
    methods: str = typer.Option("hmm,paper", "--methods", help="Segmentation methods to compare (hmm: the "
                                "monitor's segmenter, as `ctxlog learn` fits it; paper: the study's DP-GMM)."),
    tol: float = typer.Option(1.0, "--tol", help="Transition-matching tolerance in s (transition Jaccard)."),
    workers: int | None = typer.Option(None, "--workers", "-j", show_default=False,
                                help="Campaign worker processes (default 2) and the threads of the fits: the "
                                     "campaign's models, the leave one subject out segmentation and --errors "
                                     "(default one per CPU); 0 = one per CPU for both."),
    no_segmentation: bool = typer.Option(False, "--no-segmentation", help="Skip the segmentation part."),
    learn: list[str] = typer.Option(None, "--learn", help="With --sample-logs: option of `ctxlog learn` for "
                                    "the campaign's models, KEY=VALUE (repeat), e.g. tolerance_ms=200."),
    errors: list[Path] = typer.Option(None, "--errors", help="Directory of canonical logs of one task with "
                                      "executional-error labels (converted JIGSAWS errors/ trials; repeat "
                                      "per task): window F1 / accuracy / MCC, leave one subject out, nested; "
                                      "writes errors.md and errors.json."),
    grasper_gate: bool = typer.Option(True, "--grasper-gate/--no-grasper-gate", help="With --errors: segment "
                                      "with the grasper gate (learn's default) or, --no-grasper-gate, "
                                      "without the grasper and the jaw joints (`learn --segment-exclude "
                                      "grasper`)."),
    emission: str = typer.Option("boosted", "--segment-emission", help="With --errors: the segmenter's "
                                 "emissions, boosted (learn's default) or gaussian (LDA-Gaussian, without the relative "
                                 "features; its normalization is then chosen per fold by an inner leave one "
                                 "subject out)."),
    normalize: str = typer.Option("none", "--segment-normalize", help="With --errors and boosted emissions: the "
                                  "segmenter's feature normalization, as `ctxlog learn --segment-normalize` takes "
                                  "it: none (learn's default), log, both, ensemble (the three averaged) or auto "
                                  "(chosen per fold by an inner leave one subject out)."),
    as_json: bool = typer.Option(False, "--json", help="Print evaluation.json to stdout."),
) -> None:
    """Reproduce the study's tables.

    Segmentation: each method is fitted on all subjects but one and scored on the held-out
    subject (coverage = the study's Jaccard, IoU Jaccard, transition Jaccard, signed jitter per
    transition, edit score, F1@10/25/50). Detection: per scenario and margin, the study's
    confusion table (failure predicted before it happened / false alarm / missed / correct
    no-failure) against the simulator's ground truth and against vision, precision, recall, F1
    and time to react.

    Executional errors (--errors DIR, per task): the published protocol (2 s windows at 5 Hz
    every 1.2 s, labelled clips only), leave one subject out with everything (segmenter,
    error-free envelope, detector, threshold) fitted on the other subjects; ctxlog's detector and
    the study-style min/max monitor, causal and offline, own segmentation and ground-truth
    gestures, and the predictor that calls every window erroneous.

    One command from the sample logs: ctxlog evaluate --sample-logs sample_logs --out eval_out
    """
    from ..evaluate.campaign import CampaignConfig, load_results, run_campaign
    from ..evaluate.report import write_report
    from ..evaluate.segmentation import loso_segmentation

    # the leave one subject out fits' threads and the campaign's processes (None: a fit per CPU, RUN_PROCESSES runs)
    folds = workers_option(workers, EvaluateUsageError)
    if errors:
        segment_options(normalize, emission, EvaluateUsageError)
        _evaluate_errors(errors, out, as_json, grasper_gate, emission, normalize, folds)
        if sample_logs is None and campaign_dir is None and not logs:
            return
    if sample_logs is None and campaign_dir is None and not logs:
        raise EvaluateUsageError("nothing to evaluate: give --sample-logs DIR, --campaign DIR, --log FILE "
                                 "or --errors DIR")
    out.mkdir(parents=True, exist_ok=True)
    seg_logs: list[Path] = list(logs or [])
    results = []
    if sample_logs is not None and campaign_dir is not None:  # segmentation of the demos + a finished campaign
        seg_logs = seg_logs or sorted(sample_logs.glob("S*_T*.mcap"))
        results = load_results(campaign_dir)
    elif sample_logs is not None:
        demos = sorted(sample_logs.glob("S*_T*.mcap"))
        if not demos:
            raise EvaluateUsageError(f"{sample_logs}: no fault-free demonstrations S*_T*.mcap")
        seg_logs = seg_logs or demos
        g = grid or REPO_GRID
        if not g.is_file():
            raise EvaluateUsageError(f"campaign grid {g} not found (pass --grid)")
        from .campaign import parse_learn

        over = {"logs": [str(p.resolve()) for p in demos]}
        if learn:
            over["learn"] = parse_learn(learn)  # type: ignore[assignment]
        cfg = CampaignConfig.from_toml(g, over)
        with progress_bar("campaign") as (bar, task, show):
            summ = run_campaign(cfg, out / "campaign", workers=folds, learn_workers=folds,
                                on_progress=lambda m: (bar.update(task, description=m), None if show else _say(m)),
                                on_start=lambda n: bar.update(task, total=n, description="runs"),
                                on_run=lambda r: bar.advance(task))
        _say(f"campaign: {summ.total} runs ({summ.done} executed, {summ.skipped} reused, "
             f"{len(summ.failed)} errors) in {summ.seconds:.0f} s")
        campaign_dir = out / "campaign"
        results = load_results(campaign_dir, summ.run_ids)
    elif campaign_dir is not None:
        results = load_results(campaign_dir)
    seg = []
    if seg_logs and not no_segmentation:
        seg = loso_segmentation(seg_logs, tuple(m for m in methods.split(",") if m), tol_s=tol, on_progress=_say,
                                workers=folds)
    doc = write_report(out, results, seg)
    if as_json:
        typer.echo(json.dumps(doc, indent=1, default=str))
        return
    console.print((out / "results.md").read_text(), highlight=False, markup=False)
    console.print(f"wrote {', '.join(Path(p).name for p in doc['files'].values())} to {out}", highlight=False)


def _evaluate_errors(dirs: list[Path], out: Path, as_json: bool, grasper_gate: bool = True,
                     emission: str = "boosted", normalize: str = "none", workers: int | None = None) -> None:
    from ..evaluate.errors import MONITOR_SEGMENTER, evaluate_errors, pooled, report_markdown
    from ..log import write_text_atomic

    evs = []
    for d in dirs:
        paths = sorted(d.glob("*.mcap")) if d.is_dir() else []
        if not paths:
            raise EvaluateUsageError(f"--errors {d}: no .mcap logs (convert a JIGSAWS task folder with "
                                     "errors/ first: ctxlog convert TASK_DIR -o DIR)")
        with progress_bar(f"errors {d.name}") as (bar, task, show):
            name = d.name

            def tick(m: str, name: str = name, bar: Any = bar, task: Any = task, show: bool = show) -> None:
                bar.update(task, description=f"{name}: {m} done")
                if not show:
                    _say(f"{name}: {m} done")
            # the Gaussian emissions as they were measured (no relative features; the normalization
            # chosen per fold by an inner leave one subject out)
            seg: dict[str, Any] = ({**MONITOR_SEGMENTER, "normalize": normalize} if emission == "boosted"
                                   else {"exclude": [], "grasper_gate": True, "emission": "gaussian"})
            if seg.get("normalize") == "auto":  # evaluate_errors chooses per fold where none is set
                del seg["normalize"]
            if not grasper_gate:
                seg = {**seg, "exclude": ["grasper"], "grasper_gate": False}
            evs.append(evaluate_errors(paths, task=name, on_progress=tick, segmenter_params=seg, workers=workers))
        for m in evs[-1].label_copies:
            err_console.print(f"warning: {m}", highlight=False, markup=False)
    if len(evs) > 1:
        evs.append(pooled(evs))
    out.mkdir(parents=True, exist_ok=True)
    md = report_markdown(evs)
    write_text_atomic(out / "errors.md", md, overwrite=True)
    write_text_atomic(out / "errors.json", json.dumps([e.to_dict() for e in evs], indent=1, default=float),
                      overwrite=True)
    if as_json:
        typer.echo((out / "errors.json").read_text())
    else:
        console.print(md, highlight=False, markup=False)
        _say(f"wrote errors.md, errors.json to {out}")

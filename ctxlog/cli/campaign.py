"""`ctxlog campaign`: run a fault-injection grid over logs, in parallel, resumably."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from ..evaluate.campaign import CampaignConfig, CampaignError, run_campaign
from .output import STATE, console, err_console, handle_errors, progress_bar, workers_option


def register(app: typer.Typer) -> None:
    app.command("campaign")(campaign)


def parse_learn(items: list[str] | None) -> dict[str, Any]:
    """``--learn tolerance_ms=200`` -> {"tolerance_ms": 200} (values parsed as JSON when they can be)."""
    out: dict[str, Any] = {}
    for it in items or []:
        key, sep, val = it.partition("=")
        if not sep or not key:
            raise CampaignError(f"--learn {it!r}: expected KEY=VALUE, e.g. tolerance_ms=200")
        try:
            out[key.strip()] = json.loads(val)
        except json.JSONDecodeError:
            out[key.strip()] = val
    return out


def config_from_options(grid: Path | None, logs: list[Path] | None, kind: str | None,
                        magnitudes: list[float] | None, subtasks: list[str] | None,
                        durations: list[float] | None, seeds: list[int] | None,
                        margins: list[str] | None, model: str | None, no_vision: bool,
                        learn: list[str] | None = None) -> CampaignConfig:
    """A grid from a TOML file, from options, or a TOML file with options overriding it."""
    over: dict[str, Any] = {}
    if seeds:
        over["seeds"] = seeds
    if margins:
        over["margins"] = margins
    if model:
        over["model"] = model if model == "loso" else str(Path(model).resolve())
    if no_vision:
        over["vision"] = False
    if learn:
        over["learn"] = parse_learn(learn)
    if logs:
        over["logs"] = [str(p.resolve()) for p in logs]
    if grid is not None:
        return CampaignConfig.from_toml(grid, over)
    if not (logs and kind and magnitudes):
        raise CampaignError("give a grid file, or --log, --type and --magnitude (and --subtask)")
    scen: dict[str, Any] = {"name": kind, "kind": kind, "magnitude": magnitudes,
            "subtask": [int(s) if s.isdigit() else s for s in (subtasks or [])],
            "duration_s": durations if durations else [None]}
    if not scen["subtask"]:
        scen["start_frac"] = [0.3]
    return CampaignConfig.from_dict({"campaign": over, "scenario": [scen]}, where="options")


@handle_errors
def campaign(
    grid: Path = typer.Argument(None, help="Grid file (TOML; see docs/campaign_study.toml)."),
    out: Path = typer.Option(Path("campaign_out"), "--out", "-o", help="Campaign directory (results "
                             "in runs/<id>.json, faulty logs in logs/, models in models/)."),
    workers: int | None = typer.Option(None, "--workers", "-j", show_default=False,
                                       help="Parallel worker processes (default 2) and the threads of the "
                                            "models' `learn` fits (default one per CPU); 0 = one per CPU for both."),
    logs: list[Path] = typer.Option(None, "--log", help="Log(s) to inject into (overrides the grid's)."),
    kind: str = typer.Option(None, "--type", help="Without a grid: fault type (jump, grasper, scale)."),
    magnitudes: list[float] = typer.Option(None, "--magnitude", help="Without a grid: magnitudes (repeat)."),
    subtasks: list[str] = typer.Option(None, "--subtask", help="Without a grid: target subtasks (repeat)."),
    durations: list[float] = typer.Option(None, "--duration", help="Without a grid: durations in s (repeat)."),
    seeds: list[int] = typer.Option(None, "--seed", help="Seeds (repeat; overrides the grid's)."),
    margins: list[str] = typer.Option(None, "--margin", help="Margins in sd or 'calibrated' (repeat)."),
    model: str = typer.Option(None, "--model", help="'loso' (per-subject models learned without that "
                              "subject) or a model file from `ctxlog learn`."),
    no_vision: bool = typer.Option(False, "--no-vision", help="Skip vision failure detection."),
    inject_only: bool = typer.Option(False, "--inject-only", help="Only inject (and replay); no annotation."),
    learn: list[str] = typer.Option(None, "--learn", help="Option of `ctxlog learn` for the learned models, "
                                    "KEY=VALUE (repeat), e.g. tolerance_ms=200."),
    limit: int = typer.Option(None, "--limit", help="Execute at most this many pending runs."),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="Redo runs that ended in an error."),
    dry_run: bool = typer.Option(False, "--dry-run", help="List the runs and exit."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Inject every fault of a grid (type x magnitude x subtask x duration x seed) into every
    log, annotate each faulty log at every margin and store one JSON result per run.

    Each run has a deterministic id; finished runs are never redone, so an interrupted campaign
    resumes and a repeated command does no work. Then: ctxlog evaluate --campaign OUT.
    """
    fits = workers_option(workers, CampaignError)  # fits' threads and runs' processes (None: defaults)
    cfg = config_from_options(grid, logs, kind, magnitudes, subtasks, durations, seeds, margins,
                              model, no_vision, learn)
    if inject_only:
        cfg.margins = []
    if dry_run:
        from ..evaluate.campaign import expand_runs

        runs = expand_runs(cfg, out)
        for r in runs:
            typer.echo(f"{r.run_id}  {Path(r.log).name}  {r.scenario}  "
                       f"{json.dumps(r.fault['window'] if r.fault else None)}")
        typer.echo(f"{len(runs)} runs")
        return
    with progress_bar("campaign") as (bar, task, show):

        def on_progress(msg: str) -> None:
            bar.update(task, description=msg)
            if not show and not STATE["quiet"]:
                err_console.print(msg, highlight=False)

        def on_start(total: int) -> None:  # known once the grid is expanded (models learned)
            bar.update(task, total=total, description="runs")

        def on_run(res: object) -> None:
            bar.advance(task)

        summ = run_campaign(cfg, out, workers=fits, learn_workers=fits,
                            retry_failed=retry_failed, limit=limit,
                            on_progress=on_progress, on_run=on_run, on_start=on_start)
    if as_json:
        typer.echo(json.dumps(summ.to_dict(), indent=1))
        return
    console.print(f"{summ.total} runs: {summ.done} executed, {summ.skipped} already done, "
                  f"{len(summ.failed)} with errors, {summ.seconds:.1f} s -> {out}", highlight=False)
    if summ.failed:
        console.print(f"  errors in: {', '.join(summ.failed[:8])}{' ...' if len(summ.failed) > 8 else ''} "
                      f"(see {out}/runs/<id>.json 'error'; --retry-failed redoes them)", highlight=False)

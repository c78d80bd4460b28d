"""`ctxlog audit`: batch audit of a log archive, with a resumable index and a ranked report."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import typer
from rich.table import Table

from ..errors import EXIT_FINDINGS, EXIT_USAGE, InputError, MigrationWarning
from .output import console, err_console, handle_errors, progress


def register(app: typer.Typer) -> None:
    app.command("audit")(audit)


@handle_errors
def audit(
    archive: Path = typer.Argument(None, help="Folder of recordings (searched recursively) or one log. "
                                   "Not needed with --query.", show_default=False),
    model: Path = typer.Option(None, "--model", "-m", help="Model JSON written by `ctxlog learn`."),
    out: Path = typer.Option(Path("audit_out"), "--out", "-o",
                             help="Output folder: audit.sqlite, report.html/.md/.csv, audit_*.png, "
                                  "logs/<log>-<key>/ (annotated MCAP, .rrd, findings.json). Never "
                                  "searched for logs."),
    workers: int = typer.Option(0, "--workers", "-j", help="Local worker processes (0 = one per CPU this "
                                "process may use: its affinity and cgroup quota). Each worker holds one log "
                                "at a time."),
    scheduler: str = typer.Option(None, "--scheduler", help="Run on a Dask distributed cluster "
                                  "instead, e.g. tcp://10.0.0.5:8786 (workers must see the same paths)."),
    review: bool = typer.Option(False, "--review", help="Also export a Rerun review (.rrd) per log."),
    recover: bool = typer.Option(False, "--recover", help="Salvage truncated MCAP files (as `ctxlog "
                                 "recover` does) and audit what is left, instead of reporting them."),
    margin: float = typer.Option(None, "--margin", help="Constraint margin in standard deviations "
                                 "(default: the model's)."),
    vision: bool = typer.Option(True, "--vision/--no-vision", help="Detect failures in the video."),
    vision_mode: str = typer.Option("full", "--vision-mode", help="full: every frame; coarse: coarse "
                                    "to fine (the 10 Hz block-track frames plus full-rate gaps where "
                                    "needed: the same failures within one frame, about 2x faster)."),
    risk: Path = typer.Option(None, "--risk", help="Failure-risk model (risk-NAME-mMARGIN.json written "
                              "by `ctxlog evaluate`): also predict failures from the violations; each "
                              "predicted failure adds 5 to a log's risk. Needs the MODEL and --margin the "
                              "risk model was fitted with."),
    retry_errors: bool = typer.Option(False, "--retry-errors", help="Redo logs that failed because "
                                      "of their content (internal errors and crashes are always retried)."),
    force: bool = typer.Option(False, "--force", "-f", help="Redo every log, ignoring the index."),
    fail_on_findings: bool = typer.Option(False, "--fail-on-findings", help=f"Exit with code "
                                          f"{EXIT_FINDINGS} if any log shows a failure or a violation, "
                                          f"or could not be audited."),
    query: str = typer.Option(None, "--query", help="Run a view of the index in --out "
                              "(v_risky_logs, v_violations_by_subtask, v_time_to_react, v_data_quality, "
                              "v_errors, v_runs, v_logs) or any SELECT, and print it."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable JSON on stdout."),
) -> None:
    """Audit every log in ARCHIVE: which logs show unsafe motion, where, and how much warning.

    Finds MCAP files, Raven CSV + video sets, ROS1/ROS2 bags and JIGSAWS trials; converts each one if needed, annotates it with MODEL (subtasks, violations of the per-subtask bounds, vision failures, time to react), checks its data quality (gaps, clocks, video sync, truncation, converter repairs) and writes OUT/report.html (+ .md, .csv) ranking the logs by risk.

    The index OUT/audit.sqlite is keyed by the sha256 of each log's content, the model's sha256, the ctxlog version and the options: running again skips what is done, and an audit that was killed resumes where it stopped. A log that cannot be audited is recorded with its error and the audit goes on.

    Exit codes: 0 the audit ran (findings or not), 6 findings with --fail-on-findings, 2 usage, 3 unreadable model or archive, 5 output folder not writable.
    """
    from ..audit import Audit, AuditOptions, Index

    if query:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MigrationWarning)  # printed as a note, from Index.migrated
            ix = Index(out / "audit.sqlite", readonly=True)
        _note(ix.migrated)
        _query(ix, query, as_json)
        return
    if archive is None or model is None:
        err_console.print("[bold red]usage error:[/] " + ("ARCHIVE is required (or use --query NAME)"
                          if archive is None else "--model MODEL.json is required to audit "
                          "(write one with `ctxlog learn`)"), highlight=False)
        raise typer.Exit(EXIT_USAGE)
    from ..analysis.vision import VISION_MODES

    if vision_mode not in VISION_MODES:
        err_console.print(f"[bold red]usage error:[/] --vision-mode: expected full or coarse, got {vision_mode!r}",
                          highlight=False)
        raise typer.Exit(EXIT_USAGE)
    opts = AuditOptions(margin=margin, vision=vision, recover=recover, review=review,
                        vision_mode=vision_mode).with_risk(risk)
    a = Audit(archive, model, out, options=opts, workers=workers or None, scheduler=scheduler,
              retry_errors=retry_errors, force=force)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MigrationWarning)
        plan = a.plan()
    _note(a.index.migrated if a.index is not None else None)
    err_console.print(f"{plan.sources} logs found, {plan.skipped} unchanged (index), "
                      f"{len(plan.todo)} to audit"
                      + (f", {plan.duplicates} duplicate copies" if plan.duplicates else ""),
                      highlight=False)
    results = a.execute(plan)
    try:
        for res in progress(results, total=len(plan.todo), description="auditing"):
            if res["status"] == "error":
                err_console.print(f"[yellow]{res['name']}:[/] {res.get('error_class')}: "
                                  f"{res.get('error')}", highlight=False, soft_wrap=True)
    except KeyboardInterrupt:
        results.close()  # workers stopped, their partial (.part) outputs removed, the run marked interrupted
        err_console.print(f"[yellow]interrupted:[/] {a.counts['processed']} of {len(plan.todo)} logs audited "
                          f"in this run; the logs in flight were stopped and their partial outputs removed. "
                          f"Run the same command again to resume (the index {out / 'audit.sqlite'} keeps "
                          f"what is done).", highlight=False, soft_wrap=True)
        raise typer.Exit(130) from None
    summary = a.finish()
    if as_json:
        typer.echo(json.dumps(summary.to_dict(), indent=2))
    else:
        _render(summary, out)
    if fail_on_findings and summary.findings:
        raise typer.Exit(EXIT_FINDINGS)


def _render(summary, out: Path) -> None:  # type: ignore[no-untyped-def]
    from ..audit import Index

    with Index(out / "audit.sqlite", readonly=True) as ix:
        cols, rows = ix.query("SELECT log, status, band, risk, n_failures, n_violations, min_ttr_s, "
                              "n_quality, error_class FROM v_risky_logs LIMIT 15")
    t = Table(show_edge=False, header_style="bold", title="logs ranked by risk (top 15)")
    for c in ("log", "status", "band", "risk", "failures", "violations", "min warning s",
              "quality", "error"):
        t.add_column(c, justify="right" if c in ("risk", "failures", "violations", "min warning s",
                                                  "quality") else "left")
    for r in rows:
        t.add_row(*["" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v) for v in r])
    console.print(t)
    console.print(f"{summary.sources} logs: {summary.processed} audited now, {summary.skipped} "
                  f"unchanged, {summary.errors} errors this run; {summary.findings} with findings; "
                  f"{summary.wall_s:.1f} s", highlight=False)
    if "html" in summary.report:
        console.print(f"report: {summary.report['html']}  (also report.md, report.csv; index "
                      f"{out / 'audit.sqlite'})", highlight=False)


def _note(migrated: str | None) -> None:
    """Say on stderr that an older index was migrated (what changed, and where)."""
    if migrated:
        err_console.print(f"[yellow]note:[/] {migrated}", highlight=False, soft_wrap=True)


def _query(ix, query: str, as_json: bool) -> None:  # type: ignore[no-untyped-def]
    with ix:
        cols, rows = ix.query(query)
    if as_json:
        typer.echo(json.dumps([dict(zip(cols, r, strict=True)) for r in rows], indent=2, default=str))
        return
    if not cols:
        raise InputError(f"query returned no columns: {query}")
    t = Table(show_edge=False, header_style="bold")
    for c in cols:
        t.add_column(c)
    for r in rows:
        t.add_row(*["" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v) for v in r])
    console.print(t)
    console.print(f"{len(rows)} rows", highlight=False)

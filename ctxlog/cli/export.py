"""`ctxlog export`: an annotated log as CSV / Parquet tables (samples and violation events)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from ..errors import InputError
from .output import console, err_console, handle_errors


def register(app: typer.Typer) -> None:
    app.command("export")(export)


@handle_errors
def export(
    logs: list[Path] = typer.Argument(..., help="Canonical logs (.mcap), usually annotated by `ctxlog "
                                      "annotate`; never modified.", show_default=False),
    output: Path = typer.Option(..., "--output", "-o", help="Output directory: LOG_STEM.samples.csv, "
                                ".samples.parquet, .violations.csv and .violations.parquet go there."),
    formats: str = typer.Option("csv,parquet", "--format", help="Table formats (comma-separated): csv, parquet."),
    force: bool = typer.Option(False, "--force", "-f", help="Overwrite existing tables."),
    as_json: bool = typer.Option(False, "--json", help="Print what was written as JSON."),
) -> None:
    """Export LOGS as tables a data scientist loads with pandas in one line
    (`pd.read_parquet("OUT/LOG.samples.parquet")`): one row per kinematics sample (t_ns and
    seconds from the start, both arms' position in m, orientation, grasper in rad, velocity in
    m/s, the offline and causal subtask or gesture, violation and predicted-error flags, and every
    ground-truth label channel, unlabelled as empty) and one row per violation event (times in
    ns and s, arm, parameter, bound, subtask, limit, extreme and excess in the parameter's unit).
    See ctxlog/evaluate/export.py for every column.
    """
    from ..evaluate.export import export_log

    fmts = tuple(x.strip() for x in formats.split(",") if x.strip())
    for p in logs:
        if not p.is_file():
            raise InputError(f"{p}: no such log file")
    output.mkdir(parents=True, exist_ok=True)
    done = {}
    for p in logs:
        done[str(p)] = [str(x) for x in export_log(p, output / p.stem, formats=fmts, overwrite=force)]
    if as_json:
        typer.echo(json.dumps(done, indent=1))
        return
    for src, outs in done.items():
        console.print(f"{src} -> " + ", ".join(Path(o).name for o in outs), highlight=False)
    err_console.print(f"wrote {sum(len(v) for v in done.values())} tables to {output}")

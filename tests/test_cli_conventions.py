"""CLI conventions across every command: one meaning per short option, placeholders kept in help,
JSON output where a command reports, CLI messages in CLI terms."""

from __future__ import annotations

import json
from pathlib import Path

import typer.main
from typer.testing import CliRunner

from ctxlog.cli.app import app

COMMAND = typer.main.get_command(app)


def _options(cmd) -> dict[str, set[str]]:  # type: ignore[no-untyped-def]
    """Option name -> every spelling of it (e.g. force -> {--force, -f})."""
    return {p.name: set(p.opts) | set(p.secondary_opts) for p in cmd.params if hasattr(p, "opts")}


def test_short_f_means_force_everywhere() -> None:
    for name, cmd in COMMAND.commands.items():
        opts = _options(cmd)
        owner = [n for n, spellings in opts.items() if "-f" in spellings]
        if "--force" in {s for v in opts.values() for s in v}:
            assert owner == ["force"], (name, owner)
        else:
            assert owner == [], (name, owner)  # -f is never something else


def test_short_j_means_workers_everywhere() -> None:
    owners = {name: [n for n, spellings in _options(cmd).items() if "-j" in spellings]
              for name, cmd in COMMAND.commands.items()}
    assert {n: o for n, o in owners.items() if o} == {"learn": ["workers"], "campaign": ["workers"],
                                                      "evaluate": ["workers"], "audit": ["workers"]}


def test_reporting_commands_have_json() -> None:
    for name in ("info", "convert", "learn", "annotate", "inject", "campaign", "evaluate", "review", "cut",
                 "audit"):
        spellings = {s for v in _options(COMMAND.commands[name]).values() for s in v}
        assert "--json" in spellings, name


def test_help_keeps_placeholders() -> None:
    res = CliRunner().invoke(app, ["convert", "--help"], env={"COLUMNS": "220"})
    assert res.exit_code == 0
    assert "one <trial>.mcap per trial" in res.output and "/camera/<name>" in res.output
    for name in COMMAND.commands:  # no escape shows through (code spans are left alone)
        res = CliRunner().invoke(app, [name, "--help"], env={"COLUMNS": "220"})
        assert res.exit_code == 0 and "&lt;" not in res.output and "&gt;" not in res.output, name


def test_convert_json_and_force(tmp_path: Path, sample_logs: Path) -> None:
    src = sample_logs / "raw" / "S1_T1.csv"
    out = tmp_path / "s1.mcap"
    res = CliRunner().invoke(app, ["convert", str(src), "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["output"] == str(out) and doc["rows"]["/kinematics/left"] > 0
    res = CliRunner().invoke(app, ["convert", str(src), "-o", str(out)])
    assert res.exit_code == 5 and "--force" in res.output and "overwrite=True" not in res.output
    res = CliRunner().invoke(app, ["convert", str(src), "-o", str(out), "-f", "--format", "raven-csv"])
    assert res.exit_code == 0, res.output

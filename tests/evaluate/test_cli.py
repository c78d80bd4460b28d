"""ctxlog inject / campaign / evaluate through the CLI (typer CliRunner)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT, EXIT_OUTPUT
from ctxlog.log import LogReader, Topic

runner = CliRunner()


def test_inject_cli(small_logs: list[Path], tmp_path: Path):
    out = tmp_path / "f.mcap"
    r = runner.invoke(app, ["inject", str(small_logs[0]), str(out), "--type", "scale", "--magnitude", "2",
                            "--subtask", "Grabbing the block", "--duration", "0.5", "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["consequences"] == "kinematics-only" and doc["samples_changed"] > 0
    with LogReader(out) as lr:
        assert lr.events(Topic.TRUTH_FAULT)[0].metadata["type"] == "scale"
    r = runner.invoke(app, ["inject", str(small_logs[0]), str(out), "-t", "scale", "-m", "2", "--start", "0.1"])
    assert r.exit_code == EXIT_OUTPUT and "exists" in r.output
    r = runner.invoke(app, ["inject", str(small_logs[0]), str(tmp_path / "g.mcap"), "-t", "grasper", "-m", "3",
                            "--start", "0.1"])
    assert r.exit_code == EXIT_INPUT and "outside" in r.output
    r = runner.invoke(app, ["inject", str(small_logs[0]), str(tmp_path / "g.mcap"), "-t", "jump", "-m", "0.01",
                            "--start", "0.1", "--direction", "1,2"])
    assert r.exit_code == EXIT_INPUT and "three" in r.output


def _record_learn_workers(monkeypatch: pytest.MonkeyPatch) -> list[object]:
    """The ``workers`` each campaign model's ``learn_to`` is called with, recorded before it stops
    the command with an input error ("stop here")."""
    import ctxlog.evaluate.analyzer as analyzer
    from ctxlog.errors import InputError

    got: list[object] = []

    def record(paths, dst, **kw):  # type: ignore[no-untyped-def]
        got.append(kw["workers"])
        raise InputError("stop here")

    monkeypatch.setattr(analyzer, "learn_to", record)
    return got


def test_campaign_and_evaluate_cli(small_logs: list[Path], tmp_path: Path):
    model = tmp_path / "model.json"
    model.write_text("{}")
    camp = tmp_path / "camp"
    args = ["campaign", "--out", str(camp), "--log", str(small_logs[0]), "--log", str(small_logs[1]),
            "--type", "jump", "--magnitude", "0.01", "--subtask", "Moving up", "--duration", "0.1",
            "--seed", "0", "--seed", "1", "--model", str(model), "--inject-only", "-j", "1", "--json"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert (s["total"], s["done"], s["failed"]) == (2 + 4, 6, [])  # 2 controls + 2 logs x 2 seeds
    s = json.loads(runner.invoke(app, args).stdout)
    assert (s["done"], s["skipped"]) == (0, 6)
    r = runner.invoke(app, ["evaluate", "--campaign", str(camp), "--out", str(tmp_path / "ev"), "--json"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "ev" / "results.md").exists()
    r = runner.invoke(app, ["evaluate", "--out", str(tmp_path / "ev2")])
    assert r.exit_code == EXIT_INPUT and "nothing to evaluate" in r.output


def test_campaign_workers_reach_the_models_fits(small_logs: list[Path], tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch):
    """`ctxlog campaign -j N` sets the threads of the per-subject models' `learn` fits as well as
    the runs' processes (the fits' default: one per CPU); a negative N is a usage error."""
    got = _record_learn_workers(monkeypatch)
    base = ["campaign", "--out", str(tmp_path / "camp"), "--log", str(small_logs[0]), "--log", str(small_logs[1]),
            "--type", "jump", "--magnitude", "0.01", "--subtask", "Moving up", "--seed", "0", "--model", "loso"]
    for args, want in (([], None), (["-j", "1"], 1)):
        r = runner.invoke(app, [*base, *args])
        assert r.exit_code == EXIT_INPUT and "stop here" in r.output, r.output
        assert got.pop() == want
    r = runner.invoke(app, [*base, "-j", "-1", "--out", str(tmp_path / "camp2")])
    assert r.exit_code == EXIT_INPUT and "--workers: expected a number of threads >= 1" in r.output
    assert got == [] and not (tmp_path / "camp2").exists()


def test_parse_learn_options():
    import pytest

    from ctxlog.cli.campaign import parse_learn
    from ctxlog.evaluate.campaign import CampaignError

    assert parse_learn(["tolerance_ms=200", "method=paper", "vision=false"]) == {
        "tolerance_ms": 200, "method": "paper", "vision": False}
    with pytest.raises(CampaignError, match="KEY=VALUE"):
        parse_learn(["tolerance_ms"])


def test_evaluate_errors_refuses_an_unknown_normalization(sample_logs: Path, tmp_path: Path):
    r = runner.invoke(app, ["evaluate", "--errors", str(sample_logs), "--segment-normalize", "zscore",
                            "--out", str(tmp_path / "ev")])
    assert r.exit_code == EXIT_INPUT
    assert "--segment-normalize: expected none, log, both, ensemble or auto, got 'zscore'" in r.output
    assert not (tmp_path / "ev").exists()  # refused before anything is fitted or written


def test_evaluate_workers_reach_the_fold_threads(sample_logs: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import ctxlog.evaluate.errors as ev_errors

    got: list[object] = []

    def record(paths, **kw):  # type: ignore[no-untyped-def]
        got.append(kw["workers"])
        raise ev_errors.InputError("stop here")

    monkeypatch.setattr(ev_errors, "evaluate_errors", record)
    from ctxlog.analysis.threads import cpu_count

    for args, want in (([], None), (["-j", "1"], 1), (["--workers", "3"], 3), (["-j", "0"], cpu_count())):
        r = runner.invoke(app, ["evaluate", "--errors", str(sample_logs), *args, "--out", str(tmp_path / "ev")])
        assert r.exit_code == EXIT_INPUT and "stop here" in r.output
        assert got.pop() == want  # by default one thread per CPU (None), else what -j says
    r = runner.invoke(app, ["evaluate", "--errors", str(sample_logs), "-j", "-1", "--out", str(tmp_path / "ev")])
    assert r.exit_code == EXIT_INPUT and "--workers: expected a number of threads >= 1 (0 = one per CPU), got -1" in r.output
    assert got == [] and not (tmp_path / "ev").exists()


def test_evaluate_workers_reach_the_campaign_models_fits(sample_logs: Path, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch):
    """-j N also sets the threads of the campaign's own `learn` fits (the default: one per CPU)."""
    got = _record_learn_workers(monkeypatch)
    for args, want in (([], None), (["-j", "1"], 1)):
        r = runner.invoke(app, ["evaluate", "--sample-logs", str(sample_logs), *args, "--out", str(tmp_path / "ev")])
        assert r.exit_code == EXIT_INPUT and "stop here" in r.output
        assert got.pop() == want

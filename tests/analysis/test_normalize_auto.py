"""``learn`` with ``normalize="auto"``: the hmm's feature normalization chosen by leaving each
training subject out in turn (the inner folds of ``loso --nested normalize=none,log,both``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.analysis import learn
from ctxlog.analysis.features import load_track
from ctxlog.analysis.loso import loso
from ctxlog.analysis.model import load_model
from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT, ModelError

# the Gaussian emissions without the grasper: the fastest hmm to fit, the choice is the same code
PARAMS = {"emission": "gaussian", "exclude": ["grasper"]}


def _logs(sample_logs: Path, subjects: tuple[int, ...]) -> list[Path]:
    return [sample_logs / f"S{s}_T{t}.mcap" for s in subjects for t in (1, 2)]


def test_auto_takes_the_normalization_that_segments_left_out_subjects_better(sample_logs: Path,
                                                                            tmp_path: Path) -> None:
    logs = _logs(sample_logs, (1, 2, 3))
    model = learn(logs, vision=False, segmenter_params={**PARAMS, "normalize": "auto"})
    ch = model.calibration.segmenter_choice
    assert ch is not None and ch["parameter"] == "normalize" and ch["values"] == ["none", "log", "both"]
    # the stored scores are what leave one subject out measures for each value on these logs
    tracks = [load_track(p) for p in logs]
    base = dict(model.segmenter.get_params())
    measured = [loso(tracks, "hmm", {**base, "normalize": v})["mean"]["causal_overlap"] for v in ch["values"]]
    assert ch["causal_overlap"] == pytest.approx(measured, abs=1e-12)
    assert len(set(measured)) == 3  # the three normalizations do segment these subjects differently
    better = ch["values"][max(range(3), key=lambda k: (measured[k], -k))]  # ties: the earlier value
    assert ch["chosen"] == better and model.segmenter.normalize == better
    # the choice travels with the model file
    path = tmp_path / "auto.json"
    model.save(path)
    again = load_model(path)
    assert again.calibration.segmenter_choice == ch and again.segmenter.normalize == better


def test_auto_needs_two_subjects(sample_logs: Path) -> None:
    with pytest.raises(ModelError, match=r"at least 2 subjects; got 1 .*pass none, log, both or ensemble"):
        learn(_logs(sample_logs, (4,)), vision=False, segmenter_params={**PARAMS, "normalize": "auto"})


def test_cli_rejects_auto_for_the_paper_baseline(sample_logs: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    res = CliRunner().invoke(app, ["learn", *map(str, _logs(sample_logs, (1, 2))), "-o", str(out),
                                   "--method", "paper", "--segment-normalize", "auto"])
    assert res.exit_code != 0 and "an option of the hmm segmenter" in res.output and not out.exists()


def test_cli_refuses_unknown_segmenter_options_before_reading(tmp_path: Path) -> None:
    # learn and evaluate --errors share the check (ctxlog.cli.output.segment_options); the log named
    # here does not exist, so only a check made before anything is read gives this message
    out = tmp_path / "m.json"
    for opt, value, said in (("--segment-normalize", "zscore", "expected none, log, both, ensemble or auto, got 'zscore'"),
                             ("--segment-emission", "forest", "expected boosted or gaussian, got 'forest'")):
        res = CliRunner().invoke(app, ["learn", str(tmp_path / "missing.mcap"), "-o", str(out), opt, value])
        assert res.exit_code == EXIT_INPUT, res.output
        assert f"{opt}: {said}" in res.output and "no such log file" not in res.output and not out.exists()

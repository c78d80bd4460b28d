"""A transcription copied onto another trial is found from the labels alone, and `learn` and
`loso` say so: on the real Needle Passing trials, D004's gesture boundaries are C004's."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.analysis.features import load_track
from ctxlog.analysis.labelcheck import boundaries_s, shared_boundaries
from ctxlog.analysis.loso import main as loso_main
from ctxlog.cli.app import app


@pytest.fixture(scope="module")
def needle_passing(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    import converters

    out = tmp_path_factory.mktemp("np_labels")
    converters.convert(shared_data / "JIGSAWS_errors" / "Needle_Passing", out)
    return out


def test_the_copied_needle_passing_transcription_is_the_only_pair(needle_passing: Path) -> None:
    tracks = [load_track(p) for p in sorted(needle_passing.glob("*.mcap"))]
    assert len(tracks) == 14
    pairs = shared_boundaries(tracks)
    assert [(Path(p.a).stem, Path(p.b).stem) for p in pairs] == [("Needle_Passing_C004", "Needle_Passing_D004")]
    p = pairs[0]
    assert p.shared >= 0.9 and min(p.boundaries) >= 18
    # the two recordings differ: D004 runs 13 s longer than its last labelled boundary, C004 does not
    c, d = (next(t for t in tracks if Path(t.path).stem == f"Needle_Passing_{x}") for x in ("C004", "D004"))
    assert (d.t_ns[-1] - d.t_ns[0]) / 1e9 - boundaries_s(d)[-1] > 10
    assert (c.t_ns[-1] - c.t_ns[0]) / 1e9 - boundaries_s(c)[-1] < 5
    assert "Needle_Passing_C004.mcap and Needle_Passing_D004.mcap" in p.message()


def test_few_boundaries_are_not_compared(sample_logs: Path) -> None:
    tracks = [load_track(p) for p in sorted(sample_logs.glob("S*_T*.mcap"))]
    # the simulated demonstrations change subtask 6 times each: several pairs agree on every
    # boundary by chance, which is why they are not compared
    assert {len(boundaries_s(t)) for t in tracks} == {6}
    assert shared_boundaries(tracks, min_boundaries=5)
    assert shared_boundaries(tracks) == []


def test_learn_and_loso_warn(needle_passing: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    logs = [str(needle_passing / f"Needle_Passing_{x}.mcap") for x in ("B001", "C004", "D004")]
    out = tmp_path / "m.json"
    res = CliRunner().invoke(app, ["learn", *logs, "-o", str(out), "--no-vision", "--segment-emission", "gaussian",
                                   "--json"])
    assert res.exit_code == 0, res.output
    assert "warning: Needle_Passing_C004.mcap and Needle_Passing_D004.mcap" in res.output
    copies = json.loads(out.read_text())["state"]["calibration"]["label_copies"]
    assert [(c["a"], c["b"]) for c in copies] == [("Needle_Passing_C004.mcap", "Needle_Passing_D004.mcap")]
    assert loso_main([*logs[1:], logs[0], "--methods", "paper", "--paper-max-iter", "5"]) == 0
    assert "warning: Needle_Passing_C004.mcap and Needle_Passing_D004.mcap" in capsys.readouterr().err

"""`cut --around` on a log annotated at 9282dbf, whose violations name their decoding ``path``:
the same windows as that code chose, by either decoding."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.log import LogReader
from ctxlog.log.cut import window_around_violation
from tests.before_decoding import LOG, LOG_SEEN


def test_the_log_is_one_written_before_the_rename() -> None:
    with LogReader(LOG) as r:
        md = [v.metadata for v in r.events("/ctxlog/violations")]
    assert [m["path"] for m in md] == ["offline", "causal"] and not any("decoding" in m for m in md)


@pytest.mark.parametrize("decoding", ["offline", "causal"])
def test_window_around_a_violation_of_either_decoding(decoding: str) -> None:
    with LogReader(LOG) as r:
        w = window_around_violation(r, 1, 500_000_000, decoding)
    assert {"start_ns": w.start_ns, "stop_ns": w.stop_ns, "reason": w.reason} == LOG_SEEN["around"][decoding]


@pytest.mark.parametrize("option", ["--decoding", "--path"])  # --path: the option's former name
def test_cli_cut_around_the_causal_violation(tmp_path: Path, option: str) -> None:
    out = tmp_path / "c.mcap"
    res = CliRunner().invoke(app, ["cut", str(LOG), "-o", str(out), "--around", "1", "--pad", "500ms",
                                   option, "causal", "--json"])
    assert res.exit_code == 0, res.output
    want = LOG_SEEN["around"]["causal"]
    doc = json.loads(res.stdout)
    assert doc["reason"] == want["reason"]
    with LogReader(out) as r:
        assert r.metadata()["ctxlog.cut"]["start_ns"] == str(want["start_ns"])
        assert [v.metadata["path"] for v in r.events("/ctxlog/violations")] == ["offline", "causal"]


def test_cli_cut_refuses_an_unknown_decoding(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["cut", str(LOG), "-o", str(tmp_path / "c.mcap"), "--around", "1",
                                   "--decoding", "viterbi"])
    assert res.exit_code == 2 and "--decoding must be offline or causal" in res.output

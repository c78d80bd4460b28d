"""`ctxlog simulate --json`: the summary on stdout matches the log and the truth sidecar written."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.log import LogReader, Topic


def test_simulate_json_describes_what_was_written(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    res = CliRunner().invoke(app, ["simulate", "--subject", "2", "--trial", "3", "--seed", "5", "-o", str(out),
                                   "--width", "160", "--height", "120", "--fps", "10", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)  # stdout is the JSON alone
    truth = json.loads((tmp_path / "s.truth.json").read_text())
    assert rep["output"] == str(out) and rep["truth"] == str(tmp_path / "s.truth.json")
    assert rep["bytes"] == out.stat().st_size and rep["replay_of"] is None
    assert (rep["subject"], rep["trial"], rep["seed"]) == (2, 3, 5)
    assert (rep["start_ns"], rep["end_ns"], rep["duration_s"]) == (truth["start_ns"], truth["end_ns"],
                                                                   truth["duration_s"])
    assert rep["events"] == truth["events"] and rep["events"][0]["type"] == "block_picked"
    with LogReader(out) as r:
        assert rep["samples_per_arm"] == len(r.kinematics(Topic.KIN_LEFT)) == len(r.kinematics(Topic.KIN_RIGHT))
        assert rep["frames"] == r.channel("/camera/endoscope").count == truth["video"]["frames"]
        assert (rep["width"], rep["height"]) == (160, 120)
    again = CliRunner().invoke(app, ["simulate", "-o", str(out), "--json"])
    assert again.exit_code == 5 and "exists" in again.output

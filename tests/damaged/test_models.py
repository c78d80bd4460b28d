"""Issue 14, item 8: model files are validated against a versioned schema; the error names the
file and the offending key path, the exit code is 3, and no damaged model runs a silent monitor."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from ctxlog.analysis import load_model
from ctxlog.analysis.modelschema import SCHEMA_VERSION
from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT, ModelError

runner = CliRunner()


def _stats(doc: dict[str, Any]) -> list[Any]:
    """The constraints' statistics [subtask][feature][column] (model format 2)."""
    return doc["state"]["constraints"]["state"]["stats_"]


def _nan_everywhere(x: Any) -> Any:
    if isinstance(x, float):
        return float("nan")
    if isinstance(x, dict):
        return {k: _nan_everywhere(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nan_everywhere(v) for v in x]
    return x


def _edit(name: str, doc: dict[str, Any]) -> tuple[dict[str, Any] | str, str]:
    """(the damaged document or raw text, the key path the error must name)."""
    d = copy.deepcopy(doc)
    st = _stats(d)[0][0]  # subtask row 0, feature 0: min, max, mean, sd, ...
    if name == "empty-stats":
        d["state"]["constraints"]["state"]["stats_"] = []
        return d, "state.constraints.state.stats_"
    if name == "min-above-max":
        st[0], st[1] = st[1] + 1.0, st[0]
        return d, "state.constraints.state.stats_[0][0].min"
    if name == "negative-sd":
        st[3] = -0.5
        return d, "state.constraints.state.stats_[0][0].sd"
    if name == "margins-text":
        d["params"]["margins"] = "abc"
        return d, "params.margins"
    if name == "no-params":
        del d["params"]
        return d, "params"
    if name == "string-for-list":
        d["state"]["constraints"]["state"]["subtasks_"] = "0123"
        return d, "state.constraints.state.subtasks_"
    if name == "persistence-text":
        d["params"]["persistence_ms"] = "ten"
        return d, "params.persistence_ms"
    if name == "nan-bound":
        st[1] = float("nan")
        return d, "state.constraints.state.stats_[0][0][1]"
    if name == "all-nan":
        return _nan_everywhere(d), "params.segmenter_params"
    if name == "deeply-nested":
        text = json.dumps(d)
        return text[:-1] + ', "junk": ' + "[" * 200_000 + "]" * 200_000 + "}", "nested too deeply"
    raise AssertionError(name)


CASES = ["empty-stats", "min-above-max", "negative-sd", "margins-text", "no-params", "string-for-list",
         "persistence-text", "nan-bound", "all-nan", "deeply-nested"]


@pytest.mark.parametrize("case", CASES)
def test_damaged_model_is_refused_with_its_key_path(model_file: Path, tmp_path: Path, case: str) -> None:
    doc = json.loads(model_file.read_text())
    bad, where = _edit(case, doc)
    path = tmp_path / f"{case}.json"
    path.write_text(bad if isinstance(bad, str) else json.dumps(bad))
    with pytest.raises(ModelError) as ei:
        load_model(path)
    msg = str(ei.value)
    assert str(path) in msg and where in msg, msg
    assert "refusing to write" not in msg
    if case != "deeply-nested":
        assert f"schema v{SCHEMA_VERSION}" in msg


@pytest.mark.parametrize("case", ["empty-stats", "deeply-nested", "all-nan"])
def test_annotate_exits_3_on_a_damaged_model(model_file: Path, sample_logs: Path, tmp_path: Path,
                                             case: str) -> None:
    bad, where = _edit(case, json.loads(model_file.read_text()))
    path = tmp_path / "m.json"
    path.write_text(bad if isinstance(bad, str) else json.dumps(bad))
    out = tmp_path / "out.mcap"
    res = runner.invoke(app, ["annotate", str(sample_logs / "F1_grasper_open.mcap"), "-m", str(path),
                              "-o", str(out), "--no-vision"])
    assert res.exit_code == EXIT_INPUT and where in res.output, res.output
    assert not out.exists() and not list(tmp_path.glob("*.part"))


def test_the_learned_model_passes(model_file: Path) -> None:
    cons = load_model(model_file).constraints
    assert cons.stats_.shape[:2] == (len(cons.subtasks_), len(cons.keys)) and np.isfinite(cons.bounds(1.0)).any()

"""Files of the evaluation written at 9282dbf (decodings keyed ``path``) read as that code read
them: campaign run results of format 2, a risk model of format 1, an annotated log; and what is
written now names the decoding ``decoding``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ctxlog.analysis.risk import RISK_FORMAT, FailureRisk
from ctxlog.errors import ModelError
from ctxlog.evaluate.analyzer import read_annotation, violations_of
from ctxlog.evaluate.campaign import load_result
from ctxlog.evaluate.export import export_tables
from ctxlog.evaluate.report import csv_rows, detection_tables
from ctxlog.evaluate.results import RESULT_FORMAT, RunResult
from tests.before_decoding import LOG, LOG_SEEN, RISK_FORMAT1, RUNS, SEEN, renamed


def _runs() -> list[RunResult]:
    return [RunResult.from_json(json.loads(p.read_text()), str(p)) for p in RUNS]


def _json(x: object) -> object:
    return json.loads(json.dumps(x, default=str))


def test_the_fixtures_are_of_the_former_formats() -> None:
    docs = [json.loads(p.read_text()) for p in RUNS]
    assert {d["format"] for d in docs} == {2} and RESULT_FORMAT == 3
    ttr = [t for d in docs for m in d["margins"].values() for t in m["time_to_react"]]
    assert {t["path"] for t in ttr} == {"offline", "causal"} and not any("decoding" in t for t in ttr)
    assert json.loads(RISK_FORMAT1.read_text())["format"] == 1 and RISK_FORMAT == 2


def test_format2_results_read_as_before_with_the_decoding_renamed() -> None:
    runs = _runs()
    for r in runs:
        seen = SEEN["runs"][r.run_id]
        assert r.format == seen["format"] == 2
        viols = [v for m in r.margins.values() for v in violations_of(m)]
        assert _json([v.to_dict(steps=True) for v in viols]) == renamed(seen["causal_violations"])
        assert {v.decoding for v in viols} <= {"causal"}
        ttr = [t for m in r.margins.values() for t in m["time_to_react"]]
        assert [{"seconds": t["seconds"], "decoding": t["decoding"], "violation_decoding": t["violation"]["decoding"]}
                for t in ttr] == [{"seconds": s["seconds"], "decoding": s["path"], "violation_decoding": s["violation_path"]}
                                  for s in seen["time_to_react"]]
        # the primary model's summaries are also under by_model, migrated the same way
        assert all(r.by_model[k] == r.margins for k in r.by_model)
    assert any(r.margins[m]["time_to_react"] for r in runs for m in r.margins)


def test_detection_tables_of_format2_results_equal_the_former_ones() -> None:
    rows = detection_tables(_runs(), decodings=("causal", "offline"))
    assert _json([r.to_dict() for r in rows]) == _json(renamed(SEEN["detection"]))
    head, rest = SEEN["detection_csv"].split("\n", 1)
    assert head.split(",")[4] == "path"
    assert csv_rows(rows) == head.replace(",path,", ",decoding,") + "\n" + rest


def test_format2_results_write_back_as_format3(tmp_path: Path) -> None:
    for r in _runs():
        doc = r.to_json()
        assert doc["format"] == 3
        again = RunResult.from_json(json.loads(json.dumps(doc)))
        assert again.to_json() == doc and again.margins == r.margins
        p = tmp_path / f"{r.run_id}.json"
        p.write_text(json.dumps(doc))
        assert load_result(p) is not None  # a campaign resumes over both formats
    for p in RUNS:
        assert load_result(p) is not None


def test_a_format1_risk_file_loads_and_alarms_as_before(tmp_path: Path) -> None:
    risk = FailureRisk.load(RISK_FORMAT1)
    assert risk.decoding == "causal"
    assert risk.get_params() == renamed(SEEN["risk"]["params"])
    doc = risk.to_dict()
    assert doc == {**renamed(SEEN["risk"]["to_dict"]), "format": 2}
    for r in _runs():
        a = risk.alarm(violations_of(r.margins["1"]))  # the margin the risk model was fitted at
        assert (None if a is None else a.to_dict()) == renamed(SEEN["risk_alarms"][r.run_id])
    assert any(SEEN["risk_alarms"].values())
    # written again it is format 2, and reads back as the same model
    again = FailureRisk.load(risk.save(tmp_path / "r.json"))
    assert again.to_dict() == doc and json.loads((tmp_path / "r.json").read_text())["params"]["decoding"] == "causal"
    with pytest.raises(ModelError, match=r"expected ctxlog\.FailureRisk format 1, 2"):
        FailureRisk.from_dict({**doc, "format": 3})


def test_an_annotated_log_of_9282dbf_reads_as_before() -> None:
    assert read_annotation(LOG) == renamed(LOG_SEEN["read_annotation"])
    assert {t["decoding"] for t in read_annotation(LOG)["time_to_react"]} == {"offline", "causal"}
    _, viol = export_tables(LOG)
    assert viol.column_names[5] == "decoding"
    assert _json(viol.to_pylist()) == _json(renamed(LOG_SEEN["export_violations"]))

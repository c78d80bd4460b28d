"""The failure-risk model scored on a campaign without leakage (hand-built results, known answers)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ctxlog.analysis.risk import FailureRisk
from ctxlog.analysis.violations import Violation, excess_steps
from ctxlog.evaluate import analyzer
from ctxlog.evaluate.report import RISK_DECODING, detection_tables, write_report
from ctxlog.evaluate.results import RunResult
from ctxlog.evaluate.risk import cross_validate, fit_final

S = 1_000_000_000
MS = 1_000_000


def _grip(start_ns: int, to: float) -> dict:
    e = np.linspace(0.0, to, 100)
    t = start_ns + np.arange(100, dtype=np.int64) * MS
    v = Violation("grasper", "left", 3, "Moving up", "upper", 0.12, 0.12 + to, "rad", 0.0, "causal",
                  int(t[0]), int(t[-1]), excess_steps(t, e, 1e-3))
    return v.to_dict(steps=True)


def _run(rid: str, subject: str, to: float | None) -> RunResult:
    """A block-drop run: the grasper opens to ``to`` rad of excess from 1 s (None: no violation);
    above 0.38 rad the block slips (the failure) at the sample the ramp reaches it."""
    viol = [_grip(1 * S, to)] if to is not None else []
    fail = None
    if to is not None and to > 0.38:
        fail = 1 * S + int(np.argmax(np.linspace(0.0, to, 100) >= 0.38)) * MS
    m = {"violations": ({"causal": {"count": 1, "first_ns": 1 * S, "times_ns": [1 * S]}} if viol else {}),
         "vision_failures": [], "vision_ran": False, "causal_violations": viol}
    return RunResult.from_json({"run_id": rid, "scenario": "block drop", "subject": subject, "log": f"/x/{rid}.mcap",
            "error": None, "fault": {"kind": "grasper"}, "window": {"start_ns": 1 * S, "end_ns": 2 * S},
            "truth": {"available": True, "failure": fail is not None, "t_ns": fail,
                      "type": "block_dropped_unintended" if fail else ""},
            "margins": {"0": m}})


RESULTS = [_run(f"{s}-{i}", s, to) for s in ("1", "2", "3")
           for i, to in enumerate((0.2, 0.3, 0.9, 1.2))] + [_run("4-0", "4", 0.35), _run("4-1", "4", 1.0)]


def test_summary_violations_round_trip():
    vs = analyzer.violations_of(RESULTS[2].margins["0"])
    assert len(vs) == 1 and vs[0].key == "left grasper upper" and vs[0].steps[0] == (1 * S, 0.0)
    assert analyzer.violations_of({}) == []


def test_cross_validation_holds_out_each_subject():
    cv = cross_validate(RESULTS, "0")
    assert set(cv.rules) == {"1", "2", "3", "4"} and set(cv.alarms) == {r.run_id for r in RESULTS}
    # subject 4 is judged by a rule learned on subjects 1-3 only: harmless up to 0.3 rad there,
    # so the threshold sits midway to the failing grips (~0.34) and 4's harmless 0.35 rad alarms;
    # the final model, which has seen 4's runs, places it above 0.35 (no leakage into the CV)
    ((_, [(key, thr)]),) = FailureRisk.from_dict(fit_final(RESULTS, "0").to_dict()).rules()
    assert key == "left grasper upper" and 0.35 < thr < 0.38
    assert len(cv.rules["4"]) == 1 and cv.rules["4"][0].startswith("block_dropped_unintended: left grasper upper excess >= 0.33")
    assert cv.alarms["4-0"] is not None and fit_final(RESULTS, "0").alarm(
        analyzer.violations_of(RESULTS[-2].margins["0"])) is None
    assert cv.alarms["4-1"] is not None and cv.alarms["4-1"] < RESULTS[-1].truth.t_ns
    for r in RESULTS[:-2]:
        a = cv.alarms[r.run_id]
        assert (a is not None) == r.truth.failure
        assert cv.failure[r.run_id] == ("block_dropped_unintended" if a is not None else "")
    rows = detection_tables(RESULTS, truths=("sim",), risk={"0": cv})
    raw = next(x for x in rows if x.decoding == "causal").table
    risk = next(x for x in rows if x.decoding == RISK_DECODING).table
    assert (raw.tp, raw.fp, raw.fn, raw.tn) == (7, 7, 0, 0)  # every loosened grip alarms
    assert (risk.tp, risk.fp, risk.fn, risk.tn) == (7, 1, 0, 6) and all(x > 0 for x in risk.react_s)


def test_report_writes_risk_rows_and_model_files(tmp_path: Path):
    doc = write_report(tmp_path, RESULTS)
    assert any(r["decoding"] == RISK_DECODING for r in doc["detection"])
    f = tmp_path / "risk-model-m0.json"
    fr = FailureRisk.load(f)
    assert fr.n_runs_ == len(RESULTS) and fr.rules() == fit_final(RESULTS, "0").rules()
    md = (tmp_path / "results.md").read_text()
    assert "Risk-graded causal monitor" in md and "risk-model-m0.json" in md
    assert json.loads((tmp_path / "evaluation.json").read_text())["risk_cv"]["model"]["0"]["alarms"]

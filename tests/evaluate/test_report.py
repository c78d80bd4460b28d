"""Detection tables and plots from hand-built campaign results (known counts)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ctxlog.evaluate.report import (
    detection_tables,
    markdown_tables,
    outcomes,
    vision_scores,
    write_report,
)
from ctxlog.evaluate.results import RunResult

S = 1_000_000_000


def _run(rid: str, scenario: str, fail: int | None, viol: int | None, vision: int | None,
         onset: int | None = 1 * S) -> RunResult:
    m = {"violations": ({"causal": {"count": 1, "first_ns": viol, "times_ns": [viol]}} if viol else {}),
         "vision_failures": ([{"t_ns": vision, "type": "drop"}] if vision else []), "vision_ran": True}
    return RunResult.from_json({"run_id": rid, "scenario": scenario, "log": f"/x/{rid}.mcap", "error": None,
            "fault": {"kind": "grasper"} if onset else None,
            "window": {"start_ns": onset, "end_ns": onset + S} if onset else None,
            "truth": {"available": True, "failure": fail is not None, "t_ns": fail, "type": "x" if fail else ""},
            "margins": {"0": m, "1": m}})


RESULTS = [
    _run("a", "block drop", 5 * S, 2 * S, 6 * S),      # tp (both truths), react 3 s, latency 1 s
    _run("b", "block drop", 5 * S, None, 6 * S),       # missed
    _run("c", "block drop", None, 2 * S, None),        # false alarm
    _run("d", "block drop", None, None, 3 * S),        # sim: correct none; vision: missed
    _run("e", "none", None, None, None, onset=None),   # control, correct none
]


def test_tables_from_results():
    rows = detection_tables(RESULTS)
    sim0 = next(r for r in rows if (r.scenario, r.margin, r.truth) == ("block drop", "0", "sim"))
    t = sim0.table
    assert (t.tp, t.fp, t.fn, t.tn) == (1, 1, 1, 1) and t.react_s == [3.0] and t.latency_s == [1.0]
    vis0 = next(r for r in rows if (r.scenario, r.margin, r.truth) == ("block drop", "0", "vision"))
    assert (vis0.table.tp, vis0.table.fp, vis0.table.fn, vis0.table.tn) == (1, 1, 2, 0)
    ctrl = next(r for r in rows if r.scenario == "none" and r.truth == "sim")
    assert ctrl.table.tn == 1 and ctrl.table.n == 1
    oc = outcomes(RESULTS, "0")
    assert [o.predicted for o in oc] == [True, False, True, False, False]
    md = markdown_tables(rows)
    assert "| block drop | 0 sd | sim | 4 | 1 | 1 | 1 | 1 |" in md
    assert "*study*" not in markdown_tables([r for r in rows if r.truth == "sim"])
    v = vision_scores(RESULTS)["block drop"].table
    assert (v.tp, v.fp, v.fn, v.tn) == (2, 1, 0, 1)


def test_write_report(tmp_path: Path):
    doc = write_report(tmp_path, RESULTS)
    assert (tmp_path / "results.md").read_text().startswith("# ctxlog evaluation")
    csv = (tmp_path / "detection.csv").read_text().splitlines()
    assert csv[0].startswith("model,scenario,margin,truth,decoding,runs") and len(csv) == 1 + len(doc["detection"])
    png = tmp_path / "eval_confusion.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "eval_react.png").exists()
    assert not list(tmp_path.glob("*.part*"))


def test_tables_per_model():
    res = []
    for r in RESULTS:
        strict = {"0": {"violations": {}, "vision_failures": []}}  # a second model that never alarms
        res.append(dataclasses.replace(r, by_model={"all": r.margins, "loso": strict}))
    rows = detection_tables(res, model="loso")
    sim0 = next(x for x in rows if (x.scenario, x.margin, x.truth) == ("block drop", "0", "sim"))
    assert sim0.model == "loso" and (sim0.table.tp, sim0.table.fp, sim0.table.fn, sim0.table.tn) == (0, 0, 2, 2)
    assert next(x for x in detection_tables(res) if x.scenario == "block drop").model == "all"

"""What the readers at 9282dbf see in these fixtures; run with that code to rewrite the two
expected files (see README.md). Not a test module: it is run once, with the former code.

    git worktree add --detach /tmp/old 9282dbf && cd /tmp/old
    PYTHONPATH=/tmp/old python <this file> <this directory>
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ctxlog.analysis.risk import FailureRisk
from ctxlog.audit.findings import read_findings
from ctxlog.audit.index import SCHEMA_VERSION, Index
from ctxlog.audit.report import collect
from ctxlog.evaluate.analyzer import read_annotation, violations_of
from ctxlog.evaluate.export import export_tables
from ctxlog.evaluate.report import csv_rows, detection_tables
from ctxlog.evaluate.results import RunResult
from ctxlog.log import LogReader
from ctxlog.log.cut import window_around_violation


def log_view(log: Path) -> dict:
    out: dict = {"read_annotation": read_annotation(log)}
    f = read_findings(log, source=log.name, fmt="mcap")
    out["findings"] = {"violations": f.violations, "time_to_react": f.time_to_react, "n_violations": f.n_violations,
                       "min_ttr_s": f.min_ttr_s, "subtasks": f.subtasks}
    with LogReader(log) as r:
        out["around"] = {}
        for p in ("offline", "causal"):
            w = window_around_violation(r, 1, 500_000_000, p)
            out["around"][p] = {"start_ns": w.start_ns, "stop_ns": w.stop_ns, "reason": w.reason}
    out["export_violations"] = export_tables(log)[1].to_pylist()
    return out


def rest_view(d: Path) -> dict:
    out: dict = {"schema_version": SCHEMA_VERSION}
    with Index(d / "audit_v1.sqlite", readonly=True) as ix:
        for q in ("v_violations_by_subtask", "v_time_to_react"):
            cols, rows = ix.query(q)
            out[q] = {"columns": cols, "rows": rows}
        for t in ("violations", "time_to_react"):
            cols, rows = ix.query(f"SELECT * FROM {t} ORDER BY 1, 2, 3, 4, 5, 6")
            out[t] = {"columns": cols, "rows": rows}
        data = collect(ix)
        out["collect_per"] = {lg["log"]: {k: data["per"][lg["key"]][k] for k in ("violations", "ttr")}
                              for lg in data["logs"]}
    runs = [RunResult.from_json(json.loads(p.read_text()), str(p)) for p in sorted((d / "runs").glob("*.json"))]
    out["runs"] = {r.run_id: {
        "format": r.format,
        "causal_violations": [v.to_dict(steps=True) for m in r.margins.values() for v in violations_of(m)],
        "time_to_react": [{"seconds": t["seconds"], "path": t["path"], "violation_path": t["violation"]["path"]}
                          for m in r.margins.values() for t in m["time_to_react"]]} for r in runs}
    rows = detection_tables(runs, paths=("causal", "offline"))
    out["detection"] = [row.to_dict() for row in rows]
    out["detection_csv"] = csv_rows(rows)
    risk = FailureRisk.load(d / "risk_format1.json")
    out["risk"] = {"params": risk.get_params(), "to_dict": risk.to_dict()}
    out["risk_alarms"] = {}
    for r in runs:
        for m in r.margins.values():
            a = risk.alarm(violations_of(m))
            out["risk_alarms"][r.run_id] = None if a is None else a.to_dict()
    return out


if __name__ == "__main__":
    here = Path(sys.argv[1])
    (here / "F1_cut.expected.json").write_text(
        json.dumps(log_view(here / "F1_cut.annotated.mcap"), indent=1, default=str) + "\n")
    (here / "expected.json").write_text(json.dumps(rest_view(here), indent=1, default=str) + "\n")

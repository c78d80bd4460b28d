"""An audit index of schema version 1 (written at 9282dbf: columns ``violations.path`` and
``time_to_react.path``) is migrated on open, with a note, and then reads as that code read it;
the findings of a log annotated then are the same."""

from __future__ import annotations

import json
import sqlite3
import warnings
from dataclasses import asdict
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.audit.findings import Findings, read_findings
from ctxlog.audit.index import SCHEMA_VERSION, Index
from ctxlog.audit.report import collect, write_report
from ctxlog.cli.app import app
from ctxlog.errors import MigrationWarning, OutputError
from tests.before_decoding import INDEX_V1, LOG, LOG_SEEN, SEEN, column_renamed, copy_index, renamed


def _columns(db: Path, table: str) -> list[str]:
    with sqlite3.connect(db) as c:
        return [r[1] for r in c.execute(f"PRAGMA table_info({table})")]


def _version(db: Path) -> str:
    with sqlite3.connect(db) as c:
        return c.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0]


def test_the_fixture_is_a_version1_index() -> None:
    assert SEEN["schema_version"] == 1 and SCHEMA_VERSION == 2
    with sqlite3.connect(f"file:{INDEX_V1}?mode=ro", uri=True) as c:
        assert c.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()[0] == "1"
        assert "path" in [r[1] for r in c.execute("PRAGMA table_info(violations)")]


def test_opening_migrates_with_a_note_and_reads_as_before(tmp_path: Path) -> None:
    db = copy_index(tmp_path)
    with pytest.warns(MigrationWarning, match=r"from schema version 1 to 2: columns violations\.path and "
                                              r"time_to_react\.path renamed to decoding"):
        ix = Index(db)
    assert ix.migrated and str(db) in ix.migrated
    with ix:
        for q in ("v_violations_by_subtask", "v_time_to_react", "violations", "time_to_react"):
            sql = q if q.startswith("v_") else f"SELECT * FROM {q} ORDER BY 1, 2, 3, 4, 5, 6"
            cols, rows = ix.query(sql)
            assert cols == column_renamed(SEEN[q]["columns"]), q
            assert json.loads(json.dumps(rows)) == SEEN[q]["rows"], q
        data = collect(ix)
        per = {lg["log"]: {k: data["per"][lg["key"]][k] for k in ("violations", "ttr")} for lg in data["logs"]}
        assert per == renamed(SEEN["collect_per"])
        files = write_report(ix, tmp_path)
        html = Path(files["html"]).read_text()
        assert "<th>decoding</th>" in html and "<td>causal</td>" in html and "<th>path</th>" not in html
    assert _version(db) == "2" and "decoding" in _columns(db, "violations") and "path" not in _columns(db, "time_to_react")
    with warnings.catch_warnings():
        warnings.simplefilter("error", MigrationWarning)  # migrated once: no note the second time
        with Index(db) as again:
            assert again.migrated is None


def test_a_readonly_open_migrates_too_and_the_cli_says_so(tmp_path: Path) -> None:
    db = copy_index(tmp_path)
    with pytest.warns(MigrationWarning), Index(db, readonly=True) as ix:
        assert ix.migrated and "schema version 1 to 2" in ix.migrated
        assert ix.query("v_time_to_react")[0][4] == "decoding"
    (tmp_path / "cli").mkdir()
    db2 = copy_index(tmp_path / "cli")
    res = CliRunner().invoke(app, ["audit", "--out", str(db2.parent), "--query", "v_time_to_react", "--json"])
    assert res.exit_code == 0, res.output
    assert "note:" in res.stderr and "audit index migrated from schema version 1 to 2" in res.stderr
    assert json.loads(res.stdout) == [dict(zip(column_renamed(SEEN["v_time_to_react"]["columns"]), r, strict=True))
                                      for r in SEEN["v_time_to_react"]["rows"]]


def test_an_index_of_a_newer_version_is_refused(tmp_path: Path) -> None:
    db = copy_index(tmp_path)
    with sqlite3.connect(db) as c:
        c.execute("UPDATE meta SET value = '3' WHERE key = 'schema_version'")
    for ro in (False, True):
        with pytest.raises(OutputError, match="schema version 3 is newer than this ctxlog writes"):
            Index(db, readonly=ro)
    assert _version(db) == "3" and "path" in _columns(db, "violations")


def test_findings_of_a_log_annotated_before_the_rename() -> None:
    f = read_findings(LOG, source=LOG.name, fmt="mcap")
    seen = LOG_SEEN["findings"]
    assert f.violations == renamed(seen["violations"]) and f.time_to_react == renamed(seen["time_to_react"])
    assert (f.n_violations, f.min_ttr_s, f.subtasks) == (seen["n_violations"], seen["min_ttr_s"], seen["subtasks"])
    assert {v["decoding"] for v in f.violations} == {"offline", "causal"}
    # findings.json written before the rename (keys "path") read back the same
    old = {**asdict(f), "violations": seen["violations"], "time_to_react": seen["time_to_react"]}
    assert Findings.from_dict(old) == f

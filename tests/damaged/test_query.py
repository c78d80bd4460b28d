"""Issue 14, item 9: `audit --query` only reads the index, and stops a statement that runs too long."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.audit import Index, run_audit, with_stages
from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT, InputError

from ..audit.fixtures import fake_annotate, model_file, write_log

runner = CliRunner()


@pytest.fixture
def audited(tmp_path: Path) -> Path:
    arch = tmp_path / "archive"
    arch.mkdir()
    write_log(arch / "one.mcap", seed=1)
    out = tmp_path / "out"
    run_audit(arch, model_file(tmp_path / "m.json"), out, workers=1,
              log_fn=with_stages(annotate=fake_annotate), validate_model=False)
    return out


@pytest.mark.parametrize("sql", [
    "VACUUM INTO '{d}/copy.db'",
    "ATTACH DATABASE '{d}/new.db' AS x",
    "SELECT 1; ATTACH DATABASE '{d}/new.db' AS x",
    "WITH t AS (SELECT 1) DELETE FROM results",
    "WITH t AS (SELECT 1) INSERT INTO meta VALUES ('a', 'b')",
    "SELECT * FROM pragma_table_info('results')",
    "PRAGMA journal_mode = DELETE",
])
def test_query_refuses_anything_but_reads(audited: Path, tmp_path: Path, sql: str) -> None:
    def files() -> dict[str, bytes]:  # SQLite's own -wal/-shm files of a WAL index aside
        return {p.name: p.read_bytes() for p in audited.iterdir() if p.is_file() and "sqlite-" not in p.name}

    before = files()
    res = runner.invoke(app, ["audit", "-o", str(audited), "--query", sql.format(d=tmp_path)])
    assert res.exit_code == EXIT_INPUT, res.output
    assert "internal" not in res.output
    assert not (tmp_path / "copy.db").exists() and not (tmp_path / "new.db").exists()
    assert files() == before
    res = runner.invoke(app, ["audit", "-o", str(audited), "--query", "SELECT COUNT(*) AS n FROM v_logs",
                              "--json"])
    assert res.exit_code == 0 and '"n": 1' in res.stdout


def test_query_has_a_time_limit(audited: Path) -> None:
    endless = "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c) SELECT COUNT(*) FROM c"
    with Index(audited / "audit.sqlite", readonly=True) as ix:
        with pytest.raises(InputError, match=r"0\.2 s limit"):
            ix.query(endless, timeout_s=0.2)
        cols, rows = ix.query("WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c LIMIT 5) "
                              "SELECT SUM(x) AS s FROM c", timeout_s=5)
    assert cols == ["s"] and rows == [(15,)]

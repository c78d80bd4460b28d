"""The audit index: one SQLite file (stdlib sqlite3, WAL mode) in the output directory.

Every result is keyed by ``key = sha256(input content hash, model hash, ctxlog version, options)``,
so a log that did not change is never analysed twice, and a new model or ctxlog version redoes
everything. Only the parent process writes to the index; workers return plain dicts.

Tables (see docs/audit.md for the columns):

- ``runs``: one row per ``ctxlog audit`` invocation.
- ``sources``: every recording path seen, its format, content hash and the stat signature used to
  skip re-hashing unchanged files.
- ``results``: one row per key; ``status`` is ``started`` (work handed to a worker), ``done`` or
  ``error``. A ``started`` row without ``done`` (the audit was killed) is redone next time.
- ``subtasks``, ``violations``, ``failures``, ``time_to_react``, ``quality``: the findings, one row
  per item, replaced together with the ``done`` status in one transaction.

Views (``ctxlog audit --query NAME``): ``v_risky_logs``, ``v_violations_by_subtask``,
``v_time_to_react``, ``v_data_quality``, ``v_errors``, ``v_runs``.

``meta.schema_version`` says which layout an index has (:data:`SCHEMA_VERSION`); an index of an
older layout is migrated in place when it is opened, in one transaction, with a
:class:`~ctxlog.errors.MigrationWarning` that says so (:data:`MIGRATIONS`). One of a newer
layout is refused.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ctxlog.errors import MigrationWarning, OutputError
from ctxlog.log import Key

# 1: the decoding of violations and times to react in columns named "path"; 2: "decoding"
SCHEMA_VERSION = 2

# from version N to N + 1: (what changes, the statements, run in one transaction)
MIGRATIONS: dict[int, tuple[str, str]] = {
    1: ("columns violations.path and time_to_react.path renamed to decoding",
        "DROP VIEW IF EXISTS v_violations_by_subtask; DROP VIEW IF EXISTS v_time_to_react;"
        "ALTER TABLE violations RENAME COLUMN path TO decoding;"
        "ALTER TABLE time_to_react RENAME COLUMN path TO decoding;"),
}

_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    started_at REAL, finished_at REAL, status TEXT,
    archive TEXT, model_path TEXT, model_hash TEXT, ctxlog_version TEXT, options TEXT,
    workers INTEGER, scheduler TEXT,
    n_sources INTEGER DEFAULT 0, n_processed INTEGER DEFAULT 0, n_skipped INTEGER DEFAULT 0,
    n_errors INTEGER DEFAULT 0, wall_s REAL);
CREATE TABLE IF NOT EXISTS sources (
    path TEXT PRIMARY KEY, name TEXT, format TEXT, input_hash TEXT, size_bytes INTEGER,
    signature TEXT, key TEXT, last_run INTEGER);
CREATE TABLE IF NOT EXISTS results (
    key TEXT PRIMARY KEY, input_hash TEXT, model_hash TEXT, ctxlog_version TEXT, options TEXT,
    source TEXT, format TEXT, status TEXT NOT NULL CHECK (status IN ('started', 'done', 'error')),
    attempts INTEGER DEFAULT 0, run_id INTEGER, started_at REAL, finished_at REAL, seconds REAL,
    worker TEXT, out_dir TEXT, annotated TEXT, review TEXT, findings_json TEXT,
    risk REAL, band TEXT, n_subtasks INTEGER, n_violations INTEGER, n_failures INTEGER,
    min_ttr_s REAL, n_quality INTEGER, duration_s REAL, start_ns INTEGER,
    error_class TEXT, exit_code INTEGER, error TEXT);
CREATE TABLE IF NOT EXISTS subtasks (key TEXT, subtask_id TEXT, subtask TEXT, count INTEGER,
    seconds REAL);
CREATE TABLE IF NOT EXISTS violations (key TEXT, subtask_id TEXT, subtask TEXT, parameter TEXT,
    arm TEXT, bound TEXT, decoding TEXT, unit TEXT, count INTEGER, first_s REAL, worst_excess REAL);
CREATE TABLE IF NOT EXISTS failures (key TEXT, t_s REAL, type TEXT, method TEXT, confidence REAL);
CREATE TABLE IF NOT EXISTS time_to_react (key TEXT, seconds REAL, failure_type TEXT,
    parameter TEXT, decoding TEXT, violation_s REAL, t_s REAL);
CREATE TABLE IF NOT EXISTS quality (key TEXT, kind TEXT, topic TEXT, detail TEXT);
CREATE INDEX IF NOT EXISTS i_sub ON subtasks(key);
CREATE INDEX IF NOT EXISTS i_vio ON violations(key);
CREATE INDEX IF NOT EXISTS i_fail ON failures(key);
CREATE INDEX IF NOT EXISTS i_ttr ON time_to_react(key);
CREATE INDEX IF NOT EXISTS i_q ON quality(key);
CREATE INDEX IF NOT EXISTS i_src_key ON sources(key);

-- the logs of the latest run, with their results (one row per recording path)
CREATE VIEW IF NOT EXISTS v_logs AS
SELECT s.name AS log, s.path, s.format, s.input_hash, r.*
FROM sources s JOIN results r ON r.key = s.key
WHERE s.last_run = (SELECT MAX(run_id) FROM runs);

-- logs ranked by risk (highest first); logs that could not be audited come first
CREATE VIEW IF NOT EXISTS v_risky_logs AS
SELECT log, status, band, risk, n_failures, n_violations, min_ttr_s, n_quality, duration_s,
       error_class, error, annotated, review
FROM v_logs
ORDER BY (status = 'error') DESC, risk DESC, log;

-- violation events per subtask and parameter over the archive (offline decoding)
CREATE VIEW IF NOT EXISTS v_violations_by_subtask AS
SELECT v.subtask, v.parameter, v.arm, v.bound, SUM(v.count) AS violations,
       COUNT(DISTINCT l.key) AS logs, MAX(v.worst_excess) AS worst_excess, v.unit
FROM violations v JOIN (SELECT DISTINCT key FROM v_logs) l ON l.key = v.key
WHERE v.decoding <> 'causal'
GROUP BY v.subtask, v.parameter, v.arm, v.bound, v.unit
ORDER BY violations DESC;

-- every warning-to-failure interval (s), shortest first
CREATE VIEW IF NOT EXISTS v_time_to_react AS
SELECT l.log, t.seconds, t.failure_type, t.parameter, t.decoding, t.violation_s, t.t_s
FROM time_to_react t JOIN v_logs l ON l.key = t.key
ORDER BY t.seconds;

-- data-quality problems per log
CREATE VIEW IF NOT EXISTS v_data_quality AS
SELECT l.log, q.kind, q.topic, q.detail
FROM quality q JOIN v_logs l ON l.key = q.key
ORDER BY l.log, q.kind;

-- logs that could not be audited, with the error and its exit-code class
CREATE VIEW IF NOT EXISTS v_errors AS
SELECT log, format, error_class, exit_code, error, attempts FROM v_logs WHERE status = 'error'
ORDER BY log;

CREATE VIEW IF NOT EXISTS v_runs AS
SELECT run_id, datetime(started_at, 'unixepoch') AS started, status, n_sources, n_processed,
       n_skipped, n_errors, ROUND(wall_s, 3) AS wall_s, workers, scheduler, model_hash,
       ctxlog_version
FROM runs ORDER BY run_id DESC;
"""

VIEWS = {
    "v_risky_logs": "logs ranked by risk (logs that could not be audited first)",
    "v_violations_by_subtask": "violation events per subtask, parameter, arm and bound",
    "v_time_to_react": "every warning-to-failure interval in seconds, shortest first",
    "v_data_quality": "data-quality problems (gaps, clocks, video sync, repairs, truncation)",
    "v_errors": "logs that could not be audited: error message and exit-code class",
    "v_runs": "audit runs: counts, wall time, model hash, ctxlog version",
    "v_logs": "every log of the latest run joined with its result row",
}

QUERY_TIMEOUT_S = 10.0  # wall-clock limit of one --query statement
_READ_ACTIONS = frozenset({sqlite3.SQLITE_SELECT, sqlite3.SQLITE_READ, sqlite3.SQLITE_FUNCTION,
                           getattr(sqlite3, "SQLITE_RECURSIVE", 33)})
_ACTION_NAMES = {getattr(sqlite3, f"SQLITE_{n}"): n for n in (  # authorizer action codes
    "ATTACH", "DETACH", "PRAGMA", "INSERT", "UPDATE", "DELETE", "TRANSACTION", "SAVEPOINT",
    "CREATE_TABLE", "CREATE_TEMP_TABLE", "CREATE_VIEW", "CREATE_TEMP_VIEW", "CREATE_INDEX",
    "CREATE_TRIGGER", "DROP_TABLE", "DROP_VIEW", "DROP_INDEX", "DROP_TRIGGER", "ALTER_TABLE",
    "REINDEX", "ANALYZE", "CREATE_VTABLE", "DROP_VTABLE") if hasattr(sqlite3, f"SQLITE_{n}")}

# error classes whose outcome is a property of the input bytes: not retried unless asked
DETERMINISTIC_ERRORS = ("input", "truncated", "conversion", "model")


def _stored_version(db: sqlite3.Connection) -> int | None:
    """``meta.schema_version`` of an open index: None for a file with no ``meta`` table (new or
    empty: nothing to migrate), 1 for a ``meta`` table that records none."""
    if not db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'meta'").fetchone():
        return None
    row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    return int(row[0]) if row else 1


def _schema_version(path: Path) -> int:
    """The schema version of the index at ``path``, read read-only (a file that is no index yet
    counts as current: nothing to migrate)."""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30)
    try:
        v = _stored_version(db)
        return SCHEMA_VERSION if v is None else v
    finally:
        db.close()


class Index:
    """The audit's SQLite index. Use as a context manager.

    An index of an older schema version is migrated when it is opened, read-only opens included
    (``migrated`` then says what changed, and a :class:`~ctxlog.errors.MigrationWarning` is
    issued); one that cannot be written then, or of a newer version, is refused with OutputError.
    """

    def __init__(self, path: str | os.PathLike[str], *, readonly: bool = False) -> None:
        self.path = Path(path)
        self.readonly = readonly
        self.migrated: str | None = None  # what opening it migrated, if anything
        try:
            if readonly:
                if not self.path.exists():
                    raise OutputError(f"{self.path}: no audit index here (run `ctxlog audit ARCHIVE "
                                      f"--model M --out DIR` first)")
                if _schema_version(self.path) < SCHEMA_VERSION:
                    rw = Index(self.path)  # migrates it (or raises); then it is read read-only
                    self.migrated = rw.migrated
                    rw.close()
                self.db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, timeout=30)
                self._check_version()
            else:
                self.db = sqlite3.connect(self.path, timeout=30)
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA synchronous=NORMAL")
                self._migrate()
                self.db.executescript(_DDL)
                self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)",
                                (str(SCHEMA_VERSION),))
                self.db.commit()
        except sqlite3.Error as err:
            raise OutputError(f"{self.path}: cannot open the audit index: {err}") from err
        self.db.row_factory = sqlite3.Row

    def _check_version(self) -> int | None:
        v = _stored_version(self.db)
        if v is not None and v > SCHEMA_VERSION:
            self.db.close()
            raise OutputError(f"{self.path}: audit index schema version {v} is newer than this ctxlog "
                              f"writes ({SCHEMA_VERSION}); use a newer ctxlog or another --out folder")
        return v

    def _migrate(self) -> None:
        """Bring an index of an older schema version to :data:`SCHEMA_VERSION`, one transaction."""
        v = self._check_version()
        if v is None or v == SCHEMA_VERSION:
            return
        done = []
        try:
            self.db.execute("BEGIN IMMEDIATE")
            for n in range(v, SCHEMA_VERSION):
                what, sql = MIGRATIONS[n]
                for stmt in filter(None, (s.strip() for s in sql.split(";"))):
                    self.db.execute(stmt)
                done.append(what)
            self.db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION),))
            self.db.commit()
        except sqlite3.Error as err:
            self.db.rollback()
            self.db.close()
            raise OutputError(f"{self.path}: audit index schema version {v} could not be migrated to "
                              f"{SCHEMA_VERSION} ({err}); nothing was changed. Audit into another --out "
                              f"folder, or delete the index to rebuild it") from err
        self.migrated = (f"{self.path}: audit index migrated from schema version {v} to {SCHEMA_VERSION}: "
                         + "; ".join(done))
        warnings.warn(self.migrated, MigrationWarning, stacklevel=3)

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Index:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- runs --------------------------------------------------------------------------------

    def start_run(self, **fields: Any) -> int:
        fields.setdefault("started_at", time.time())
        fields.setdefault("status", "running")
        cols = ", ".join(fields)
        q = ", ".join("?" * len(fields))
        with self.db:
            cur = self.db.execute(f"INSERT INTO runs ({cols}) VALUES ({q})", list(fields.values()))
        return int(cur.lastrowid or 0)

    def finish_run(self, run_id: int, **fields: Any) -> None:
        fields.setdefault("finished_at", time.time())
        sets = ", ".join(f"{k} = ?" for k in fields)
        with self.db:
            self.db.execute(f"UPDATE runs SET {sets} WHERE run_id = ?", [*fields.values(), run_id])

    # -- sources -----------------------------------------------------------------------------

    def cached_hash(self, path: str, signature: str) -> str | None:
        row = self.db.execute("SELECT input_hash, signature FROM sources WHERE path = ?",
                              (path,)).fetchone()
        return row["input_hash"] if row and row["signature"] == signature else None

    def upsert_source(self, *, path: str, name: str, fmt: str, input_hash: str, size_bytes: int,
                      signature: str, key: str, run_id: int) -> None:
        with self.db:
            self.db.execute(
                "INSERT INTO sources VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(path) DO UPDATE SET "
                "name=excluded.name, format=excluded.format, input_hash=excluded.input_hash, "
                "size_bytes=excluded.size_bytes, signature=excluded.signature, key=excluded.key, "
                "last_run=excluded.last_run",
                (path, name, fmt, input_hash, size_bytes, signature, key, run_id))

    # -- results -----------------------------------------------------------------------------

    def status(self, key: str) -> tuple[str | None, str | None]:
        row = self.db.execute("SELECT status, error_class FROM results WHERE key = ?",
                              (key,)).fetchone()
        return (row["status"], row["error_class"]) if row else (None, None)

    def needs_work(self, key: str, *, retry_errors: bool = False) -> bool:
        """True unless the key is ``done``, or a deterministic ``error`` (and no retry asked)."""
        st, cls = self.status(key)
        if st == "done":
            return False
        if st == "error":
            return retry_errors or cls not in DETERMINISTIC_ERRORS
        return True  # never seen, or 'started' without 'done': redo

    def mark_started(self, key: str, *, run_id: int, **fields: Any) -> None:
        cols = ["key", "status", "run_id", "started_at", *fields]
        vals = [key, "started", run_id, time.time(), *fields.values()]
        upd = ", ".join(f"{c}=excluded.{c}" for c in cols[1:])
        with self.db:
            self.db.execute(
                f"INSERT INTO results ({', '.join(cols)}, attempts) VALUES "
                f"({', '.join('?' * len(cols))}, 1) ON CONFLICT(key) DO UPDATE SET {upd}, "
                f"attempts = attempts + 1, finished_at = NULL, error = NULL, error_class = NULL, "
                f"exit_code = NULL", vals)

    def record(self, key: str, result: dict[str, Any]) -> None:
        """Store a worker's result (``status`` done or error) and its findings, atomically."""
        f = result.get("findings") or {}
        row = {
            "status": result["status"], "finished_at": time.time(),
            "seconds": result.get("seconds"), "worker": result.get("worker"),
            "out_dir": result.get("out_dir"), "annotated": result.get("annotated"),
            "review": result.get("review"), "findings_json": result.get("findings_json"),
            "error_class": result.get("error_class"), "exit_code": result.get("exit_code"),
            "error": (f"{result['error']}\n{result['traceback']}" if result.get("traceback")
                      else result.get("error")),
            "risk": f.get("risk"), "band": f.get("band") if f else "unknown",
            "n_subtasks": len(f.get("subtasks", [])) if f else None,
            "n_violations": f.get("n_violations"), "n_failures": f.get("n_failures"),
            "min_ttr_s": f.get("min_ttr_s"), "n_quality": len(f.get("quality", [])) if f else None,
            "duration_s": f.get("duration_s"), "start_ns": f.get("start_ns"),
        }
        sets = ", ".join(f"{k} = ?" for k in row)
        with self.db:  # one transaction: findings and status land together or not at all
            for t in ("subtasks", "violations", "failures", "time_to_react", "quality"):
                self.db.execute(f"DELETE FROM {t} WHERE key = ?", (key,))
            self.db.execute(f"UPDATE results SET {sets} WHERE key = ?", [*row.values(), key])
            self.db.executemany("INSERT INTO subtasks VALUES (?, ?, ?, ?, ?)", [
                (key, str(s.get("id")), s.get("name"), s.get("count"), s.get("seconds"))
                for s in f.get("subtasks", [])])
            self.db.executemany("INSERT INTO violations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", [
                (key, v.get("subtask_id"), v.get("subtask"), v.get("parameter"), v.get("arm"),
                 v.get("bound"), v.get(Key.DECODING), v.get("unit"), v.get("count"), v.get("first_s"),
                 v.get("worst_excess")) for v in f.get("violations", [])])
            self.db.executemany("INSERT INTO failures VALUES (?, ?, ?, ?, ?)", [
                (key, x.get("t_s"), x.get("type"), x.get("method"), x.get("confidence"))
                for x in f.get("failures", [])])
            self.db.executemany("INSERT INTO time_to_react VALUES (?, ?, ?, ?, ?, ?, ?)", [
                (key, t.get("seconds"), t.get("failure_type"), t.get("parameter"), t.get(Key.DECODING),
                 t.get("violation_s"), t.get("t_s")) for t in f.get("time_to_react", [])])
            self.db.executemany("INSERT INTO quality VALUES (?, ?, ?, ?)", [
                (key, q.get("kind"), q.get("topic"), q.get("detail")) for q in f.get("quality", [])])

    # -- queries -----------------------------------------------------------------------------

    def query(self, name_or_sql: str, params: tuple[Any, ...] = (), *,
              timeout_s: float = QUERY_TIMEOUT_S) -> tuple[list[str], list[tuple]]:
        """Run a view by name (``v_risky_logs`` or ``risky_logs``) or one read-only statement
        (SELECT, WITH ... SELECT, VALUES); (columns, rows).

        Reads only: an SQLite authorizer denies everything but reading tables and views and
        calling functions (no ATTACH, PRAGMA, VACUUM INTO, writes or DDL), and the statement is
        interrupted after ``timeout_s`` seconds (a recursive CTE that never ends).

        Raises:
            InputError: an unknown view, a statement that is not a read, a failed or timed-out query.
        """
        from ctxlog.errors import InputError

        sql = name_or_sql.strip()
        if sql.isidentifier():
            name = sql if sql.startswith("v_") else f"v_{sql}"
            if name not in VIEWS:
                raise InputError(f"no view {sql!r}; views: {', '.join(sorted(VIEWS))} "
                                 f"(or pass a SELECT statement)")
            sql = f"SELECT * FROM {name}"
        first = sql.lstrip("( \t\r\n").split(None, 1)[0].upper() if sql.strip("( \t\r\n") else ""
        if first not in ("SELECT", "WITH", "VALUES"):
            raise InputError(f"--query runs read-only statements (SELECT, WITH ... SELECT, VALUES) or a "
                             f"view name; got {first or 'nothing'}: {sql}")
        deadline = time.monotonic() + timeout_s
        denied: list[str] = []

        def authorize(action: int, a: str | None, b: str | None, db: str | None, trigger: str | None) -> int:
            if action in _READ_ACTIONS:
                return sqlite3.SQLITE_OK
            if action == sqlite3.SQLITE_UPDATE and a == "sqlite_master":
                return sqlite3.SQLITE_IGNORE  # SQLite's own schema bookkeeping (the file is opened read-only)
            denied.append(" ".join(x for x in (_ACTION_NAMES.get(action, f"action {action}"), a) if x))
            return sqlite3.SQLITE_DENY

        self.db.set_authorizer(authorize)
        self.db.set_progress_handler(lambda: int(time.monotonic() > deadline), 10_000)
        try:
            cur = self.db.execute(sql, params)
            cols = [d[0] for d in cur.description or ()]
            rows = [tuple(r) for r in cur.fetchall()]
        except sqlite3.Error as err:
            if time.monotonic() > deadline:
                raise InputError(f"query stopped after the {timeout_s:g} s limit: {sql}") from None
            if denied:
                raise InputError(f"--query is read-only: {denied[0]} is not allowed: {sql}") from None
            raise InputError(f"query failed: {err}: {sql}") from err
        finally:
            self.db.set_authorizer(None)
            self.db.set_progress_handler(None, 0)
        return cols, rows

    def rows(self, sql: str, params: tuple[Any, ...] = ()) -> Iterator[dict[str, Any]]:
        for r in self.db.execute(sql, params):
            yield dict(r)

    def findings_of(self, key: str) -> dict[str, Any] | None:
        row = self.db.execute("SELECT findings_json FROM results WHERE key = ?", (key,)).fetchone()
        if not row or not row["findings_json"] or not Path(row["findings_json"]).exists():
            return None
        return json.loads(Path(row["findings_json"]).read_text())

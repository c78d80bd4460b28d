"""Audit machinery on real small logs: discovery, index, resume, parallelism, bad logs, report."""

from __future__ import annotations

import html.parser
import json
import sqlite3
from pathlib import Path

import pytest

from ctxlog.audit import (
    MARKER,
    Audit,
    AuditOptions,
    AuditTask,
    Index,
    Plan,
    content_hash,
    discover,
    read_findings,
    run_audit,
    with_stages,
)
from ctxlog.audit.findings import Findings, band

from .fixtures import (
    crashing_annotate,
    fake_annotate,
    fake_export,
    make_archive,
    model_file,
    write_log,
)

FN = with_stages(annotate=fake_annotate, export=fake_export)


@pytest.fixture()
def archive(tmp_path: Path) -> tuple[Path, Path, dict[str, Path]]:
    logs = make_archive(tmp_path / "archive")
    return tmp_path / "archive", model_file(tmp_path / "model.json"), logs


def _audit(arch: Path, model: Path, out: Path, **kw) -> object:
    kw.setdefault("workers", 2)
    kw.setdefault("log_fn", FN)
    return run_audit(arch, model, out, validate_model=False, **kw)


def _status(out: Path) -> dict[str, tuple[str, str | None]]:
    with Index(out / "audit.sqlite", readonly=True) as ix:
        return {r["log"]: (r["status"], r["error_class"]) for r in ix.rows("SELECT * FROM v_logs")}


def test_discover_skips_audit_outputs_and_parts(archive, tmp_path):
    arch, _, logs = archive
    out = arch / "audit_out"
    out.mkdir()
    (out / MARKER).write_text("x")
    write_log(out / "annotated.mcap", seed=9)
    old = arch / "old_audit"
    old.mkdir()
    (old / MARKER).write_text("x")
    write_log(old / "a.mcap", seed=10)
    (arch / "day1" / "half.mcap.part").write_bytes(b"partial")
    names = [s.name for s in discover(arch, exclude=[out])]
    assert names == sorted(names)
    assert set(names) == {"day1/clean1.mcap", "day1/clean2.mcap", "day1/garbage.mcap",
                          "day2/clean3.mcap", "day2/gappy.mcap", "day2/nested/faulty.mcap",
                          "day2/truncated.mcap"}


def test_content_hash_follows_bytes_not_names(archive, tmp_path):
    arch, _, logs = archive
    [s1] = [s for s in discover(arch) if s.name == "day1/clean1.mcap"]
    moved = tmp_path / "elsewhere" / "renamed.mcap"
    moved.parent.mkdir()
    moved.write_bytes(logs["clean1"].read_bytes())
    [s2] = discover(moved)
    assert content_hash(s1) == content_hash(s2)
    b = bytearray(moved.read_bytes())
    b[100] ^= 1
    moved.write_bytes(bytes(b))
    assert content_hash(discover(moved)[0]) != content_hash(s1)


def test_findings_and_risk(archive):
    _, _, logs = archive
    f = read_findings(logs["faulty"], source="faulty", fmt="mcap")
    assert f.n_violations == 5 and f.n_failures == 1 and f.min_ttr_s == pytest.approx(0.5)
    assert {v["parameter"] for v in f.violations} == {"z", "grasper"}
    assert all(v["subtask"] == "Carrying" for v in f.violations)
    assert [s["name"] for s in f.subtasks] == ["Reaching", "Grabbing the block", "Carrying",
                                              "Releasing"]
    # 10 per failure + 5 violations + 5 * (1 - 0.5 / 2) for the short warning
    assert f.risk() == pytest.approx(10 + 5 + 3.75)
    assert band(f.risk()) == "high"
    g = read_findings(logs["gappy"], source="gappy", fmt="mcap")
    assert {q["kind"] for q in g.quality} >= {"gap", "repairs"}
    assert g.n_failures == 0 and band(g.risk()) in ("low", "medium")
    clean = read_findings(logs["clean1"], source="c", fmt="mcap")
    assert clean.risk() == 0 and band(0.0) == "none" and clean.quality == []
    # no warning at all is worse than a short one
    nowarn = Findings("x", "mcap", failures=[{"t_s": 1.0, "type": "drop"}])
    assert nowarn.risk() == 15.0


def test_audit_records_every_log_and_bad_ones_do_not_stop_it(archive, tmp_path):
    arch, model, _ = archive
    out = tmp_path / "out"
    s = _audit(arch, model, out, options=AuditOptions(review=True))
    assert (s.sources, s.processed, s.skipped) == (7, 7, 0)
    st = _status(out)
    assert st["day2/truncated.mcap"] == ("error", "truncated")
    assert st["day1/garbage.mcap"] == ("error", "input")
    assert sum(v[0] == "done" for v in st.values()) == 5
    with Index(out / "audit.sqlite", readonly=True) as ix:
        cols, rows = ix.query("v_errors")
        errs = {r[0]: dict(zip(cols, r, strict=True)) for r in rows}
        assert "ctxlog recover" in errs["day2/truncated.mcap"]["error"]
        assert errs["day2/truncated.mcap"]["exit_code"] == 4
        assert errs["day1/garbage.mcap"]["exit_code"] == 3
        cols, rows = ix.query("v_risky_logs")
        order = [r[0] for r in rows]
        assert order[:2] == ["day1/garbage.mcap", "day2/truncated.mcap"]  # unknown risk first
        assert order[2] == "day2/nested/faulty.mcap"
        _, vio = ix.query("v_violations_by_subtask")
        assert {(r[0], r[1]) for r in vio} == {("Carrying", "z"), ("Carrying", "grasper")}
        _, ttr = ix.query("SELECT log, seconds FROM v_time_to_react")
        assert ttr == [("day2/nested/faulty.mcap", 0.5)]
        _, dq = ix.query("SELECT DISTINCT log, kind FROM v_data_quality")
        assert ("day2/gappy.mcap", "gap") in dq and ("day2/gappy.mcap", "repairs") in dq
        mode = ix.db.execute("PRAGMA journal_mode").fetchone()[0]
        assert mode == "wal"
    for lg in ("faulty", "clean1"):
        [d] = (out / "logs").glob(f"*{lg}*")
        assert (d / "annotated.mcap").exists() and (d / "review.rrd").exists()
        fj = json.loads((d / "findings.json").read_text())
        assert fj["source"].endswith(f"{lg}.mcap")
    assert not list(out.rglob("*.part"))


def test_second_run_skips_everything_and_changes_are_redone(archive, tmp_path):
    arch, model, logs = archive
    out = tmp_path / "out"
    _audit(arch, model, out)
    s2 = _audit(arch, model, out)
    assert (s2.processed, s2.skipped) == (0, 7)  # deterministic errors are not retried either
    s3 = _audit(arch, model, out, retry_errors=True)
    assert (s3.processed, s3.skipped) == (2, 5)
    logs["clean2"].unlink()
    write_log(logs["clean2"], seed=22)  # new content at the same path
    s4 = _audit(arch, model, out)
    assert (s4.processed, s4.skipped) == (1, 6)
    model.write_text(model.read_text() + " ")  # another model: everything is redone
    s5 = _audit(arch, model, out)
    assert s5.processed == 7


def test_interrupted_audit_resumes_and_redoes_half_done(archive, tmp_path):
    arch, model, _ = archive
    out = tmp_path / "out"
    a = Audit(arch, model, out, workers=2, log_fn=FN, validate_model=False)
    plan = a.plan()
    gen = a.execute(plan)
    first = next(gen)
    gen.close()  # what Ctrl-C does to the loop: workers stopped, run marked interrupted
    a.index.close()
    with sqlite3.connect(out / "audit.sqlite") as db:
        rows = dict(db.execute("SELECT source, status FROM results").fetchall())
        started = db.execute("SELECT out_dir FROM results WHERE status = 'started'").fetchall()
        runs = db.execute("SELECT status FROM runs").fetchall()
    assert runs == [("interrupted",)]
    assert rows[first["name"]] == first["status"]
    assert sorted(rows.values()) == sorted([first["status"], "started"])
    # the killed worker may have left a partial output behind
    Path(started[0][0]).mkdir(parents=True, exist_ok=True)
    (Path(started[0][0]) / "annotated.mcap.part").write_bytes(b"half written")
    s = _audit(arch, model, out)
    assert s.processed == 6  # everything but the one log that finished
    st = _status(out)
    assert sum(v[0] == "done" for v in st.values()) == 5
    assert all(v[0] != "started" for v in st.values())
    assert not list(out.rglob("*.part"))


def test_worker_crash_is_isolated(archive, tmp_path):
    arch, model, _ = archive
    write_log(arch / "day1" / "crash_me.mcap", seed=30)
    out = tmp_path / "out"
    s = _audit(arch, model, out, log_fn=with_stages(annotate=crashing_annotate))
    st = _status(out)
    assert st["day1/crash_me.mcap"] == ("error", "crash")
    assert sum(v[0] == "done" for v in st.values()) == 5
    assert s.errors == 3
    # crashes are retried on the next run (they may be transient)
    s2 = _audit(arch, model, out, log_fn=FN)
    assert s2.processed == 1 and _status(out)["day1/crash_me.mcap"][0] == "done"


def test_recover_option_salvages_truncated_logs(archive, tmp_path):
    arch, model, _ = archive
    out = tmp_path / "out"
    _audit(arch, model, out, options=AuditOptions(recover=True))
    assert _status(out)["day2/truncated.mcap"] == ("done", None)
    with Index(out / "audit.sqlite", readonly=True) as ix:
        _, rows = ix.query("SELECT kind, detail FROM v_data_quality WHERE log = 'day2/truncated.mcap'")
    assert rows and rows[0][0] == "truncated" and "recovered" in rows[0][1]


class _Checker(html.parser.HTMLParser):
    VOID = frozenset({"meta", "img", "br", "hr", "link", "input"})

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.links: list[str] = []
        self.imgs: list[str] = []
        self.ids: set[str] = set()
        self.errors: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "img":
            self.imgs.append(a["src"])
        if tag == "a" and "href" in a:
            self.links.append(a["href"])
        if tag in ("script", "link"):
            self.errors.append(f"external resource tag <{tag}>")
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
        else:
            self.stack.pop()


def test_report_is_well_formed_and_links_resolve(archive, tmp_path):
    arch, model, _ = archive
    out = tmp_path / "out"
    s = _audit(arch, model, out, options=AuditOptions(review=True))
    page = Path(s.report["html"])
    p = _Checker()
    p.feed(page.read_text())
    p.close()
    assert not p.errors and p.stack == []
    assert len(p.imgs) == 4
    for src in p.imgs:
        assert not src.startswith(("http:", "https:", "//")) and (out / src).is_file()
    assert any(x.endswith("annotated.mcap") for x in p.links)
    assert any(x.endswith(".rrd") for x in p.links)
    for href in p.links:
        if href.startswith("#"):
            assert href[1:] in p.ids, href
        else:
            assert (out / href).exists(), href
    md = (out / "report.md").read_text()
    assert "day2/nested/faulty.mcap" in md and "truncated" in md
    import csv

    rows = list(csv.DictReader((out / "report.csv").open()))
    assert len(rows) == 7 and rows[2]["log"] == "day2/nested/faulty.mcap"
    assert rows[2]["band"] == "high"


def test_cli_audit_query_and_exit_codes(archive, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import ctxlog.audit.runner as runner
    from ctxlog.cli.app import app
    from ctxlog.errors import EXIT_FINDINGS

    arch, model, _ = archive
    out = tmp_path / "out"
    orig = runner.Audit.__init__

    def init(self, *a, **kw):
        kw.update(log_fn=FN, validate_model=False)
        orig(self, *a, **kw)

    monkeypatch.setattr(runner.Audit, "__init__", init)
    cli = CliRunner()
    r = cli.invoke(app, ["audit", str(arch), "--model", str(model), "--out", str(out), "-j", "2"])
    assert r.exit_code == 0, r.output
    r = cli.invoke(app, ["audit", str(arch), "--model", str(model), "--out", str(out),
                         "--fail-on-findings", "--json"])
    assert r.exit_code == EXIT_FINDINGS
    assert json.loads(r.stdout)["skipped"] == 7
    r = cli.invoke(app, ["audit", "--out", str(out), "--query", "v_risky_logs", "--json"])
    assert r.exit_code == 0
    assert json.loads(r.stdout)[2]["log"] == "day2/nested/faulty.mcap"
    r = cli.invoke(app, ["audit", "--out", str(out), "--query",
                         "SELECT COUNT(*) AS n FROM v_logs WHERE status = 'done'", "--json"])
    assert json.loads(r.stdout) == [{"n": 5}]
    r = cli.invoke(app, ["audit", "--out", str(out), "--query", "nonsense_view"])
    assert r.exit_code == 3
    r = cli.invoke(app, ["audit", "--out", str(out), "--query", "DELETE FROM results"])
    assert r.exit_code == 3  # the index is opened read-only for queries


def _signature(out: Path) -> list[tuple]:
    with Index(out / "audit.sqlite", readonly=True) as ix:
        _, rows = ix.query("SELECT log, status, error_class, risk, n_violations, n_failures, "
                           "min_ttr_s, n_quality FROM v_logs ORDER BY log")
    return rows


def test_dask_cluster_gives_the_same_results(archive, tmp_path):
    import cloudpickle
    from dask.distributed import LocalCluster

    from . import fixtures

    cloudpickle.register_pickle_by_value(fixtures)
    arch, model, _ = archive
    _audit(arch, model, tmp_path / "local", workers=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        _audit(arch, model, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert _signature(tmp_path / "dask") == _signature(tmp_path / "local")
    with Index(tmp_path / "dask" / "audit.sqlite", readonly=True) as ix:
        _, runs = ix.query("SELECT scheduler FROM runs")
    assert runs[0][0].startswith("tcp://127.0.0.1:")


_RUN = """
import sys
from ctxlog.audit import run_audit, with_stages
from tests.audit.fixtures import slow_annotate
run_audit(sys.argv[1], sys.argv[2], sys.argv[3], workers=2, validate_model=False,
          log_fn=with_stages(annotate=slow_annotate))
"""


@pytest.mark.parametrize("sig", ["SIGINT", "SIGKILL"])
def test_killed_audit_process_resumes_with_nothing_lost(archive, tmp_path, sig):
    import os
    import signal
    import subprocess
    import sys
    import time

    arch, model, _ = archive
    out = tmp_path / "out"
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, "-c", _RUN, str(arch), str(model), str(out)],
                            cwd=repo, env={**os.environ, "CTXLOG_TEST_SLEEP": "1.0"})
    db = out / "audit.sqlite"
    deadline = time.monotonic() + 120
    n_done = 0
    while time.monotonic() < deadline and proc.poll() is None:  # wait for the first finished log
        if db.exists():
            try:
                with sqlite3.connect(db) as c:
                    n_done = c.execute("SELECT COUNT(*) FROM results WHERE status != 'started'"
                                       ).fetchone()[0]
            except sqlite3.Error:
                n_done = 0
            if n_done:
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the audit finished before it could be interrupted"
    proc.send_signal(getattr(signal, sig))
    proc.wait(timeout=60)
    with sqlite3.connect(db) as c:
        finished = c.execute("SELECT COUNT(*) FROM results WHERE status != 'started'").fetchone()[0]
        unfinished = c.execute("SELECT COUNT(*) FROM results WHERE status = 'started'").fetchone()[0]
        run = c.execute("SELECT status FROM runs").fetchone()[0]
    assert 1 <= finished < 7 and unfinished >= 1
    assert run == ("interrupted" if sig == "SIGINT" else "running")
    s = _audit(arch, model, out)
    assert s.processed == 7 - finished
    st = _status(out)
    assert sum(v[0] == "done" for v in st.values()) == 5
    assert all(v[0] != "started" for v in st.values())


def test_one_audit_per_output_directory(archive, tmp_path):
    from ctxlog.errors import OutputError

    arch, model, _ = archive
    a = Audit(arch, model, tmp_path / "out", log_fn=FN, validate_model=False)
    a.plan()
    with pytest.raises(OutputError, match="another `ctxlog audit`"):
        Audit(arch, model, tmp_path / "out", log_fn=FN, validate_model=False).plan()
    for _ in a.execute(Plan()):
        pass
    a.finish()
    assert Audit(arch, model, tmp_path / "out", log_fn=FN, validate_model=False).plan().skipped == 0


def test_ros_bags_are_discovered_converted_and_audited(tmp_path):
    pytest.importorskip("converters.rosbag")
    bags = pytest.importorskip("tests.converters.test_rosbag")  # the converter's own bag writers
    from rosbags.rosbag2 import StoragePlugin

    arch = tmp_path / "archive"
    (arch / "ros1").mkdir(parents=True)
    bags.write_ros1(arch / "ros1" / "run.bag")
    bags.write_ros2(arch / "ros2_sqlite")
    bags.write_ros2(arch / "ros2_mcap", storage=StoragePlugin.MCAP)
    model = model_file(tmp_path / "model.json")
    out = tmp_path / "out"
    s = _audit(arch, model, out)
    st = _status(out)
    assert s.sources == 3 and set(st) == {"ros1/run.bag", "ros2_sqlite", "ros2_mcap"}, st
    assert all(v == ("done", None) for v in st.values()), st
    with Index(out / "audit.sqlite", readonly=True) as ix:
        rows = list(ix.rows("SELECT log, format, out_dir FROM v_logs"))
    for r in rows:
        assert r["format"] == "rosbag"
        assert (Path(r["out_dir"]) / "converted.mcap").is_file()
    # the bag folder's files are hashed together: touching one file's bytes redoes that bag only
    db3 = next((arch / "ros2_sqlite").glob("*.db3"))
    db3.write_bytes(db3.read_bytes() + b"\0")
    s2 = _audit(arch, model, out)
    assert s2.processed == 1


def test_cli_usage_and_input_errors(tmp_path):
    from typer.testing import CliRunner

    from ctxlog.cli.app import app

    cli = CliRunner()
    assert cli.invoke(app, ["audit", str(tmp_path)]).exit_code == 2  # no --model
    assert cli.invoke(app, ["audit", "-m", "m.json"]).exit_code == 2  # no archive
    model = model_file(tmp_path / "model.json")
    r = cli.invoke(app, ["audit", str(tmp_path / "nope"), "-m", str(model), "-o", str(tmp_path / "o")])
    assert r.exit_code == 3
    r = cli.invoke(app, ["audit", "--query", "v_risky_logs", "-o", str(tmp_path / "none")])
    assert r.exit_code == 5


def test_planned_tasks_survive_json_and_older_tasks_get_default_options(archive, tmp_path):
    arch, model, _ = archive
    a = Audit(arch, model, tmp_path / "out", options=AuditOptions(margin=2.0), log_fn=FN, validate_model=False)
    plan = a.plan()
    try:
        assert plan.todo and all(Path(p).is_absolute() for t in plan.todo for p in t.paths)
        t = plan.todo[0]
        assert AuditTask.from_json(json.loads(json.dumps(t.to_json()))) == t
        old = t.to_json()
        del old["options"]["vision_mode"], old["options"]["risk_sha256"]  # a task from before those options
        back = AuditTask.from_json(old)
        assert back.options.margin == 2.0 and back.options.vision_mode == "full" and back.key == t.key
    finally:
        for _ in a.execute(Plan()):
            pass
        a.finish()

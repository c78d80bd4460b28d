"""The real pipeline (converters -> analyzer -> findings -> report) on copies of sample_logs/."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from ctxlog.analysis import learn
from ctxlog.audit import Index, discover, run_audit

pytestmark = pytest.mark.slow


def _need_sample_logs(sample_logs: Path) -> None:
    """The sample logs ship with the repository: a missing one is a failure, not a skip."""
    logs = sorted(sample_logs.glob("*.mcap"))
    assert any(p.name.startswith("F") for p in logs) and any(p.name.startswith("S") for p in logs), \
        f"{sample_logs}: expected the shipped fault-free (S*) and faulty (F*) sample logs, found {[p.name for p in logs]}"


def _faulty(path: Path) -> bool:
    from ctxlog.log import LogReader

    with LogReader(path) as r:
        return r.has("/truth/fault") or "fault" in path.name.lower()


def test_audit_sample_logs_end_to_end(sample_logs, tmp_path):
    _need_sample_logs(sample_logs)

    arch = tmp_path / "archive"
    shutil.copytree(sample_logs, arch, ignore=shutil.ignore_patterns("audit_out*", "*.rrd"))
    srcs = [s for s in discover(arch) if s.primary.suffix == ".mcap"]
    faulty = {s.name for s in srcs if _faulty(s.primary)}
    clean = [s.primary for s in srcs if s.name not in faulty]
    assert faulty and clean
    model = tmp_path / "model.json"
    existing = sorted(sample_logs.glob("*model*.json"))
    if existing:
        shutil.copy(existing[0], model)
    else:
        learn(clean).save(model)
    out = tmp_path / "audit_out"
    s1 = run_audit(arch, model, out, workers=2)
    assert s1.sources == len(discover(arch)) and s1.errors == 0
    with Index(out / "audit.sqlite", readonly=True) as ix:
        rows = list(ix.rows("SELECT * FROM v_risky_logs"))
    assert all(r["status"] == "done" for r in rows)
    top = [r["log"] for r in rows[:len(faulty)]]
    flagged = {r["log"] for r in rows if (r["n_failures"] or 0) + (r["n_violations"] or 0) > 0}
    assert flagged & faulty, "no faulty log shows a violation or a failure"
    assert set(top) & faulty, "faulty logs are not ranked at the top"
    for r in rows:
        assert Path(r["annotated"]).is_file()
    assert (out / "report.html").is_file()
    s2 = run_audit(arch, model, out, workers=2)
    assert (s2.processed, s2.skipped) == (0, s1.sources)
    # coarse-to-fine vision is another key (every log redone) and finds the same failures
    from ctxlog.audit import AuditOptions

    s3 = run_audit(arch, model, tmp_path / "audit_coarse", workers=2, options=AuditOptions(vision_mode="coarse"))
    assert s3.processed == s1.sources and s3.errors == 0
    with Index(tmp_path / "audit_coarse" / "audit.sqlite", readonly=True) as ix:
        coarse = {r["log"]: r["n_failures"] for r in ix.rows("SELECT * FROM v_risky_logs")}
    assert coarse == {r["log"]: r["n_failures"] for r in rows}
    assert any(coarse.values())


@pytest.mark.shared
def test_audit_real_jigsaws_trials_through_the_converter(shared_data, tmp_path):
    """Real JIGSAWS recordings: discovered as trials, converted, annotated, reported, resumed."""
    from converters.api import convert

    src = shared_data / "JIGSAWS_Knot_Tying"
    arch = tmp_path / "archive" / "jigsaws"
    kin = sorted((src / "kinematics" / "AllGestures").glob("*.txt"))[:4]
    for sub in ("kinematics/AllGestures", "transcriptions"):
        (arch / sub).mkdir(parents=True)
        for k in kin:
            f = src / sub / k.name
            if f.exists():
                shutil.copy(f, arch / sub / k.name)
    if (src / "meta_file_Knot_Tying.txt").exists():
        shutil.copy(src / "meta_file_Knot_Tying.txt", arch)
    train = []
    for k in kin:
        convert(arch / "kinematics" / "AllGestures" / k.name, tmp_path / f"{k.stem}.mcap")
        train.append(tmp_path / f"{k.stem}.mcap")
    model = tmp_path / "model.json"
    learn(train, vision=False).save(model)
    (tmp_path / "archive" / "broken.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 40)
    out = tmp_path / "out"
    s1 = run_audit(tmp_path / "archive", model, out, workers=2)
    assert s1.sources == 5 and s1.processed == 5 and s1.errors == 1
    with Index(out / "audit.sqlite", readonly=True) as ix:
        rows = {r["log"]: r for r in ix.rows("SELECT * FROM v_logs")}
    assert rows["broken.bag"]["status"] == "error"
    assert rows["broken.bag"]["exit_code"] == 3
    done = [r for r in rows.values() if r["status"] == "done"]
    assert len(done) == 4 and all(r["format"] == "jigsaws" for r in done)
    assert all(Path(r["annotated"]).is_file() for r in done)
    s2 = run_audit(tmp_path / "archive", model, out, workers=2)
    assert (s2.processed, s2.skipped) == (0, 5)

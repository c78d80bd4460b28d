"""Issue 14, items 2, 6 and 7: an audit lists every file it finds with its own result or error,
whatever its name or link, never ends with exit 1, and de-duplication by content never shows one
file's error for another."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.audit import AuditOptions, Index, discover, run_audit, with_stages
from ctxlog.cli.app import app

from ..audit.fixtures import fake_annotate, fake_export, model_file, write_log
from ..converters.fixtures import raven_state, write_raven_csv
from . import mutate

FN = with_stages(annotate=fake_annotate, export=fake_export)
BAD = os.fsdecode(b"bad\xffname.mcap")  # a name whose bytes are not UTF-8


def _rows(out: Path) -> dict[str, dict]:  # type: ignore[type-arg]
    with Index(out / "audit.sqlite", readonly=True) as ix:
        return {r["log"]: dict(r) for r in ix.rows("SELECT * FROM v_logs")}


@pytest.fixture
def hostile(tmp_path: Path) -> Path:
    arch = tmp_path / "archive"
    (arch / "sub").mkdir(parents=True)
    outside = tmp_path / "outside"
    outside.mkdir()
    write_log(arch / "good.mcap", seed=1)
    write_log(arch / BAD, seed=2)
    write_log(outside / "elsewhere.mcap", seed=3)
    (arch / "empty.mcap").write_bytes(b"")
    (arch / "dangling.mcap").symlink_to(tmp_path / "missing" / "x.mcap")
    (arch / "loop1.mcap").symlink_to("loop2.mcap")
    (arch / "loop2.mcap").symlink_to("loop1.mcap")
    (arch / "linked").symlink_to(outside, target_is_directory=True)  # a directory link
    (arch / "sub" / "up").symlink_to("..", target_is_directory=True)  # back into the archive
    (arch / "sub" / "filelink.mcap").symlink_to(outside / "elsewhere.mcap")
    csv = write_raven_csv(tmp_path / "plain.csv", raven_state(400))
    (arch / "excel.csv").write_bytes(b"\xef\xbb\xbf" + csv.read_bytes())  # Excel's UTF-8 with BOM
    (arch / "utf16.csv").write_bytes(csv.read_text().encode("utf-16"))
    return arch


def test_every_file_is_listed_with_its_own_result(hostile: Path, tmp_path: Path) -> None:
    names = {s.name: s.format for s in discover(hostile)}
    assert set(names) == {"good.mcap", "bad\\xffname.mcap", "empty.mcap", "dangling.mcap", "loop1.mcap",
                          "loop2.mcap", "linked/elsewhere.mcap", "sub/filelink.mcap", "excel.csv",
                          "utf16.csv"}
    assert names["excel.csv"] == "raven-csv"
    out = tmp_path / "out"
    s = run_audit(hostile, model_file(tmp_path / "m.json"), out, workers=1, log_fn=FN, validate_model=False)
    rows = _rows(out)
    assert set(rows) == set(names) and s.sources == len(names)
    done = {n for n, r in rows.items() if r["status"] == "done"}
    assert done == {"good.mcap", "bad\\xffname.mcap", "linked/elsewhere.mcap", "sub/filelink.mcap", "excel.csv"}
    err = {n: r["error"] for n, r in rows.items() if r["status"] == "error"}
    assert "dangling symbolic link" in err["dangling.mcap"] and "dangling.mcap" in err["dangling.mcap"]
    assert "empty.mcap" in err["empty.mcap"] and "not an MCAP file" in err["empty.mcap"]
    assert all("symbolic link loop" in err[n] and n in err[n] for n in ("loop1.mcap", "loop2.mcap"))
    assert "UTF-16" in err["utf16.csv"]
    assert all(rows[n]["error_class"] != "internal" for n in err)
    report = (out / "report.md").read_text(encoding="utf-8")
    assert all(n in report for n in rows)


def test_cli_audit_of_a_hostile_archive_exits_0(hostile: Path, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import ctxlog.audit.runner as runner_mod

    orig = runner_mod.Audit.__init__

    def init(self, *a, **kw):  # type: ignore[no-untyped-def]
        kw.update(log_fn=FN, validate_model=False)
        orig(self, *a, **kw)

    monkeypatch.setattr(runner_mod.Audit, "__init__", init)
    res = CliRunner().invoke(app, ["audit", str(hostile), "-m", str(model_file(tmp_path / "m.json")),
                                   "-o", str(tmp_path / "out"), "-j", "1", "--no-vision"])
    assert res.exit_code == 0, res.output
    assert "internal error" not in res.output and "Traceback" not in res.output


def test_same_bytes_never_share_an_error_text(tmp_path: Path) -> None:
    arch = tmp_path / "archive"
    arch.mkdir()
    (arch / "empty.mcap").write_bytes(b"")
    (arch / "dangling.mcap").symlink_to(tmp_path / "nowhere.mcap")
    (arch / "a.mcap").write_bytes(b"not an mcap\n" * 4)
    (arch / "b.mcap").write_bytes(b"not an mcap\n" * 4)
    out = tmp_path / "out"
    run_audit(arch, model_file(tmp_path / "m.json"), out, workers=1, log_fn=FN, validate_model=False)
    rows = _rows(out)
    assert "empty.mcap" not in rows["dangling.mcap"]["error"] and "dangling" in rows["dangling.mcap"]["error"]
    from ctxlog.audit.report import collect

    with Index(out / "audit.sqlite", readonly=True) as ix:
        shown = {lg["log"]: lg["error"] for lg in collect(ix)["logs"]}
    assert str(arch / "a.mcap") in shown["a.mcap"] and str(arch / "b.mcap") in shown["b.mcap"]
    assert str(arch / "a.mcap") not in shown["b.mcap"] and "same bytes as a.mcap" in shown["b.mcap"]
    md = (out / "report.md").read_text()
    assert f"{arch / 'b.mcap'}: not an MCAP file" in md


def test_damaged_chunks_are_an_error_or_a_recovered_finding(f1_small: Path, model_file: Path,
                                                            tmp_path: Path) -> None:
    arch = tmp_path / "archive"
    arch.mkdir()
    c = mutate.first_chunk(f1_small, "/kinematics/left")
    mutate.flip(f1_small, arch / "flipped.mcap", c.data_at + c.data_len // 2)
    opts = AuditOptions(vision=False)
    run_audit(arch, model_file, tmp_path / "out", workers=1, options=opts)
    r = _rows(tmp_path / "out")["flipped.mcap"]
    assert r["status"] == "error" and r["error_class"] == "input" and r["exit_code"] == 3
    assert f"byte offset {c.offset}" in r["error"]
    run_audit(arch, model_file, tmp_path / "out2", workers=1, options=AuditOptions(vision=False, recover=True))
    r = _rows(tmp_path / "out2")["flipped.mcap"]
    assert r["status"] == "done", r
    with Index(tmp_path / "out2" / "audit.sqlite", readonly=True) as ix:
        q = [dict(x) for x in ix.rows("SELECT * FROM v_data_quality")]
    assert [x["kind"] for x in q if x["kind"] == "damaged"] == ["damaged"]
    assert any(f"{c.messages} messages lost" in x["detail"] for x in q)


def test_a_damaged_chunk_the_analysis_does_not_read_is_a_quality_finding(f1_small: Path, model_file: Path,
                                                                         tmp_path: Path) -> None:
    arch = tmp_path / "archive"
    arch.mkdir()
    c = next(c for c in mutate.chunks(f1_small) if c.topics == ("/camera/endoscope",))  # video only
    mutate.flip(f1_small, arch / "video_flipped.mcap", c.data_at + c.data_len // 2)
    run_audit(arch, model_file, tmp_path / "out", workers=1, options=AuditOptions(vision=False))
    assert _rows(tmp_path / "out")["video_flipped.mcap"]["status"] == "done"
    with Index(tmp_path / "out" / "audit.sqlite", readonly=True) as ix:
        q = [dict(x) for x in ix.rows("SELECT * FROM v_data_quality WHERE kind = 'damaged'")]
    assert len(q) == 1 and q[0]["topic"] == "/camera/endoscope" and f"byte offset {c.offset}" in q[0]["detail"]


def test_a_folder_that_cannot_be_listed_gets_its_own_row(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    arch = tmp_path / "archive"
    (arch / "locked").mkdir(parents=True)
    write_log(arch / "good.mcap", seed=1)
    write_log(arch / "locked" / "hidden.mcap", seed=2)
    real_scandir = os.scandir

    def scandir(path=".") -> object:  # type: ignore[no-untyped-def]  # as for a folder without r/x permission
        if Path(path).name == "locked":
            raise PermissionError(13, "Permission denied", str(path))
        return real_scandir(path)

    monkeypatch.setattr(os, "scandir", scandir)
    out = tmp_path / "out"
    run_audit(arch, model_file(tmp_path / "m.json"), out, workers=1, log_fn=FN, validate_model=False)
    rows = _rows(out)
    assert rows["good.mcap"]["status"] == "done"
    assert rows["locked"]["status"] == "error" and "cannot be read" in rows["locked"]["error"]

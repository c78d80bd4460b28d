"""One time format per command (issue #18, item 4): every command that prints times prints them
as seconds from the log's start in its tables, lines and warnings (as `ctxlog info` does), never
as epoch nanoseconds; only a header line may anchor the log's start in UTC."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.analysis import learn
from ctxlog.cli.app import app
from ctxlog.errors import EXIT_FINDINGS, EXIT_OK
from ctxlog.log import LogReader

pytestmark = pytest.mark.slow

# an integer of 16+ digits is a nanosecond timestamp (epoch ns have 19 digits since 2001)
EPOCH_NS = re.compile(r"(?<![\d.])\d{16,}(?![\d.])")
UTC_HEADER = re.compile(r"(?:^\s*|log start )\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{3}(?: -> \d{4}-\d\d-\d\d "
                        r"\d\d:\d\d:\d\d\.\d{3})? UTC")


def _run(*args: str) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code in (EXIT_OK, EXIT_FINDINGS), (args, res.exit_code, res.output)
    return res.stdout + res.stderr


def _check(text: str, what: str) -> None:
    assert not EPOCH_NS.search(text), f"{what} prints an epoch-ns time: {EPOCH_NS.search(text)[0]}\n{text}"
    for line in text.splitlines():
        if "UTC" in line:
            assert UTC_HEADER.search(line), f"{what}: a UTC time outside the one header line: {line!r}"
    assert sum("UTC" in line for line in text.splitlines()) <= 1, f"{what}: more than one UTC line\n{text}"


@pytest.fixture(scope="module")
def work(sample_logs: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A model learned from three shipped fault-free logs, and the shipped grasper-fault log annotated."""
    d = tmp_path_factory.mktemp("time_format")
    clean = [sample_logs / f"S{k}_T1.mcap" for k in (1, 2, 3)]
    assert all(p.is_file() for p in clean), "the shipped sample logs are missing"
    model = d / "model.json"
    learn(clean).save(model)
    return {"dir": d, "model": model, "faulty": sample_logs / "F1_grasper_open.mcap", "clean": clean[0]}


def test_info_annotate_cut_review_monitor_print_seconds(work: dict[str, Path]) -> None:
    d, f = work["dir"], work["faulty"]
    with LogReader(f) as r:
        dur = (r.end_ns - r.start_ns) / 1e9
    text = _run("info", str(f))
    _check(text, "info")
    assert re.search(rf"\({dur:.3f} s\)", text)

    ann = d / "F1_ann.mcap"
    text = _run("annotate", str(f), "-m", str(work["model"]), "-o", str(ann), "--margin", "0")
    _check(text, "annotate")
    assert "failures: " in text and re.search(r"^\s+\d+\.\d{3} s  [\w-]+ \(", text, re.MULTILINE), text
    text = _run("cut", str(ann), "-o", str(d / "cut.mcap"), "--start", "2", "--end", "6")
    _check(text, "cut")
    assert "2.000 s .." in text
    text = _run("review", str(ann), "-o", str(d / "F1.rrd"))
    _check(text, "review")
    text = _run("monitor", str(f), "-m", str(work["model"]), "--margin", "0", "-o", str(d / "mon.mcap"))
    _check(text, "monitor")
    assert re.search(r"^\s*\d+\.\d{3} s  violation", text, re.MULTILINE), text


def test_inject_and_audit_print_seconds(work: dict[str, Path]) -> None:
    d = work["dir"]
    text = _run("inject", str(work["clean"]), str(d / "inj.mcap"), "-t", "jump", "-m", "0.02",
                "--start", "3", "-d", "1", "--seed", "1")
    _check(text, "inject")
    arch = d / "archive"
    arch.mkdir()
    shutil.copy(work["faulty"], arch / "F1.mcap")
    text = _run("audit", str(arch), "-m", str(work["model"]), "-o", str(d / "audit"), "--margin", "0",
                "-j", "1")
    _check(text, "audit")
    _check((d / "audit" / "report.md").read_text(), "the audit's report.md")
    _check((d / "audit" / "report.csv").read_text().replace("start_ns", ""), "the audit's report.csv")


def test_recover_prints_seconds_from_the_log_start(work: dict[str, Path]) -> None:
    d, f = work["dir"], work["faulty"]
    data = f.read_bytes()
    crashed = d / "crashed.mcap"
    crashed.write_bytes(data[: int(len(data) * 0.7)])
    with LogReader(f) as r:
        t0 = r.start_ns
    text = _run("recover", str(crashed), str(d / "recovered.mcap"))
    _check(text, "recover")
    with LogReader(d / "recovered.mcap") as r:
        last = r.end_ns
    assert f"last good timestamp: {(last - t0) / 1e9:.3f} s" in text, text
    # a damaged chunk in the middle: its span is given in seconds from the start too
    from mcap.reader import SeekingReader

    with open(f, "rb") as fh:
        chunks = sorted(SeekingReader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2
    c = chunks[1]
    bad = bytearray(data)
    mid = c.chunk_start_offset + c.chunk_length // 2
    bad[mid:mid + 64] = bytes(64)
    damaged = d / "damaged.mcap"
    damaged.write_bytes(bytes(bad))
    text = _run("recover", str(damaged), str(d / "recovered2.mcap"))
    _check(text, "recover (damaged chunk)")
    span = f"{(c.message_start_time - t0) / 1e9:.3f} s -> {(c.message_end_time - t0) / 1e9:.3f} s"
    assert f"chunk at byte {c.chunk_start_offset}: {span}" in text, text


def test_convert_repairs_give_seconds_from_the_first_sample(tmp_path: Path) -> None:
    from tests.converters.fixtures import raven_state, write_raven_csv

    st = raven_state(1000)
    st["runlevel"][:] = 3
    src = write_raven_csv(tmp_path / "bad.csv", st)
    lines = src.read_text().splitlines()
    lines[101] = lines[100]  # data row 101 repeats row 100's stamp (t[99])
    lines[200], lines[201] = lines[201], lines[200]  # one step backwards
    cells = lines[300].split(",")
    cells[8] = "nan"
    lines[300] = ",".join(cells)
    src.write_text("\n".join(lines) + "\n")
    text = _run("convert", str(src), "-o", str(tmp_path / "bad.mcap"))
    _check(text, "convert")
    t = st["stamp"]
    for what in (f"repeats the previous one (at {(t[99] - t[0]) / 1e9:.3f} s)",
                 f"go backwards (first at {(t[199] - t[0]) / 1e9:.3f} s)",
                 f"(expected finite numbers) at {(t[299] - t[0]) / 1e9:.3f} s"):
        assert what in " ".join(text.split()), (what, text)

"""Issue 14, items 4, 5 and 7 (converter side): non-finite cells are dropped and counted (an
error under --strict), negative times are a clear error naming the line, no .part is left
behind, and a CSV saved with a UTF-8 byte-order mark converts like the plain one."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import converters
from converters.errors import BadInputError, StrictModeError
from ctxlog.cli.app import app
from ctxlog.log import LogReader, Topic

from ..converters.fixtures import T0, raven_state, write_frame_times, write_raven_csv, write_video

runner = CliRunner()


def _csv(tmp_path: Path, n: int = 1500) -> tuple[Path, list[str]]:
    src = write_raven_csv(tmp_path / "run.csv", raven_state(n))
    return src, src.read_text().splitlines()


def _edit(path: Path, lines: list[str], line_no: int, column: str, value: str) -> Path:
    """Set one cell (1-based line number, header on line 1)."""
    col = lines[0].split(",").index(column)
    row = lines[line_no - 1].split(",")
    row[col] = value
    out = list(lines)
    out[line_no - 1] = ",".join(row)
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")
@pytest.mark.parametrize("value", ["inf", "-inf", "1e308", "-1e300", "nan"])
def test_non_finite_cells_are_dropped_and_counted(tmp_path: Path, value: str) -> None:
    src, lines = _csv(tmp_path)
    _edit(src, lines, 500, "field.pos1", value)
    rep = converters.convert(src, tmp_path / "out.mcap")
    assert next(it["detail"] for it in rep.repairs if it["kind"] == "dropped_nan_rows").startswith(
        "dropped 1 rows")
    with LogReader(tmp_path / "out.mcap") as r:
        k = r.kinematics(Topic.KIN_LEFT)
    assert np.isfinite(k.position).all() and np.abs(k.position).max() < 1.0
    with pytest.raises(StrictModeError, match="infinite"):
        converters.convert(src, tmp_path / "strict.mcap", strict=True)
    assert not list(tmp_path.glob("*.part")) and not (tmp_path / "strict.mcap").exists()


def test_negative_stamp_names_the_line(tmp_path: Path) -> None:
    src, lines = _csv(tmp_path)
    _edit(src, lines, 700, "field.hdr.stamp", "-5")
    before = hashlib.sha256(src.read_bytes()).hexdigest()
    res = runner.invoke(app, ["convert", str(src), "-o", str(tmp_path / "out.mcap")])
    assert res.exit_code == 3, res.output
    assert "line 700" in res.output and "negative" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "out.mcap").exists() and not list(tmp_path.glob("*.part"))
    assert hashlib.sha256(src.read_bytes()).hexdigest() == before


def test_negative_frame_time_names_the_line(tmp_path: Path) -> None:
    src, _ = _csv(tmp_path)
    write_video(tmp_path / "run.avi", 30)
    times = T0 + 20_000_000 + np.arange(30) * 33_333_333
    times[7] = -1
    write_frame_times(tmp_path / "run_frames.csv", times)
    with pytest.raises(BadInputError, match=r"line 9: frame time -1 ns is negative"):
        converters.convert(src, tmp_path / "out.mcap")
    assert not list(tmp_path.glob("*.part")) and not (tmp_path / "out.mcap").exists()


@pytest.mark.parametrize("fps", ["nan", "0", "-30", "inf"])
def test_bad_video_fps_is_refused_without_a_part_file(tmp_path: Path, fps: str) -> None:
    src, _ = _csv(tmp_path)
    video = write_video(tmp_path / "clip.avi", 10)
    res = runner.invoke(app, ["convert", str(src), "-o", str(tmp_path / "out.mcap"), "--video", str(video),
                              "--video-start-ns", str(T0), "--video-fps", fps])
    assert res.exit_code == 3 and "--video-fps" in res.output, res.output
    assert not list(tmp_path.glob("*.part")) and not (tmp_path / "out.mcap").exists()


def test_utf8_bom_csv_converts_like_the_plain_one(tmp_path: Path) -> None:
    src, _ = _csv(tmp_path)
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + src.read_bytes())
    assert converters.detect(bom) == "raven-csv"
    converters.convert(src, tmp_path / "a.mcap")
    converters.convert(bom, tmp_path / "b.mcap")
    with LogReader(tmp_path / "a.mcap") as a, LogReader(tmp_path / "b.mcap") as b:
        ka, kb = a.kinematics(Topic.KIN_LEFT), b.kinematics(Topic.KIN_LEFT)
    np.testing.assert_array_equal(ka.t_ns, kb.t_ns)
    np.testing.assert_array_equal(ka.position, kb.position)


def test_utf16_csv_is_named(tmp_path: Path) -> None:
    src, _ = _csv(tmp_path, 200)
    u16 = tmp_path / "u16.csv"
    u16.write_bytes(src.read_text().encode("utf-16"))
    with pytest.raises(BadInputError, match="UTF-16"):
        converters.convert(u16, tmp_path / "x.mcap", format="raven-csv")


@pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")
def test_frame_times_going_back_count_every_dropped_frame(tmp_path: Path) -> None:
    src, _ = _csv(tmp_path, 4000)
    write_video(tmp_path / "run.avi", 100)
    times = T0 + 20_000_000 + np.arange(100) * 33_333_333
    times[50:] -= 60 * 33_333_333  # frames 51..100 are stamped before frame 50
    write_frame_times(tmp_path / "run_frames.csv", times)
    rep = converters.convert(src, tmp_path / "out.mcap")
    det = next(r["detail"] for r in rep.repairs if r["kind"] == "dropped_bad_frame_times")
    assert det.startswith("50 frame times") and rep.rows["/camera/endoscope"] == 50


def test_frame_times_far_from_the_kinematics_are_warned(tmp_path: Path) -> None:
    src, _ = _csv(tmp_path)
    write_video(tmp_path / "run.avi", 20)
    years31 = 31 * 365 * 86400 * 10**9
    write_frame_times(tmp_path / "run_frames.csv", T0 - years31 + np.arange(20) * 33_333_333)
    rep = converters.convert(src, tmp_path / "out.mcap")
    assert any("do not overlap the kinematics" in n and "days" in n for n in rep.notes), rep.notes



def test_an_unbalanced_quote_names_its_line(tmp_path: Path) -> None:
    src, lines = _csv(tmp_path, 3000)
    _edit(src, lines, 2, "%time", '"')
    res = runner.invoke(app, ["convert", str(src), "-o", str(tmp_path / "out.mcap")])
    assert res.exit_code == 3 and "line 2" in res.output and "quote" in res.output, res.output
    assert not list(tmp_path.glob("*.part")) and not (tmp_path / "out.mcap").exists()


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")
def test_a_cut_short_row_that_is_not_utf8_is_dropped_like_the_others(tmp_path: Path) -> None:
    src, _ = _csv(tmp_path)
    raw = src.read_bytes().split(b"\n")
    raw[50] = raw[50][:40] + b"\x82,1"  # a row cut short, with a byte that is not UTF-8
    src.write_bytes(b"\n".join(raw))
    rep = converters.convert(src, tmp_path / "out.mcap")
    assert any(r["kind"] == "dropped_malformed_rows" and "line 51" in r["where"] for r in rep.repairs)
    assert rep.dropped.get("malformed rows") == 1

"""Raven CSV converter: real range.csv, simulator layout round trips, bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import converters
from converters import BadInputError, ConversionError, StrictModeError
from ctxlog.log import LogReader, Topic

from .fixtures import T0, raven_state, write_frame_times, write_raven_csv, write_video

pytestmark = pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")


def test_real_range_csv(shared_data, tmp_path):
    src = shared_data / "raven2_sim" / "teleop_data" / "range.csv"
    before = src.read_bytes()
    out = tmp_path / "range.mcap"
    rep = converters.convert(src, out)
    assert src.read_bytes() == before  # inputs never modified
    assert rep.format == "raven-csv"
    assert rep.rows == {Topic.KIN_LEFT: 60940, Topic.KIN_RIGHT: 60940}
    assert any("summary" in n and "max, min" in n for n in rep.notes)
    with LogReader(out) as r:
        left = r.kinematics(Topic.KIN_LEFT)
        right = r.kinematics(Topic.KIN_RIGHT)
        prov = r.metadata()["ctxlog.provenance"]
    assert len(left) == 60940
    # first row: 1422318506392380000,-104340,8940,6932,-106107,-19964,-3106
    assert left.t_ns[0] == 1422318506392380000
    np.testing.assert_allclose(left.position[0], [-0.104340, 0.008940, 0.006932])
    np.testing.assert_allclose(right.position[0], [-0.106107, -0.019964, -0.003106])
    # last row: 1422318567334050000,-127445,-31798,2946,-93206,-17908,6797
    assert left.t_ns[-1] == 1422318567334050000
    np.testing.assert_allclose(right.position[-1], [-0.093206, -0.017908, 0.006797])
    rate = (len(left) - 1) / ((left.t_ns[-1] - left.t_ns[0]) / 1e9)
    assert 990 < rate < 1010  # ~1 kHz (mean dt 1.018 ms... well within)
    assert json.loads(prov["source_files"])[0]["sha256"] == \
        __import__("hashlib").sha256(before).hexdigest()
    assert prov["time_source"] == "%time"


def test_sim_layout_round_trip(tmp_path):
    st = raven_state(3000)
    src = write_raven_csv(tmp_path / "run.csv", st)
    out = tmp_path / "run.mcap"
    rep = converters.convert(src, out)
    assert rep.dropped == {"runlevel not in [2, 3]": 10}
    keep = st["runlevel"] == 3
    with LogReader(out) as r:
        left = r.kinematics(Topic.KIN_LEFT)
        right = r.kinematics(Topic.KIN_RIGHT)
        labels = r.labels(Topic.LABEL_SUBTASK)
    assert len(left) == len(right) == keep.sum() == 2990
    np.testing.assert_array_equal(left.t_ns, st["stamp"][keep])  # field.hdr.stamp by default
    np.testing.assert_allclose(left.position, st["pos"][keep, :3] * 1e-6)
    np.testing.assert_allclose(right.position, st["pos"][keep, 3:] * 1e-6)
    np.testing.assert_allclose(right.position_desired, st["pos_d"][keep, 3:] * 1e-6)
    np.testing.assert_allclose(left.joint_positions, np.deg2rad(st["jpos"][keep, :8]))
    np.testing.assert_allclose(right.joint_positions, np.deg2rad(st["jpos"][keep, 8:]))
    np.testing.assert_allclose(left.grasper_angle, 1.57)
    np.testing.assert_allclose(right.grasper_angle, st["grasp_d"][keep, 1])
    # orientation: row-major 3x3 -> quaternion
    q_expect = Rotation.from_matrix(st["ori"][keep, :9].reshape(-1, 3, 3)).as_quat()
    dots = np.abs((left.orientation * q_expect).sum(axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    # labels: seg_label changes, with the debridement names
    assert labels.names[2] == "Grabbing the block"
    np.testing.assert_array_equal(labels.at(left.t_ns), st["seg_label"][keep])


def test_receive_time_and_all_runlevels(tmp_path):
    st = raven_state(500)
    src = write_raven_csv(tmp_path / "run.csv", st)
    out = tmp_path / "run.mcap"
    converters.convert(src, out, time_source="receive", runlevels=None)
    with LogReader(out) as r:
        left = r.kinematics(Topic.KIN_LEFT)
    np.testing.assert_array_equal(left.t_ns, st["recv"])


def test_subset_pos_d_only(tmp_path):
    st = raven_state(400)
    cols = ["%time", "field.runlevel"] + [f"field.pos_d{i}" for i in range(6)] + ["field.extra"]
    st_cols = dict(st)
    src = tmp_path / "pd.csv"
    write_raven_csv(src, st_cols, columns=[c for c in cols if c != "field.extra"])
    text = src.read_text().splitlines()
    src.write_text("\n".join([text[0] + ",field.extra"] + [ln + ",zzz" for ln in text[1:]]) + "\n")
    rep = converters.convert(src, tmp_path / "pd.mcap")
    assert any("pos_d (desired) as position" in n for n in rep.notes)
    assert any("field.extra" in n for n in rep.notes)
    with LogReader(tmp_path / "pd.mcap") as r:
        k = r.kinematics(Topic.KIN_RIGHT)
    np.testing.assert_allclose(k.position, st["pos_d"][10:, 3:] * 1e-6)
    assert k.orientation is None and k.position_desired is None


def test_with_video_and_frame_times(tmp_path):
    st = raven_state(2000)
    src = write_raven_csv(tmp_path / "run.csv", st)
    times = T0 + 20_000_000 + np.arange(60) * 33_333_333
    write_video(tmp_path / "run.avi", 60)
    write_frame_times(tmp_path / "run_frames.csv", times)
    assert converters.discover(tmp_path) == [("raven-csv", [src, tmp_path / "run.avi",
                                                          tmp_path / "run_frames.csv"])]
    rep = converters.convert(src, tmp_path / "run.mcap", jpeg_quality=50)  # siblings picked up
    assert rep.rows["/camera/endoscope"] == 60
    with LogReader(tmp_path / "run.mcap") as r:
        frames = list(r.frames("/camera/endoscope"))
    assert [f.t_ns for f in frames] == times.tolist()
    assert frames[3].image().shape == (48, 64, 3)
    from ctxlog.log import inspect_log

    al = inspect_log(tmp_path / "run.mcap").alignment
    assert al and al[0]["frames_inside_kinematics"] == 60


def test_short_video_is_a_repair_or_strict_error(tmp_path):
    st = raven_state(2000)
    src = write_raven_csv(tmp_path / "run.csv", st)
    write_video(tmp_path / "v.avi", 20)
    ft = write_frame_times(tmp_path / "f.csv", T0 + np.arange(30) * 33_333_333)
    rep = converters.convert(src, tmp_path / "a.mcap", video=tmp_path / "v.avi", frame_times=ft)
    assert rep.rows["/camera/endoscope"] == 20
    assert any(r["kind"] == "short_video" and "20 frames" in r["detail"] for r in rep.repairs)
    with pytest.raises(StrictModeError, match=r"video has 20 frames but .* lists 30"):
        converters.convert(src, tmp_path / "b.mcap", video=tmp_path / "v.avi", frame_times=ft,
                           strict=True)
    assert not (tmp_path / "b.mcap").exists() and not (tmp_path / "b.mcap.part").exists()
    with pytest.raises(BadInputError, match="video file not found"):
        converters.convert(src, tmp_path / "c.mcap", video=tmp_path / "missing.avi", frame_times=ft)


def _lines(path):
    return path.read_text().splitlines()


def test_duplicates_backwards_nan_truncated(tmp_path):
    st = raven_state(1000)
    st["runlevel"][:] = 3
    src = write_raven_csv(tmp_path / "bad.csv", st)
    lines = _lines(src)
    lines[101] = lines[100]  # duplicated stamp (data row 101 repeats row 100)
    lines[200], lines[201] = lines[201], lines[200]  # one step backwards
    cells = lines[300].split(",")
    cells[8] = "nan"
    lines[300] = ",".join(cells)
    lines[-1] = lines[-1][: len(lines[-1]) // 2]  # truncated last row
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "bad.mcap"
    rep = converters.convert(src, out)
    kinds = {r["kind"] for r in rep.repairs}
    assert kinds == {"dropped_duplicate_stamps", "sorted_timestamps", "dropped_nan_rows",
                     "dropped_malformed_rows"}
    mal = next(r for r in rep.repairs if r["kind"] == "dropped_malformed_rows")
    assert f"line {len(lines)}" in mal["where"] and "expected 55 columns" in mal["detail"]
    dup = next(r for r in rep.repairs if r["kind"] == "dropped_duplicate_stamps")
    # the repeated stamp, as seconds from the first sample (the format `ctxlog info` prints)
    assert f"(at {(st['stamp'][99] - st['stamp'][0]) / 1e9:.3f} s)" in dup["detail"]
    with LogReader(out) as r:
        left = r.kinematics(Topic.KIN_LEFT)
        rec = r.metadata()["ctxlog.repairs"]
    assert len(left) == 1000 - 1 - 1 - 1  # duplicate, NaN row, truncated row (swap is sorted)
    assert np.all(np.diff(left.t_ns) > 0)
    assert len(json.loads(rec["repairs"])) == 4
    with pytest.raises(StrictModeError, match="refused by --strict"):
        converters.convert(src, tmp_path / "strict.mcap", strict=True)
    assert not (tmp_path / "strict.mcap").exists()


def test_non_numeric_cell(tmp_path):
    st = raven_state(300)
    src = write_raven_csv(tmp_path / "x.csv", st)
    lines = _lines(src)
    cells = lines[50].split(",")
    cells[7] = "abc"
    lines[50] = ",".join(cells)
    src.write_text("\n".join(lines) + "\n")
    with pytest.raises(BadInputError, match=r"line 51 column 8 \(field.pos1\): 'abc'"):
        converters.convert(src, tmp_path / "x.mcap", strict=True)
    rep = converters.convert(src, tmp_path / "x.mcap")  # default: the row is dropped, and said so
    assert rep.rows[Topic.KIN_LEFT] == 300 - 10 - 1
    assert any(r["kind"] == "dropped_nan_rows" for r in rep.repairs)
    assert any(r["kind"] == "non_numeric_cells" and "line 51 column 8" in r["detail"] for r in rep.repairs)


def test_bad_header_and_empty(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text("time,a,b\n1,2,3\n")
    with pytest.raises(ConversionError, match="format not recognised"):
        converters.convert(p, tmp_path / "h.mcap")
    with pytest.raises(BadInputError, match="'%time'"):
        converters.convert(p, tmp_path / "h.mcap", format="raven-csv")
    st = raven_state(50)
    st["runlevel"][:] = 0
    src = write_raven_csv(tmp_path / "e.csv", st)
    with pytest.raises(ConversionError, match=r"no rows left to convert .*runlevel"):
        converters.convert(src, tmp_path / "e.mcap")
    assert not (tmp_path / "e.mcap").exists()


def test_output_exists_needs_force(tmp_path):
    st = raven_state(100)
    src = write_raven_csv(tmp_path / "r.csv", st)
    converters.convert(src, tmp_path / "r.mcap")
    from ctxlog.errors import OutputError

    with pytest.raises(OutputError, match="exists"):
        converters.convert(src, tmp_path / "r.mcap")
    converters.convert(src, tmp_path / "r.mcap", force=True)


def test_streaming_blocks_match_whole(tmp_path):
    st = raven_state(5000)
    src = write_raven_csv(tmp_path / "s.csv", st)
    from converters.raven import convert_raven_csv

    convert_raven_csv(src, tmp_path / "small.mcap", block_size=1 << 14, block_rows=1500)
    convert_raven_csv(src, tmp_path / "big.mcap")
    with LogReader(tmp_path / "small.mcap") as a, LogReader(tmp_path / "big.mcap") as b:
        ka, kb = a.kinematics(Topic.KIN_LEFT), b.kinematics(Topic.KIN_LEFT)
        la, lb = a.labels(Topic.LABEL_SUBTASK), b.labels(Topic.LABEL_SUBTASK)
    np.testing.assert_array_equal(ka.t_ns, kb.t_ns)
    np.testing.assert_array_equal(ka.position, kb.position)
    np.testing.assert_array_equal(la.ids, lb.ids)


def test_cli_convert(tmp_path, shared_data):
    from typer.testing import CliRunner

    from ctxlog.cli.app import app

    src = tmp_path / "range.csv"
    shutil.copy(shared_data / "raven2_sim" / "teleop_data" / "range.csv", src)
    before = src.read_bytes()
    out = tmp_path / "o.mcap"
    res = CliRunner().invoke(app, ["convert", str(src), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "60940" in res.output
    # the log's clock is the CSV's %time column: its first and last data rows, read here as text
    rows = [ln.split(",") for ln in before.decode().splitlines()[1:] if ln.strip()]
    with LogReader(out) as r:
        t = r.kinematics(Topic.KIN_LEFT).t_ns
        assert (int(t[0]), int(t[-1]), len(t)) == (int(rows[0][0]), int(rows[-1][0]), len(rows))
        assert r.metadata()["ctxlog.provenance"]["time_source"] == "%time"
    first = out.read_bytes()
    res = CliRunner().invoke(app, ["convert", str(src), "-o", str(out)])
    assert res.exit_code == 5 and "--force" in res.output  # exists without --force: left as it was
    assert out.read_bytes() == first and not list(tmp_path.glob("*.part"))
    res = CliRunner().invoke(app, ["convert", str(src), "-o", str(out), "--force"])
    assert res.exit_code == 0, res.output
    with LogReader(out) as r:
        assert len(r.kinematics(Topic.KIN_LEFT)) == 60940
    assert src.read_bytes() == before


def test_video_start_and_fps(tmp_path):
    st = raven_state(2000)
    src = write_raven_csv(tmp_path / "run.csv", st)
    write_video(tmp_path / "cam.mp4", 30, fps=25.0)
    start = T0 + 100_000_000
    rep = converters.convert(src, tmp_path / "v.mcap", video=tmp_path / "cam.mp4",
                             video_start_ns=start, video_fps=25.0, camera="left")
    assert rep.rows["/camera/left"] == 30
    with LogReader(tmp_path / "v.mcap") as r:
        t = [f.t_ns for f in r.frames("/camera/left")]
    assert t == [start + k * 40_000_000 for k in range(30)]
    with pytest.raises(BadInputError, match="needs frame times"):
        converters.convert(src, tmp_path / "w.mcap", video=tmp_path / "cam.mp4")


def test_zero_header_stamps_fall_back_to_receive_time(tmp_path):
    st = raven_state(300)
    recv = st["recv"].copy()
    st["stamp"] = np.zeros_like(st["stamp"])
    src = write_raven_csv(tmp_path / "z.csv", st)
    rep = converters.convert(src, tmp_path / "z.mcap")
    assert any("never set" in n for n in rep.notes)
    with LogReader(tmp_path / "z.mcap") as r:
        np.testing.assert_array_equal(r.kinematics(Topic.KIN_LEFT).t_ns, recv[10:])

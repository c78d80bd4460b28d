"""The Rerun review export, read back with rerun's own reader (rerun.chunk.RrdReader)."""

from __future__ import annotations

import collections
import json
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.errors import EXIT_INPUT, EXIT_OUTPUT, InputError, OutputError
from ctxlog.log import LogWriter, Topic, rewrite
from viewers.review import export_review, parse_bounds

from .conftest import (
    BOUNDS,
    CHANGES_S,
    DURATION,
    FAILURE_S,
    FPS,
    RATE,
    SUBTASKS,
    TTR_S,
    VIOLATION_S,
    bounds_json,
)

N_KIN = int(DURATION * RATE)
N_FRAMES = int(DURATION * FPS)


def _chunks(path: Path) -> dict[str, list]:
    """Non-static chunks per entity path."""
    out: dict[str, list] = collections.defaultdict(list)
    for c in RrdReader(str(path)).stream():
        if "time" in c.timeline_names:
            out[c.entity_path].append(c)
    return out


def _column(chunks: list, name: str) -> list:
    vals: list = []
    for c in chunks:
        vals += c.to_record_batch().column(name).to_pylist()
    return vals


def _times_s(chunks: list) -> np.ndarray:
    t = np.concatenate([c.to_record_batch().column("time").cast("int64").to_numpy() for c in chunks])
    return t / 1e9


@pytest.fixture(scope="module")
def annotated_rrd(annotated_log: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("rrd") / "annotated.rrd"
    return export_review(annotated_log, out), out


def test_recording_blueprint_and_rows(annotated_rrd) -> None:
    s, out = annotated_rrd
    rd = RrdReader(str(out))
    assert rd.recordings()[0].recording_id == "annotated"
    assert len(rd.blueprints()) == 1  # default blueprint stored in the file
    ch = _chunks(out)
    rows = {k: sum(c.num_rows for c in v) for k, v in ch.items()}
    assert rows["/camera/endoscope"] == N_FRAMES == s.frames
    for arm in ("left", "right"):
        for p in ("x", "y", "z", "grasper", "joints"):
            assert rows[f"/kinematics/{arm}/{p}"] == N_KIN
    assert rows["/lanes/1_ctxlog_offline"] == 4 and rows["/lanes/3_truth_subtask"] == 4
    assert rows["/events/violations"] == 2 and rows["/events/failures"] == 1
    assert rows["/monitor/failure"] == 1 and rows["/monitor/ssim/endoscope"] == N_FRAMES - 1
    assert rows["/events/truth"] == 1
    assert s.rows == rows  # the summary counts what the file holds
    # timelines: duration `time` everywhere, `frame` sequence on video/events; never `log_time`
    assert set(ch["/camera/endoscope"][0].timeline_names) == {"time", "frame"}
    assert all("log_time" not in c.timeline_names for v in ch.values() for c in v)
    assert _column(ch["/camera/endoscope"], "frame") == list(range(N_FRAMES))
    assert np.allclose(_times_s(ch["/camera/endoscope"]), np.arange(N_FRAMES) / FPS)
    assert _column(ch["/camera/endoscope"], "EncodedImage:media_type")[0] == ["image/jpeg"]
    blob = _column(ch["/camera/endoscope"][:1], "EncodedImage:blob")[0][0]
    assert bytes(blob[:2]) == b"\xff\xd8"  # JPEG SOI
    joints = _column(ch["/kinematics/left/joints"][:1], "Scalars:scalars")[0]
    assert len(joints) == 7


def test_bounds_equal_the_attachment(annotated_rrd) -> None:
    s, out = annotated_rrd
    ch = _chunks(out)
    assert sorted(s.bounds_drawn) == sorted(f"{a}/{p}" for a, p, _ in BOUNDS)
    starts = [*CHANGES_S, DURATION]
    for (arm, param, _), per_subtask in BOUNDS.items():
        for side, k in (("lower", 0), ("upper", 1)):
            c = ch[f"/kinematics/{arm}/{param}/{side}"]
            t = _times_s(c)
            v = np.array([x[0] for x in _column(c, "Scalars:scalars")])
            for i, sid in enumerate(SUBTASKS):  # subtask ids 1, 2, 3 in order
                inside = (t >= starts[i]) & (t < starts[i + 1])
                assert inside.sum() == 2  # segment start and 1 ns before the next change
                assert np.allclose(v[inside], per_subtask[sid][k])
            assert np.isnan(v[t >= DURATION]).all()  # unlabelled after the track closes


def test_lanes_events_and_time_to_react(annotated_rrd) -> None:
    s, out = annotated_rrd
    ch = _chunks(out)
    states = [x[0] for x in _column(ch["/lanes/1_ctxlog_offline"], "StateChange:state")]
    assert states == [SUBTASKS[1], SUBTASKS[2], SUBTASKS[3], "unlabelled"]
    warn = _column(ch["/events/violations"], "TextLog:level")
    assert [w[0] for w in warn] == ["WARN", "WARN"]
    text = [x[0] for x in _column(ch["/events/violations"], "TextLog:text")]
    assert "left z upper bound 0.004 m" in text[0] and SUBTASKS[3] in text[0]
    assert [x[0] for x in _column(ch["/events/failures"], "TextLog:level")] == ["ERROR"]
    assert "block_drop" in _column(ch["/events/failures"], "TextLog:text")[0][0]
    assert np.allclose(_times_s(ch["/monitor/failure"]), FAILURE_S)
    ttr = [x[0] for x in _column(ch["/events/time_to_react"], "TextLog:text")]
    assert any(f"time to react {TTR_S:.2f} s" in x for x in ttr)
    assert s.time_to_react_s == [pytest.approx(TTR_S)]
    span = ch["/monitor/time_to_react/0"]
    assert np.allclose(_times_s(span), [VIOLATION_S[0], FAILURE_S])
    # violation flag (offline decoding): 0 before, 1 during [start, end], 0 after
    flag = ch["/monitor/violation/offline"]
    t, v = _times_s(flag), np.array([x[0] for x in _column(flag, "Scalars:scalars")])
    assert v[np.searchsorted(t, VIOLATION_S[0])] == 1.0 and v[0] == 0.0 and v[-1] == 0.0
    assert s.first_violation_s == pytest.approx(VIOLATION_S[0])
    assert s.first_failure_s == pytest.approx(FAILURE_S)
    # lanes: the time to react as a labelled span, the violations while they last, gaps elsewhere
    lane = ch["/lanes/7_time_to_react"]
    assert [x[0] if x else None for x in _column(lane, "StateChange:state")] == [
        f"time to react {TTR_S:.2f} s (offline)", None]
    assert np.allclose(_times_s(lane), [VIOLATION_S[0], FAILURE_S])
    lane = ch["/lanes/6_violations"]
    assert [x[0] if x else None for x in _column(lane, "StateChange:state")] == [
        "left z upper (offline)", None, "right grasper upper (causal)", None]
    assert np.allclose(_times_s(lane), [VIOLATION_S[0], VIOLATION_S[1], 7.0, 7.2], atol=1e-8)
    assert text[0].startswith(f"{VIOLATION_S[0]:.3f} s  violation:")  # time in the text column


def test_span_states_merge_overlaps() -> None:
    from viewers.review import span_states

    t, st = span_states([(10, 20, "a"), (15, 30, "b"), (40, 50, "a"), (45, 45, "a")])
    assert t.tolist() == [10, 30, 40, 50] and st == ["a; b", None, "a", None]
    t, st = span_states([(5, 5, "x")])  # an instant still gets a visible 1 ns span
    assert t.tolist() == [5, 6] and st == ["x", None]


def test_readable_gesture_and_unlabelled_names() -> None:
    from ctxlog.log.schemas import GESTURES, UNLABELLED, readable_label

    assert readable_label("G12") == "G12 Reaching for needle with left hand" == f"G12 {GESTURES[12]}"
    assert readable_label("-1") == readable_label("x", UNLABELLED) == readable_label("") == "unlabelled"
    assert readable_label("G99") == "G99" and readable_label("Grabbing the block") == "Grabbing the block"


def test_plain_log(plain_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "plain.rrd"
    s = export_review(plain_log, out)
    assert not s.annotated and s.violations == 0 and s.bounds_drawn == [] and not s.warnings
    ch = _chunks(out)
    assert not any(k.startswith("/monitor") for k in ch)
    assert sum(c.num_rows for c in ch["/kinematics/right/z"]) == N_KIN
    assert sum(c.num_rows for c in ch["/camera/endoscope"]) == N_FRAMES
    assert "/lanes/3_truth_subtask" in ch
    assert len(RrdReader(str(out)).blueprints()) == 1


def test_no_video_and_overwrite(plain_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.rrd"
    export_review(plain_log, out, video=False)
    assert "/camera/endoscope" not in _chunks(out)
    with pytest.raises(OutputError, match="exists"):
        export_review(plain_log, out)
    export_review(plain_log, out, overwrite=True)
    assert not (tmp_path / "p.rrd.part").exists()


def test_bounds_attachment_errors(annotated_log: Path, tmp_path: Path) -> None:
    specs, names = parse_bounds(bounds_json())
    assert names == SUBTASKS and specs[0].bounds[1] == (-0.05, 0.05)
    with pytest.raises(InputError, match=r"parameters\[0\]"):
        parse_bounds(json.dumps({"parameters": [{"arm": "left"}]}).encode())
    bad = json.dumps({"parameters": [{"arm": "l", "parameter": "x", "bounds": {"1": "wide"}}]})
    with pytest.raises(InputError, match=r"bounds\['1'\]"):
        parse_bounds(bad.encode())
    # a log whose bounds attachment is not JSON: the export names the file and the attachment
    broken = tmp_path / "broken.mcap"
    with LogWriter(broken) as w:
        from .conftest import kinematics

        w.write_kinematics(Topic.KIN_LEFT, kinematics(0.0))
        w.add_attachment("ctxlog.bounds.json", "application/json", b"{not json")
    with pytest.raises(InputError, match=r"broken\.mcap: attachment ctxlog\.bounds\.json: not valid JSON"):
        export_review(broken, tmp_path / "broken.rrd")
    assert not (tmp_path / "broken.rrd").exists() and not (tmp_path / "broken.rrd.part").exists()


def test_bounds_without_subtask_track_warns(annotated_log: Path, tmp_path: Path) -> None:
    src = tmp_path / "nolabels.mcap"
    rewrite(annotated_log, src, drop=lambda t: t == "/ctxlog/subtask")
    s = export_review(src, tmp_path / "nolabels.rrd")
    assert s.bounds_drawn == [] and any("bounds not drawn" in w for w in s.warnings)


def test_cli(annotated_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    runner = CliRunner()
    out = tmp_path / "cli.rrd"
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    res = runner.invoke(app, ["review", str(annotated_log), "-o", str(out), "--open"])
    assert res.exit_code == 0, res.output
    assert f"rerun {out}" in res.output and "time to react: 1.50 s" in res.output
    assert len(RrdReader(str(out)).blueprints()) == 1
    res = runner.invoke(app, ["review", str(annotated_log), "-o", str(out)])
    assert res.exit_code == EXIT_OUTPUT
    res = runner.invoke(app, ["review", str(annotated_log), "-o", str(out), "--force", "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["time_to_react_s"] == [pytest.approx(TTR_S)]
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"hello world, not an mcap")
    res = runner.invoke(app, ["review", str(not_mcap), "-o", str(tmp_path / "x.rrd")])
    assert res.exit_code == EXIT_INPUT and "not an MCAP file" in res.output


def test_preview_png(annotated_rrd, tmp_path: Path) -> None:
    from viewers.preview import load_rrd, render_preview

    _, out = annotated_rrd
    data = load_rrd(out)
    assert data["/monitor/time_to_react/0"]["static"]["SeriesLines:names"] == [
        f"time to react {TTR_S:.2f} s (offline)"]
    png = render_preview(out, tmp_path / "layout.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _blueprint(path: Path) -> tuple[dict[str, tuple[str, bool]], dict, dict[str, dict]]:
    """Views of the stored blueprint as origin -> (class, visible), the time panel's components,
    and origin -> the view's own archetype rows (TimeAxis, TextLogColumns, ...)."""
    rd = RrdReader(str(path))
    views, panel = {}, {}
    parts: dict[str, dict] = collections.defaultdict(dict)  # view id -> sub-archetype components
    origin_of: dict[str, str] = {}
    for c in rd.stream(store=rd.blueprints()[0]):
        rb = c.to_record_batch()
        row = {n: rb.column(n).to_pylist()[-1] for n in rb.schema.names if ":" in n}
        if "ViewBlueprint:space_origin" in row:
            vis = (row.get("ViewBlueprint:visible") or [True])[0]
            views[row["ViewBlueprint:space_origin"][0]] = (row["ViewBlueprint:class_identifier"][0], vis)
            origin_of[c.entity_path] = row["ViewBlueprint:space_origin"][0]
        elif c.entity_path.startswith("/view/"):
            parts[c.entity_path.rsplit("/", 1)[0]].update(row)
        if c.entity_path == "/time_panel":
            panel.update(row)
    return views, panel, {origin_of[k]: v for k, v in parts.items() if k in origin_of}


def test_default_blueprint(annotated_rrd, plain_log: Path, tmp_path: Path) -> None:
    _, out = annotated_rrd
    views, panel, parts = _blueprint(out)
    assert views["/camera/endoscope"] == ("2D", True)
    assert views["/lanes"] == ("StateTimeline", True)
    assert views["/events"] == ("TextLog", True)
    assert views["/monitor"] == ("TimeSeries", True)
    for arm in ("left", "right"):
        for p in ("x", "y", "z", "grasper"):
            assert views[f"/kinematics/{arm}/{p}"] == ("TimeSeries", True)
        assert views[f"/kinematics/{arm}/joints"] == ("TimeSeries", False)  # hidden by default
    assert panel["TimePanelBlueprint:timeline"] == ["time"]
    sel = panel["TimePanelBlueprint:time_selection"][0]  # first violation -> failure
    assert (sel["min"], sel["max"]) == (round(VIOLATION_S[0] * 1e9), round(FAILURE_S * 1e9))
    assert panel["TimePanelBlueprint:loop_mode"] == [2]  # playback loops over the selection
    # every time view spans the whole log, 0 .. duration (never a window around the cursor)
    time_views = [o for o, (cls, _) in views.items() if cls in ("TimeSeries", "StateTimeline")]
    assert len(time_views) == 1 + 1 + 2 * 5  # lanes, monitor, 4 plots + joints per arm
    for origin in time_views:
        assert parts[origin]["TimeAxis:view_range"] == [{"start": 0, "end": round(DURATION * 1e9)}], origin
    # the event log shows level and text only (the text starts with the time)
    cols = parts["/events"]
    assert [c["kind"] for c in cols["TextLogColumns:text_log_columns"] if c["visible"]] == [2, 3]
    assert not any(c["visible"] for c in cols["TextLogColumns:timeline_columns"])
    # a plain log gets no monitor view (nothing to show) but keeps video, lanes and plots
    export_review(plain_log, tmp_path / "plain.rrd")
    views, panel, _ = _blueprint(tmp_path / "plain.rrd")
    assert "/monitor" not in views and "/camera/endoscope" in views and "/lanes" in views
    assert "TimePanelBlueprint:time_selection" not in panel or not panel["TimePanelBlueprint:time_selection"]


def test_ctrl_c_during_export_leaves_no_part_file(annotated_log: Path, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import viewers.review as review_mod

    def interrupted(*args: object, **kwargs: object) -> int:
        raise KeyboardInterrupt

    monkeypatch.setattr(review_mod, "_send_video", interrupted)
    res = CliRunner().invoke(app, ["review", str(annotated_log), "-o", str(tmp_path / "x.rrd")])
    assert res.exit_code == 130 and "interrupted" in res.output
    assert list(tmp_path.iterdir()) == []  # neither x.rrd nor x.rrd.part

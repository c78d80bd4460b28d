"""Constraints, violations, vision failures, time to react and the annotated output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis import annotate_log, learn, load_model
from ctxlog.analysis.constraints import SubtaskConstraints
from ctxlog.analysis.features import Track, load_track
from ctxlog.analysis.violations import detect_violations
from ctxlog.errors import ModelError
from ctxlog.log import Kinematics, LogReader

from .conftest import truth_failures, truth_fault


def test_learned_constraints_contain_every_training_sample(model, tracks) -> None:  # type: ignore[no-untyped-def]
    for t in tracks:
        vs = detect_violations(t, t.labels, model.constraints, 0.0, persistence_ms=0.0, tolerance_ms=0.0)
        assert vs == [], f"{t.path}: {vs[:3]}"


def test_bounds_move_outward_by_k_sd(model) -> None:  # type: ignore[no-untyped-def]
    b0 = model.constraints.bounds(0.0)
    b1 = model.constraints.bounds(1.0)
    for e0, e1, st in zip(b0, b1, model.constraints.stats_, strict=True):
        for s, (lo, hi) in e0["bounds"].items():
            x = st["stats"][s]
            assert (lo, hi) == (x["min"], x["max"])
            assert e1["bounds"][s][0] == pytest.approx(lo - max(x["sd"], x["sd_min"], x["sd_floor"]))
            assert e1["bounds"][s][1] == pytest.approx(hi + max(x["sd"], x["sd_max"], x["sd_floor"]))
        # the floor is 0.2 % of the parameter's range over the whole task
        lo_all = min(x["min"] for x in st["stats"].values())
        hi_all = max(x["max"] for x in st["stats"].values())
        assert next(iter(st["stats"].values()))["sd_floor"] == pytest.approx(0.002 * (hi_all - lo_all))


def test_persistence_filter_and_run_length_events() -> None:
    n = 1000
    t = np.int64(1_700_000_000_000_000_000) + np.arange(n, dtype=np.int64) * 1_000_000  # 1 kHz
    g = np.full(n, 0.5)
    g[100:105] = 2.0   # 5 ms spike: filtered at 10 ms
    g[500:540] = 2.0   # 40 ms excursion: one violation
    pos = np.zeros((n, 3))
    tr = Track("synthetic", t, {"left": Kinematics(t_ns=t, position=pos, grasper_angle=g)},
               np.zeros(n, np.int64), "subtask", {0: "Only"}, 1000.0)
    cons = SubtaskConstraints(parameters=("grasper",), arms=("left",)).fit(
        [Track("train", t, {"left": Kinematics(t_ns=t, position=pos, grasper_angle=np.full(n, 0.5))},
               np.zeros(n, np.int64), "subtask", {0: "Only"}, 1000.0)], [np.zeros(n, np.int64)])
    vs = detect_violations(tr, np.zeros(n, np.int64), cons, 1.0, persistence_ms=10.0)
    assert len(vs) == 1
    v = vs[0]
    assert (v.start_ns, v.end_ns) == (int(t[500]), int(t[539]))
    assert (v.parameter, v.arm, v.bound, v.extreme, v.subtask_name) == ("grasper", "left", "upper", 2.0, "Only")


def test_persistence_spans_a_change_of_subtask() -> None:
    """A 12 ms excursion that starts 6 ms before the context switches is one violation from its
    first sample (one event naming both subtasks), not a 6 ms run dropped by the 10 ms filter."""
    n = 1000
    t = np.int64(1_700_000_000_000_000_000) + np.arange(n, dtype=np.int64) * 1_000_000  # 1 kHz
    ids = np.where(np.arange(n) < 500, 0, 1)
    names = {0: "A", 1: "B"}
    pos = np.zeros((n, 3))
    train = Track("train", t, {"left": Kinematics(t_ns=t, position=pos, grasper_angle=np.full(n, 0.5))},
                  ids, "subtask", names, 1000.0)
    cons = SubtaskConstraints(parameters=("grasper",), arms=("left",)).fit([train], [ids])
    g = np.full(n, 0.5)
    g[494:506] = 2.0  # 6 ms in A, 6 ms in B
    g[800:806] = 2.0  # 6 ms inside B alone: filtered
    tr = Track("x", t, {"left": Kinematics(t_ns=t, position=pos, grasper_angle=g)}, ids, "subtask", names, 1000.0)
    vs = detect_violations(tr, ids, cons, 0.0, persistence_ms=10.0, edges=False, tolerance_ms=0.0)
    assert [(v.subtask_name, v.subtask_names, v.start_ns, v.end_ns) for v in vs] == [
        ("A", ("A", "B"), int(t[494]), int(t[505]))]  # one incident over the boundary, both named
    assert vs[0].metadata()["subtasks"] == "A -> B" and "during 'A' and then 'B'" in vs[0].message()


def _first_violation_vs_failure(model, log: Path, out: Path, margin):  # type: ignore[no-untyped-def]
    s = annotate_log(log, out, model, margin=margin, overwrite=True)
    fails = truth_failures(log)
    fault = truth_fault(log)
    assert fault is not None and fails, f"{log}: no /truth/fault or no physical failure"
    first = min((v.start_ns for v in s.violations), default=None)
    print(f"\n{log.name} margin {margin}: fault at {fault[0]}, failures "
          f"{[(t, (ns - fault[0]) / 1e9) for t, ns in fails]}, first violation "
          f"{None if first is None else (first - fault[0]) / 1e9} s after the fault onset")
    return s, fails, fault, first


def test_violation_precedes_the_dropped_block(model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """F1: the grasper opens while carrying, 0.1 s after the causal "Grabbing -> Moving up"
    boundary; at the default (calibrated) margin both paths raise a grasper violation before the
    block drops (only the last part of "Grabbing" is accepted near that boundary)."""
    log = sample_logs / "F1_grasper_open.mcap"
    if not log.exists():
        pytest.skip(f"{log} not generated")
    s, fails, fault, first = _first_violation_vs_failure(model, log, tmp_path / "f1.mcap", None)
    t_drop = min(ns for t, ns in fails)
    assert first is not None and fault[0] - 1e6 <= first < t_drop
    assert min(v.start_ns for v in s.violations if v.path == "offline") < t_drop
    assert min(v.start_ns for v in s.violations if v.path == "causal") < t_drop
    assert {v.parameter for v in s.violations if v.start_ns < t_drop + 50e6} == {"grasper"}


def test_violation_with_the_collision_at_one_sd(model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """F3: a Cartesian jump drives the tool into the table 3 ms after the fault onset. At the
    study's 1 sd the z violation starts within 10 ms of the collision (kinematics sampled at
    1 kHz, 10 ms persistence); the calibrated default margin is too wide for it (documented)."""
    log = sample_logs / "F3_jump.mcap"
    if not log.exists():
        pytest.skip(f"{log} not generated")
    s, fails, fault, first = _first_violation_vs_failure(model, log, tmp_path / "f3.mcap", 1.0)
    t_coll = min(ns for t, ns in fails if t.startswith("collision"))
    assert first is not None and fault[0] <= first <= t_coll + 10e6
    assert any(v.parameter == "z" and v.bound == "lower" for v in s.violations)


def test_vision_locates_failures_and_time_to_react(model, faulty_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    found = 0
    for log in faulty_logs:
        fails = truth_failures(log)
        if not fails:
            continue
        s = annotate_log(log, tmp_path / f"{log.stem}_v.mcap", model)
        t_fail = fails[0][1]
        near = [f for f in s.failures if abs(f.time_ns - t_fail) < 1.5e9]
        found += bool(near)
        for r in s.reactions:
            assert r.seconds >= 0
            assert r.violation.start_ns <= r.failure.time_ns
    assert found >= 1


def test_held_out_fault_free_log_raises_no_alarm(fault_free_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    held_subject = fault_free_logs[-1].stem.split("_T")[0]
    train = [p for p in fault_free_logs if not p.stem.startswith(held_subject + "_")]
    held = [p for p in fault_free_logs if p.stem.startswith(held_subject + "_")]
    m = learn(train, vision=False)
    for p in held:
        s = annotate_log(p, tmp_path / f"{p.stem}_ann.mcap", m, vision=False)
        assert s.violations == [], f"{p.name}: {[v.message() for v in s.violations[:3]]}"


def test_annotated_log_carries_the_contract_channels(model, faulty_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    src = faulty_logs[0]
    out = tmp_path / "a.mcap"
    s = annotate_log(src, out, model, margin=0)
    with LogReader(out) as r:
        topics = set(r.topics)
        for t in ("/ctxlog/subtask", "/ctxlog/subtask_causal", "/ctxlog/subtask_spans", "/ctxlog/violations",
                  "/ctxlog/violation_log", "/ctxlog/ssim/endoscope", "/ctxlog/failures", "/ctxlog/failure_log",
                  "/ctxlog/time_to_react"):
            assert t in topics, t
        with LogReader(src) as r0:
            assert set(r0.topics) <= topics
            assert len(r.message_times("/kinematics/left")) == len(r0.message_times("/kinematics/left"))
        assert r.channel("/ctxlog/subtask").metadata["path"] == "offline"
        assert r.channel("/ctxlog/subtask_causal").metadata["path"] == "causal"
        ev = r.events("/ctxlog/violations")
        assert len(ev) == len(s.violations) > 0  # margin 0 on a faulty log
        assert {"parameter", "arm", "subtask", "subtask_name", "bound", "limit", "extreme", "unit", "margin_sd",
                "path"} <= set(ev[0].metadata)
        att = r.attachments()
        bounds = json.loads(att["ctxlog.bounds.json"])
        assert bounds["margin_sd"] == 0.0 and bounds["parameters"][0]["bounds"]
        assert json.loads(att["ctxlog.model.json"])["kind"] == "ctxlog.ContextModel"
        ann = r.metadata()["ctxlog.annotation"]
        assert ann["model_sha256"] == model.sha256
        t_ssim, v_ssim = r.scalars("/ctxlog/ssim/endoscope")
        assert len(t_ssim) == r.channel("/camera/endoscope").count and np.all(v_ssim <= 1.0)
    # re-annotating the annotated log replaces the /ctxlog/ channels instead of duplicating them
    out2 = tmp_path / "b.mcap"
    annotate_log(out, out2, model, margin=0)
    with LogReader(out2) as r:
        assert len(r.events("/ctxlog/violations")) == len(s.violations)
        assert r.channel("/ctxlog/subtask").count == LogReader(out).open().channel("/ctxlog/subtask").count
        # ... and its records: one bounds / model attachment and one annotation record, the new ones
        names = [a.name for a in r.mcap.iter_attachments()]
        assert names.count("ctxlog.bounds.json") == 1 and names.count("ctxlog.model.json") == 1
        assert [m.name for m in r.mcap.iter_metadata()].count("ctxlog.annotation") == 1
        assert "ctxlog.provenance" in r.metadata()  # the input's own records are kept


def test_model_file_round_trip_and_errors(model, tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = model.save(tmp_path / "m.json")
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text)
    assert {"format", "kind", "ctxlog_version", "params", "state", "provenance"} <= set(doc)
    assert all(len(i["sha256"]) == 64 for i in doc["provenance"]["inputs"])
    cal = doc["state"]["calibration"]
    assert 0.0 in cal["margins"] and 1.0 in cal["margins"] and len(cal["false_alarm_rate"]["any"]) == len(cal["margins"])
    m2 = load_model(p)
    assert m2.sha256 == model.sha256
    # the compact encoding is remembered per content, never stale: an in-place change is seen
    text, sha = m2.compact_json()
    assert text == m2.dumps(indent=None) and sha == model.sha256
    m2.params["persistence_ms"] = float(m2.params.get("persistence_ms", 10.0)) + 0.5
    assert m2.sha256 != sha and json.loads(m2.compact_json()[0])["params"] == m2.params
    m2.params["persistence_ms"] -= 0.5
    assert m2.compact_json() == (text, sha)
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "something else"}')
    with pytest.raises(ModelError):
        load_model(bad)
    bad.write_text("{not json")
    with pytest.raises(ModelError, match=r"bad\.json: line 1: not valid JSON"):
        load_model(bad)
    bad.write_bytes(b"\x89MCAP0\r\n\xff\xfe")  # a log passed where the model goes
    with pytest.raises(ModelError, match=r"bad\.json: byte 0: not UTF-8 text; expected a model file"):
        load_model(bad)
    with pytest.raises(ModelError, match=r"is a directory, expected a model file"):
        load_model(tmp_path)
    with pytest.raises(ModelError, match=r"missing\.json: no such model file"):
        load_model(tmp_path / "missing.json")


@pytest.mark.shared
def test_log_without_video_is_annotated_without_vision(jigsaws_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    m = learn(jigsaws_logs[1:], vision=False, margins=(0, 1, 3, 10))
    out = tmp_path / "j.mcap"
    s = annotate_log(jigsaws_logs[0], out, m)
    assert s.vision["ran"] is False and "camera" in s.vision["reason"]
    with LogReader(out) as r:
        assert json.loads(r.metadata()["ctxlog.annotation"]["vision"])["ran"] is False
        names = json.loads(r.channel("/ctxlog/subtask").metadata["names"])
        assert "G12" in names.values()


def test_cli_learn_and_annotate(fault_free_logs, faulty_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from typer.testing import CliRunner

    from ctxlog.cli.app import app

    runner = CliRunner()
    mp = tmp_path / "model.json"
    res = runner.invoke(app, ["learn", *map(str, fault_free_logs[:4]), "-o", str(mp), "--margins", "0,1,5,20",
                              "--no-vision"])
    assert res.exit_code == 0, res.output
    assert "false alarms" in res.output
    out = tmp_path / "o.mcap"
    res = runner.invoke(app, ["annotate", str(faulty_logs[0]), "--model", str(mp), "-o", str(out), "--json",
                              "--no-vision"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["vision"]["ran"] is False and doc["output"] == str(out)
    res = runner.invoke(app, ["annotate", str(faulty_logs[0]), "--model", str(mp), "-o", str(out)])
    assert res.exit_code == 5  # exists without --force
    res = runner.invoke(app, ["annotate", str(faulty_logs[0]), "--model", str(tmp_path / "none.json"),
                              "-o", str(tmp_path / "x.mcap")])
    assert res.exit_code == 3


def test_track_loading_rejects_logs_without_kinematics(tmp_path) -> None:
    from ctxlog.errors import InputError
    from ctxlog.log import LogWriter

    p = tmp_path / "empty.mcap"
    with LogWriter(p) as w:
        w.add_metadata("x", {"a": "b"})
    with pytest.raises(InputError, match="kinematics"):
        load_track(p)
    assert Path(p).exists()

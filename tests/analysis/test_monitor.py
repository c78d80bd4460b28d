"""Constraints, violations, vision failures, time to react and the annotated output."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis import annotate_log, learn, load_model
from ctxlog.analysis.constraints import SubtaskConstraints, parameter_values
from ctxlog.analysis.features import Track, load_track
from ctxlog.analysis.violations import detect_violations
from ctxlog.errors import ModelError
from ctxlog.log import Analysis, Kinematics, LogReader

from .conftest import truth_failures, truth_fault
from .synthetic import grasper_constraints, grasper_track


def test_learned_constraints_contain_every_training_sample(model, tracks) -> None:  # type: ignore[no-untyped-def]
    for t in tracks:
        vs = detect_violations(t, t.labels, model.constraints, 0.0, persistence_ms=0.0, tolerance_ms=0.0)
        assert vs == [], f"{t.path}: {vs[:3]}"


def _raw_samples(tracks: list[Track], arm: str, parameter: str, subtask: int) -> np.ndarray:
    """Every finite training sample of ``arm.parameter`` labelled ``subtask``, from the logs."""
    x = np.concatenate([parameter_values(t, arm, parameter)[t.labels == subtask] for t in tracks])
    return x[np.isfinite(x)]


def test_zero_margin_bounds_are_the_demonstrated_extremes(model, tracks) -> None:  # type: ignore[no-untyped-def]
    cons = model.constraints
    b0 = cons.bounds(0.0)
    assert b0.shape == (len(cons.subtasks_), len(cons.keys), 2)
    for f, key in enumerate(cons.keys):
        arm, par = key.split(".")
        for i, s in enumerate(cons.subtasks_):
            x = _raw_samples(tracks, arm, par, int(s))
            assert (b0[i, f, 0], b0[i, f, 1]) == (x.min(), x.max()), (key, s)


def test_each_sd_of_margin_widens_the_bounds_by_at_least_the_sample_sd(model, tracks) -> None:  # type: ignore[no-untyped-def]
    """k sd of margin move both bounds outward, linearly in k, by at least the pooled sd of the
    subtask's samples and at least 0.2 % of the parameter's range over the task."""
    cons = model.constraints
    b0, b1, b3 = cons.bounds(0.0), cons.bounds(1.0), cons.bounds(3.0)
    np.testing.assert_allclose(b3 - b0, 3 * (b1 - b0), rtol=1e-9, atol=1e-15)
    for f, key in enumerate(cons.keys):
        arm, par = key.split(".")
        every = np.concatenate([_raw_samples(tracks, arm, par, int(s)) for s in cons.subtasks_])
        for i, s in enumerate(cons.subtasks_):
            sd = _raw_samples(tracks, arm, par, int(s)).std()
            floor = 0.002 * (every.max() - every.min())
            lo_step, hi_step = b0[i, f, 0] - b1[i, f, 0], b1[i, f, 1] - b0[i, f, 1]
            assert lo_step >= max(sd, floor) * (1 - 1e-9) and hi_step >= max(sd, floor) * (1 - 1e-9), (key, s)
    # a per-parameter margin moves that parameter's bounds only
    per = cons.bounds({"left.z": 3.0, "left.x": 0.0})
    z, x = cons.keys.index("left.z"), cons.keys.index("left.x")
    np.testing.assert_array_equal(per[:, z], b3[:, z])
    np.testing.assert_array_equal(per[:, x], b0[:, x])


@pytest.fixture(scope="module")
def held_out(fault_free_logs):  # type: ignore[no-untyped-def]
    """(a model learned without the last subject, that subject's logs)."""
    held_subject = fault_free_logs[-1].stem.split("_T")[0]
    train = [p for p in fault_free_logs if not p.stem.startswith(held_subject + "_")]
    return learn(train, vision=False), [p for p in fault_free_logs if p.stem.startswith(held_subject + "_")]


def test_an_injected_jump_is_flagged_from_its_onset_to_its_end(held_out, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A 2 cm step of the left tool, up (z) or sideways (x), for 0.5 s at t = 6 s of a held-out
    fault-free log: at 1 sd both decodings flag exactly that parameter's upper bound from the first
    faulty sample to the last, and nothing else changes (the clean log's own violations at 1 sd,
    if any, stay as they are)."""
    from ctxlog.faults import FaultSpec, Window, inject

    m, held = held_out
    log = held[0]

    def key(v):  # type: ignore[no-untyped-def]
        return (v.decoding, v.arm, v.parameter, v.bound, v.start_ns, v.end_ns)

    clean = sorted(key(v) for v in annotate_log(log, tmp_path / "clean.mcap", m, margin=1.0, vision=False).violations)
    for par, direction in (("z", (0.0, 0.0, 1.0)), ("x", (1.0, 0.0, 0.0))):
        faulty = tmp_path / f"jump_{par}.mcap"
        inject(log, faulty, FaultSpec("jump", 0.02, Window(start_s=6.0, duration_s=0.5), direction=direction),
               replay=False)
        on, off = truth_fault(faulty)  # type: ignore[misc]
        kin = load_track(faulty).t_ns
        last = int(kin[kin < off].max())  # the window's last sample
        s = annotate_log(faulty, tmp_path / f"jump_{par}_ann.mcap", m, margin=1.0, vision=False)
        got = sorted(key(v) for v in s.violations)
        assert got == sorted([*clean, *((p, "left", par, "upper", on, last) for p in ("causal", "offline"))]), (got, clean)


def test_persistence_filter_and_run_length_events() -> None:
    n = 1000  # 1 kHz
    g = np.full(n, 0.5)
    g[100:105] = 2.0   # 5 ms spike: filtered at 10 ms
    g[500:540] = 2.0   # 40 ms excursion: one violation
    tr, cons = grasper_track(g), grasper_constraints(n)
    t = tr.t_ns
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
    boundary; at the default (calibrated) margin both decodings raise a grasper violation before the
    block drops (only the last part of "Grabbing" is accepted near that boundary)."""
    log = sample_logs / "F1_grasper_open.mcap"
    if not log.exists():
        pytest.skip(f"{log} not generated")
    s, fails, fault, first = _first_violation_vs_failure(model, log, tmp_path / "f1.mcap", None)
    t_drop = min(ns for t, ns in fails)
    assert first is not None and fault[0] - 1e6 <= first < t_drop
    assert min(v.start_ns for v in s.violations if v.decoding == "offline") < t_drop
    assert min(v.start_ns for v in s.violations if v.decoding == "causal") < t_drop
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
    reacted: dict[str, set[str]] = {}
    for log in faulty_logs:
        fails = truth_failures(log)
        if not fails:
            continue
        # at 1 sd: the calibrated left z margin (2 sd) flags F3's dive only as it bottoms out, after
        # the collision (docs/results.md), so the time to react is checked at a fixed margin
        s = annotate_log(log, tmp_path / f"{log.stem}_v.mcap", model, margin=1.0)
        t_fail = fails[0][1]
        near = [f for f in s.failures if abs(f.time_ns - t_fail) < 1.5e9]
        found += bool(near)
        # time to react against the injector's own fault onset: the warning comes within 10 ms
        # of it, so the lead time is the detected failure's time minus that onset (to 10 ms)
        on, _ = truth_fault(log)  # type: ignore[misc]
        for r in s.reactions:
            assert 0 <= r.violation.start_ns - on <= 10e6, (log.name, r.decoding, (r.violation.start_ns - on) / 1e9)
            assert r.seconds == pytest.approx((r.failure.time_ns - on) / 1e9, abs=0.010), (log.name, r.decoding)
        if s.reactions:
            reacted[log.stem] = {r.decoding for r in s.reactions}
            with LogReader(tmp_path / f"{log.stem}_v.mcap") as rd:  # the channel carries the same figures
                ev = rd.events(Analysis.TIME_TO_REACT)
            assert sorted(float(e.metadata["seconds"]) for e in ev) == \
                pytest.approx(sorted(r.seconds for r in s.reactions), abs=1e-4)
    assert found >= 1
    assert reacted == {"F1_grasper_open": {"offline", "causal"}, "F3_jump": {"offline", "causal"}}


def test_held_out_fault_free_log_raises_no_alarm(held_out, tmp_path) -> None:  # type: ignore[no-untyped-def]
    m, held = held_out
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
        assert r.channel("/ctxlog/subtask").metadata["decoding"] == "offline"
        assert r.channel("/ctxlog/subtask_causal").metadata["decoding"] == "causal"
        ev = r.events("/ctxlog/violations")
        assert len(ev) == len(s.violations) > 0  # margin 0 on a faulty log
        assert {"parameter", "arm", "subtask", "subtask_name", "bound", "limit", "extreme", "unit", "margin_sd",
                "decoding"} <= set(ev[0].metadata)
        att = r.attachments()
        bounds = json.loads(att["ctxlog.bounds.json"])
        assert bounds["margin_sd"] == 0.0 and bounds["parameters"][0]["bounds"]
        assert json.loads(att["ctxlog.model.json"])["kind"] == "ctxlog.ContextModel"
        ann = r.metadata()["ctxlog.annotation"]
        assert ann["model_sha256"] == model.sha256
        assert json.loads(ann["decodings"]) == ["offline", "causal"] and ann["causal_decoding"] == "forward-filter"
        assert bounds["decoding"] == "offline"
        # the decoding is keyed "decoding" everywhere under /ctxlog/, never "path" (its former name)
        for t in sorted(x for x in topics if x.startswith("/ctxlog/")):
            assert "path" not in r.channel(t).metadata, t
            if r.channel(t).schema == "foxglove.Event":
                assert not any("path" in e.metadata for e in r.events(t)), t
        assert {e.metadata["decoding"] for e in r.events("/ctxlog/time_to_react")} <= {"offline", "causal"}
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
    # the compact encoding is reused while the content is unchanged, never stale: an in-place change is seen
    text, sha = m2.compact_json()
    assert text == m2.dumps(indent=None) and sha == model.sha256
    m2.params["persistence_ms"] = float(m2.params.get("persistence_ms", 10.0)) + 0.5
    assert m2.sha256 != sha and json.loads(m2.compact_json()[0])["params"] == m2.params
    m2.params["persistence_ms"] -= 0.5
    assert m2.compact_json() == (text, sha)
    # changes that Python calls equal but that encode otherwise are seen too
    value = m2.params["persistence_ms"]
    for change in ("int", "order", "negative zero"):
        if change == "int":
            m2.params["persistence_ms"] = int(value)  # 10.0 -> 10
        elif change == "order":
            m2.params["persistence_ms"] = value
            m2.params["method"] = m2.params.pop("method")
        else:
            k = m2.calibration.margins.index(0.0)
            m2.calibration.margins[k] = -0.0
        got = m2.compact_json()
        assert got[0] == m2.dumps(indent=None) and got[0] != text and got[1] != sha, change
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
    # the chosen margin is also said in plain words (issue #18): "bounds widened by K sd ..."
    from ctxlog.analysis.model import load_model

    text = " ".join(res.output.split())
    k = f"{load_model(mp).default_margin_sd:g}"
    assert f"smallest uniform margin free of false alarms: {k} sd" in text
    assert (f"In plain words: even bounds widened by {k} sd of the demonstrations raised alarms" in text
            or f"In plain words: bounds widened by {k} sd of the demonstrations" in text), text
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


@pytest.mark.shared
def test_learn_refuses_an_unlabelled_log_of_other_fields_before_fitting(fault_free_logs, shared_data,  # type: ignore[no-untyped-def]
                                                                        tmp_path) -> None:
    import converters

    real = tmp_path / "range.mcap"  # the real Raven II recording: positions only, no labels
    converters.convert(shared_data / "raven2_sim" / "teleop_data" / "range.csv", real)
    seen: list[str] = []
    with pytest.raises(ModelError, match=r"range\.mcap: an unlabelled log gives 35 segmentation features where the "
                                         r"labelled logs give 109 \(left: position where S1_T1\.mcap records position, "
                                         r"orientation, joint_positions, grasper_angle"):
        learn([*fault_free_logs[:2], real], vision=False, on_progress=seen.append)
    assert seen == []  # refused before any fit


def test_learn_labels_an_unlabelled_log_of_the_same_fields_with_its_segmenter(fault_free_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from ctxlog.log.rewrite import rewrite

    bare = tmp_path / "bare.mcap"  # a demonstration with its labels removed
    rewrite(fault_free_logs[4], bare, drop=lambda topic: topic.startswith("/labels/"))
    assert load_track(bare).labels is None
    m = learn([fault_free_logs[0], fault_free_logs[2], bare], vision=False, margins=(0, 1))
    labelled = learn([fault_free_logs[0], fault_free_logs[2]], vision=False, margins=(0, 1))
    # its samples widen the constraints (at 0 sd the bounds are the extremes of every log used)
    lo, hi = m.constraints.bounds(0.0)[..., 0], m.constraints.bounds(0.0)[..., 1]
    lo2, hi2 = labelled.constraints.bounds(0.0)[..., 0], labelled.constraints.bounds(0.0)[..., 1]
    assert (lo <= lo2).all() and (hi >= hi2).all() and ((lo < lo2) | (hi > hi2)).any()
    assert m.provenance["subjects"] == labelled.provenance["subjects"]  # the segmentation learned from labels only

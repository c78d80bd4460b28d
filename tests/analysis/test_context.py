"""Boundary rule: per-transition windows, subtask edge envelopes, overstay, strict causality."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctxlog.analysis import annotate_log, load_model
from ctxlog.analysis.constraints import SubtaskConstraints
from ctxlog.analysis.features import Track, load_track
from ctxlog.analysis.model import transition_windows
from ctxlog.analysis.violations import context_bounds, detect_violations
from ctxlog.log import Kinematics

from .conftest import truth_failures

T0 = np.int64(1_700_000_000_000_000_000)


def _track(g: np.ndarray, labels: np.ndarray, name: str = "synthetic") -> Track:
    n = len(g)
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000  # 1 kHz
    kin = Kinematics(t_ns=t, position=np.zeros((n, 3)), grasper_angle=g)
    return Track(name, t, {"left": kin}, labels, "subtask", {0: "Grabbing", 1: "Moving up"}, 1000.0)


def _grab_then_lift() -> tuple[Track, SubtaskConstraints]:
    """Subtask 0: jaws open (1.0 rad), closing over 0.5 s, then closed (0.1 rad) for its last
    0.5 s; subtask 1: closed. The grasper moves only inside subtask 0."""
    g = np.r_[np.full(500, 1.0), np.linspace(1.0, 0.1, 500), np.full(500, 0.1), np.full(1000, 0.1)]
    y = np.r_[np.zeros(1500, np.int64), np.ones(1000, np.int64)]
    tr = _track(g, y, "train")
    return tr, SubtaskConstraints(parameters=("grasper",), arms=("left",)).fit([tr], [y])


def test_only_the_neighbours_end_is_borrowed_near_a_boundary() -> None:
    """The F1 situation: jaws forced open 0.1 s after a (correct) Grabbing -> Moving up boundary.
    The former rule accepts it under the whole "Grabbing" envelope for the whole tolerance; the
    new one only accepts what the last 0.2 s of "Grabbing" looked like (closed) and flags it."""
    train, cons = _grab_then_lift()
    g = train.arms["left"].grasper_angle.copy()
    g[1600:1900] = 0.9  # opened 0.1 s into "Moving up"
    tr = _track(g, train.labels)
    ids = train.labels
    old = detect_violations(tr, ids, cons, 0.0, tolerance_ms=300.0, edges=False)
    # hidden by the neighbour's whole envelope until the tolerance runs out, 0.2 s after the onset
    assert len(old) == 1 and old[0].start_ns == int(tr.t_ns[1801])
    new = detect_violations(tr, ids, cons, 0.0, windows={"0->1": {"late_ms": 300.0, "early_ms": 300.0}})
    assert len(new) == 1 and new[0].start_ns == int(tr.t_ns[1600]) and new[0].subtask == 1
    # a boundary predicted 0.6 s early: the last closing motion (0.28 -> 0.1 rad) is labelled
    # "Moving up"; an early window that long accepts it as the end of "Grabbing", a short one not
    early = ids.copy()
    early[900:1500] = 1
    assert detect_violations(train, early, cons, 0.0, windows={"0->1": {"early_ms": 700.0}}) == []
    vs = detect_violations(train, early, cons, 0.0, windows={"0->1": {"early_ms": 200.0}})
    assert len(vs) == 1 and vs[0].start_ns == int(train.t_ns[900]) and vs[0].bound == "upper"


def test_overstay_accepts_the_next_subtask_once_the_run_is_longer_than_any_demo() -> None:
    """A segmenter that keeps saying "Grabbing" after every demonstration had moved on: the
    next subtask's start is accepted only beyond the shortest demonstrated duration."""
    g = np.r_[np.full(1000, 1.0), np.full(1000, 0.2)]
    y0 = np.r_[np.zeros(1000, np.int64), np.ones(1000, np.int64)]
    tr = _track(g, y0, "train")
    cons = SubtaskConstraints(parameters=("grasper",), arms=("left",)).fit([tr], [y0])
    lagging = np.zeros(2000, np.int64)  # never leaves subtask 0
    kw = {"windows": {}, "tolerance_ms": 0.0, "decoding": "causal"}
    assert len(detect_violations(tr, lagging, cons, 0.0, **kw)) == 1  # 0.2 rad is outside subtask 0
    assert detect_violations(tr, lagging, cons, 0.0, sequence=[0, 1], min_duration_s={0: 1.0, 1: 1.0},
                             **kw) == []
    # a too-long shortest duration (1.5 s) accepts it only from 1.5 s on: the first 0.5 s alarm
    vs = detect_violations(tr, lagging, cons, 0.0, sequence=[0, 1], min_duration_s={0: 1.5, 1: 1.0}, **kw)
    assert len(vs) == 1 and vs[0].start_ns == int(tr.t_ns[1000]) and vs[0].end_ns == int(tr.t_ns[1500])


def test_transition_windows_from_signed_errors() -> None:
    errs = [{"0->1": [0.1]}, {"0->1": [-0.2]}, {"0->1": [0.05]}]
    w = transition_windows(errs, {0: 2.0, 1: 0.3, 2: 1.0}, default_ms=500.0, z=0.0, sequence=[0, 1, 2],
                           max_durations_s={0: 2.5, 1: 0.4, 2: 1.2})
    assert w["0->1"]["late_ms"] == pytest.approx(150.0)  # largest delay + 50 ms
    assert w["0->1"]["early_ms"] == pytest.approx(150.0)  # 200 + 50, capped at half of subtask 1 (0.3 s)
    assert w["1->2"]["late_ms"] == pytest.approx(150.0)  # never seen: default 500, capped at 0.15 s
    assert w["0->2"]["skipped"] == [1] and w["0->2"]["late_ms"] == pytest.approx(500.0 + 400.0)
    assert "skipped" not in w["0->1"]


def test_causal_path_accepts_from_past_samples_only(model, fault_free_logs) -> None:  # type: ignore[no-untyped-def]
    tr = load_track(fault_free_logs[0])
    ids = model.segmenter.predict_causal(tr)
    cal = model.calibration
    d_min = cal.min_duration_s
    seq = model.reference["sequence"]
    kw = {"windows": cal.transition_windows["causal"], "default_ms": cal.tolerance_ms["causal"],
          "first": seq[0], "last": seq[-1], "sequence": seq, "min_duration_s": d_min, "causal": True}
    full = context_bounds(tr.t_ns, ids, model.constraints, 1.0, **kw)
    for k in (len(ids) // 3, len(ids) // 2, len(ids) - 7):
        part = context_bounds(tr.t_ns[:k], ids[:k], model.constraints, 1.0, **kw)
        for (_, lo, hi), (_, lo_k, hi_k) in zip(full, part, strict=True):
            np.testing.assert_array_equal(lo[:k], lo_k)
            np.testing.assert_array_equal(hi[:k], hi_k)
    # the offline decoding looks ahead (late windows), so it differs somewhere on a prefix
    off = context_bounds(tr.t_ns, ids, model.constraints, 1.0, **{**kw, "causal": False})
    assert any((np.nan_to_num(a[1]) != np.nan_to_num(b[1])).any() for a, b in zip(full, off, strict=True))


def test_left_grasper_false_alarms_on_held_out_demos(model) -> None:  # type: ignore[no-untyped-def]
    """Calibration on the sample logs: the left grasper no longer alarms on most held-out
    fault-free logs at every margin (former rule: 90 % offline / 70 % causal at 1 sd)."""
    cal = model.calibration
    i = cal.margins.index(1.0)
    rate = cal.per_parameter_false_alarm_rate
    assert rate["offline"]["left.grasper"][i] <= 0.2
    assert rate["causal"]["left.grasper"][i] <= 0.2
    assert cal.boundary_rule is not None and cal.boundary_rule.startswith("edge envelopes")
    w = cal.transition_windows["causal"]
    assert all(set(v) >= {"late_ms", "early_ms", "n"} for v in w.values())


def test_block_drop_flagged_on_both_paths_before_it_falls(model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    log = sample_logs / "F1_grasper_open.mcap"
    if not log.exists():
        pytest.skip(f"{log} not generated")
    t_drop = min(ns for t, ns in truth_failures(log) if t == "block_dropped_unintended")
    for margin in (None, 0.0, 1.0):
        s = annotate_log(log, tmp_path / "f1.mcap", model, margin=margin, vision=False, overwrite=True)
        for p in ("offline", "causal"):
            first = min(v.start_ns for v in s.violations if v.decoding == p)
            assert first < t_drop, (margin, p, (first - t_drop) / 1e9)


def test_old_model_files_keep_the_former_rule(model, faulty_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    doc = json.loads(model.dumps())
    for k in ("boundary_rule", "transition_windows", "subtask_duration_s", "window_cap_frac"):
        doc["state"]["calibration"].pop(k)
    p = tmp_path / "old.json"
    p.write_text(json.dumps(doc))
    old = load_model(p)
    s = annotate_log(faulty_logs[0], tmp_path / "o.mcap", old, margin=1.0, vision=False)
    tr = load_track(faulty_logs[0])
    seq = old.reference["sequence"]
    want = []
    for path, ids in (("offline", old.segmenter.predict(tr)), ("causal", old.segmenter.predict_causal(tr))):
        want += detect_violations(tr, ids, old.constraints, 1.0, tolerance_ms=old.calibration.tolerance_ms[path],
                                  first=seq[0], last=seq[-1], decoding=path, edges=False)
    assert sorted((v.start_ns, v.decoding, v.parameter) for v in s.violations) == \
        sorted((v.start_ns, v.decoding, v.parameter) for v in want)


def test_a_log_the_model_does_not_fit_names_both_files_and_what_the_log_has(model, sample_logs, tmp_path):
    """One arm missing: the error says which log and which model, once each, and lists the
    log's arms and fields."""
    from ctxlog.errors import InputError
    from ctxlog.log import rewrite

    one_arm = tmp_path / "left_only.mcap"
    rewrite(sample_logs / "S1_T1.mcap", one_arm, drop=lambda t: t == "/kinematics/right")
    mpath = tmp_path / "model.json"
    model.save(mpath)
    with pytest.raises(InputError) as exc:
        annotate_log(one_arm, tmp_path / "o.mcap", load_model(mpath), vision=False)
    msg = str(exc.value)
    assert msg.count(str(one_arm)) == 1
    assert f"against model {mpath}" in msg
    assert "the log has left arm: " in msg and "position" in msg and "right arm" not in msg
    assert not (tmp_path / "o.mcap").exists()

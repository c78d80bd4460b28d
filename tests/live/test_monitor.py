"""The live Monitor gives the causal decoding of annotate, sample by sample, on every sample log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis import annotate_log
from ctxlog.analysis.features import runs
from ctxlog.errors import InputError, ModelError
from ctxlog.live import Monitor
from ctxlog.log import LogReader

from .conftest import causal_violations, first_failure_ns

LOGS = sorted((Path(__file__).resolve().parents[2] / "sample_logs").glob("*.mcap"))


def feed(mon: Monitor, tr, blocks):  # type: ignore[no-untyped-def]
    """Give ``tr``'s samples to ``mon`` in blocks of the sizes ``blocks`` yields; all alerts."""
    alerts, i = [], 0
    while i < len(tr):
        sl = slice(i, i + next(blocks))
        alerts += mon.update({a: k.select(sl) for a, k in tr.arms.items()})
        i = sl.stop
    return alerts + mon.finish()


def key(v):  # type: ignore[no-untyped-def]
    return (v.start_ns, v.arm, v.parameter, v.bound, v.subtask)


@pytest.mark.parametrize("log", LOGS, ids=[p.stem for p in LOGS])
def test_monitor_equals_the_causal_path_sample_by_sample(live_model, log: Path) -> None:  # type: ignore[no-untyped-def]
    tr, ids, batch = causal_violations(live_model, log)
    mon = Monitor(live_model, margin=0.0)
    alerts = feed(mon, tr, iter(lambda: 1, None))
    st, _, val = runs(ids)
    assert [(a.t_ns, a.subtask) for a in alerts if a.kind == "subtask"] == \
        [(int(tr.t_ns[i]), int(c)) for i, c in zip(st, val, strict=True)]
    got = sorted(mon.violations, key=key)
    want = sorted(batch, key=key)
    assert got == want
    assert [v.steps for v in got] == [v.steps for v in want]
    starts = [a for a in alerts if a.kind == "violation_start"]
    ends = [a for a in alerts if a.kind == "violation_end"]
    assert sorted((a.violation for a in ends), key=key) == want
    assert sorted(a.t_ns for a in starts) == sorted(v.start_ns for v in want)
    # a violation is known once it has lasted the persistence (10 ms), never before its first sample
    for a in starts:
        assert a.t_ns <= a.detected_ns <= a.t_ns + 10_000_000
    assert all(a.detected_ns >= a.t_ns for a in alerts)


@pytest.mark.parametrize("log", [LOGS[0], LOGS[2], LOGS[-5]], ids=lambda p: p.stem)
def test_any_block_split_gives_the_same_result(live_model, log: Path) -> None:  # type: ignore[no-untyped-def]
    tr, _, batch = causal_violations(live_model, log, margin=1.0)
    rng = np.random.default_rng(7)
    mon = Monitor(live_model, margin=1.0)
    alerts = feed(mon, tr, iter(lambda: int(rng.integers(1, 400)), None))
    assert sorted(mon.violations, key=key) == sorted(batch, key=key)
    one = Monitor(live_model, margin=1.0)
    assert [(a.kind, a.t_ns) for a in feed(one, tr, iter(lambda: len(tr), None))] != [] and \
        sorted(one.violations, key=key) == sorted(batch, key=key)
    assert len([a for a in alerts if a.kind == "subtask"]) >= 5


def test_predicted_failure_equals_annotate_and_comes_before_the_drop(live_model, live_risk, sample_logs,
                                                                      tmp_path) -> None:  # type: ignore[no-untyped-def]
    f1 = sample_logs / "F1_grasper_open.mcap"
    risk_file = live_risk.save(tmp_path / "risk.json")
    s = annotate_log(f1, tmp_path / "f1.mcap", live_model, margin=0.0, vision=False, risk=risk_file)
    want = s.extra["risk_alarm"]
    assert want is not None
    tr, _, _ = causal_violations(live_model, f1)
    mon = Monitor(live_model, margin=0.0, risk=risk_file)
    alerts = feed(mon, tr, iter(lambda: 1, None))
    got = [a for a in alerts if a.kind == "predicted_failure"]
    assert len(got) == 1 and got[0].alarm is not None
    assert got[0].alarm.to_dict() == want
    drop = first_failure_ns(f1)
    assert drop is not None and got[0].t_ns <= got[0].detected_ns < drop  # live, before the block falls
    with LogReader(tmp_path / "f1.mcap") as r:
        assert r.events("/ctxlog/risk_alarms")[0].start_ns == got[0].t_ns
    # the harmless runs raise none
    tr2, _, _ = causal_violations(live_model, sample_logs / "S2_T1.mcap")
    assert [a for a in feed(Monitor(live_model, margin=0.0, risk=live_risk), tr2, iter(lambda: 50, None))
            if a.kind == "predicted_failure"] == []
    json.dumps([a.to_dict() for a in alerts])  # JSON lines for --json


def test_errors_name_what_is_wrong(live_model, live_risk, sample_logs) -> None:  # type: ignore[no-untyped-def]
    tr, _, _ = causal_violations(live_model, sample_logs / "S1_T2.mcap")
    mon = Monitor(live_model, margin=0.0)
    mon.update({a: k.select(slice(0, 20)) for a, k in tr.arms.items()})
    with pytest.raises(InputError, match=rf"sample at {int(tr.t_ns[5])} ns is not after the previous one"):
        mon.update({a: k.select(slice(5, 6)) for a, k in tr.arms.items()})
    with pytest.raises(InputError, match="other sample times"):
        mon.update({"left": tr.arms["left"].select(slice(30, 31)), "right": tr.arms["right"].select(slice(31, 32))})
    with pytest.raises(ModelError, match="fitted at margin '0', not '1'"):
        Monitor(live_model, margin=1.0, risk=live_risk)
    mon.finish()
    with pytest.raises(InputError, match="after finish"):
        mon.update({a: k.select(slice(40, 41)) for a, k in tr.arms.items()})


def test_rate_parameters_are_monitored_causally(sample_logs) -> None:  # type: ignore[no-untyped-def]
    """vx / speed / grasper_rate are backward rates over 10 ms: sample by sample, the monitor's
    violations are still the batch causal decoding's (the first 10 samples wait for sample 10)."""
    from ctxlog.analysis import learn

    logs = sorted(sample_logs.glob("S*_T*.mcap"))[:6]
    model = learn(logs, parameters=("z", "grasper", "vx", "speed", "grasper_rate"), vision=False)
    for log in (sample_logs / "F1_grasper_open.mcap", sample_logs / "F3_jump.mcap"):
        tr, _, batch = causal_violations(model, log)
        assert {v.parameter for v in batch} & {"vx", "speed", "grasper_rate"}  # the rates do fire
        mon = Monitor(model, margin=0.0)
        feed(mon, tr, iter(lambda: 1, None))
        assert sorted(mon.violations, key=key) == sorted(batch, key=key)


@pytest.mark.parametrize("normalize", ["log", "both", "ensemble"])
def test_a_log_normalized_segmenter_is_followed_frame_by_frame(sample_logs, normalize: str) -> None:  # type: ignore[no-untyped-def]
    """normalize="log" standardizes each feature by the log's running mean and sd ("both": the raw
    features beside them): the monitor carries the running sums, and its subtasks and violations
    are still the batch causal decoding's."""
    from ctxlog.analysis import learn

    model = learn(sorted(sample_logs.glob("S*_T*.mcap"))[:6], vision=False,
                  segmenter_params={"normalize": normalize, "warmup_s": 0.5})
    assert model.segmenter.normalize == normalize
    log = sample_logs / "F1_grasper_open.mcap"
    tr, ids, batch = causal_violations(model, log)
    mon = Monitor(model, margin=0.0)
    rng = np.random.default_rng(3)
    alerts = feed(mon, tr, iter(lambda: int(rng.integers(1, 120)), None))
    st, _, val = runs(ids)
    assert [(a.t_ns, a.subtask) for a in alerts if a.kind == "subtask"] == \
        [(int(tr.t_ns[i]), int(c)) for i, c in zip(st, val, strict=True)]
    assert sorted(mon.violations, key=key) == sorted(batch, key=key)


def test_a_violations_extreme_is_over_its_own_samples() -> None:
    """A 40 ms excursion to 2.0 rad, later a 5 ms spike to 3.0 (below the persistence): the
    violation's extreme is 2.0 (reduceat over the run starts alone ran on to the log's end)."""
    from ctxlog.analysis.violations import detect_violations
    from tests.analysis.synthetic import grasper_constraints, grasper_track

    n = 1000
    g = np.full(n, 0.5)
    g[500:540] = 2.0
    g[800:805] = 3.0
    tr, cons = grasper_track(g), grasper_constraints(n)
    t = tr.t_ns
    (v,) = detect_violations(tr, np.zeros(n, np.int64), cons, 1.0, persistence_ms=10.0)
    assert (v.extreme, v.start_ns, v.end_ns) == (2.0, int(t[500]), int(t[539]))

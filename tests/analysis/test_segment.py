"""Segmenters: interface contract, JSON round trip, and leave-one-subject-out accuracy."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from ctxlog.analysis.features import UNLABELLED, load_track, runs
from ctxlog.analysis.loso import loso
from ctxlog.analysis.segment import (
    HSMMSegmenter,
    PaperSegmenter,
    frame_accuracy,
    make_segmenter,
    mean_iou,
    segment_overlap,
    segmenter_from_json,
)
from ctxlog.errors import ModelError, NotFittedError

# The paper baseline's variational EM is the slow part of the suite: fewer iterations in the
# tests (the boundaries it finds barely change; docs/analysis.md uses the defaults).
PAPER_TEST_PARAMS = {"max_iter": 30}


def test_metrics_on_known_sequences() -> None:
    gt = np.array([0] * 10 + [1] * 10 + [-1] * 5)
    pred = np.array([0] * 5 + [1] * 15 + [1] * 5)
    assert segment_overlap(pred, gt) == pytest.approx((0.5 + 1.0) / 2)
    assert frame_accuracy(pred, gt) == pytest.approx(15 / 20)
    assert mean_iou(pred, gt) == pytest.approx((5 / 10 + 10 / 15) / 2)
    s, e, v = runs(gt)
    assert s.tolist() == [0, 10, 20] and e.tolist() == [10, 20, 25] and v.tolist() == [0, 1, -1]


def test_interface_and_json_round_trip(tracks) -> None:  # type: ignore[no-untyped-def]
    train, test = tracks[:-1], tracks[-1]
    for method in ("hmm", "paper"):
        seg = make_segmenter(method, **(PAPER_TEST_PARAMS if method == "paper" else {}))
        with pytest.raises(NotFittedError):
            seg.predict(test)
        assert seg.fit(train, [t.labels for t in train]) is seg
        doc = json.loads(json.dumps(seg.to_json(), allow_nan=False))
        seg2 = segmenter_from_json(doc)
        assert type(seg2) is type(seg) and seg2.get_params() == seg.get_params()
        # label names: arrays in memory, the object names_ in the file, the logs' own names
        assert seg.labels_.dtype == np.int64 and seg.label_names_.shape == seg.labels_.shape
        named = {i: n for t in train for i, n in t.label_names.items()}
        assert seg.names() == {i: named[i] for i in seg.labels_.tolist()} and len(seg.labels_) >= 5
        assert [seg.label_name(i) for i in seg.labels_] == seg.label_names_.tolist() == list(doc["state"]["names_"].values())
        assert list(doc["state"]["names_"]) == [str(i) for i in seg.labels_] and "labels_" not in doc["state"]
        assert seg2.names() == seg.names() and seg2.labels_.dtype == np.int64
        assert seg.label_name(99) == "99" and seg.label_name(99, "?") == "?"
        np.testing.assert_array_equal(seg2.predict(test), seg.predict(test))
        if seg.causal_supported:
            np.testing.assert_array_equal(seg2.predict_causal(test), seg.predict_causal(test))
    with pytest.raises(ModelError):
        make_segmenter("nope")
    bad = {**doc, "state": {**doc["state"], "names_": ["Start"]}}
    with pytest.raises(ModelError, match="names_"):
        segmenter_from_json(bad)


def test_label_names_keep_the_order_the_logs_gave_them(tracks) -> None:  # type: ignore[no-untyped-def]
    """Samples no log labels are state -1, the first of the sorted ``states_``; their name
    ("unlabelled") comes after the logs' own names, and the file keeps that order."""
    train = tracks[:3]
    labels = [t.labels.copy() for t in train]
    labels[0][:300] = UNLABELLED
    seg = HSMMSegmenter().fit(train, labels)
    assert seg.states_[0] == UNLABELLED and seg.labels_[-1] == UNLABELLED != seg.labels_[0]
    first = int(seg.states_[1])
    assert seg.label_name(UNLABELLED) == "unlabelled" and seg.label_name(first) == train[0].label_names[first]
    doc = json.loads(json.dumps(seg.to_json()))
    keys = list(doc["state"]["names_"])
    assert keys[-1] == "-1" and keys[0] == str(seg.states_[1])
    assert json.dumps(segmenter_from_json(doc).to_json()) == json.dumps(doc)


def test_causal_decoding_uses_the_past_only(tracks) -> None:  # type: ignore[no-untyped-def]
    seg = HSMMSegmenter().fit(tracks[:-1], [t.labels for t in tracks[:-1]])
    full = tracks[-1]
    cut = len(full) // 2
    half = load_track(full.path)
    half.t_ns = half.t_ns[:cut]
    half.arms = {a: k.select(slice(0, cut)) for a, k in half.arms.items()}
    a = seg.predict_causal(full)[:cut]
    b = seg.predict_causal(half)
    # identical except possibly the last decimation frame (features need the frame's sample)
    assert np.mean(a == b) > 0.99


def test_default_beats_paper_on_sample_logs_loso(tracks) -> None:  # type: ignore[no-untyped-def]
    ours = loso(tracks, "hmm")
    paper = loso(tracks, "paper", PAPER_TEST_PARAMS, causal=False)
    print(f"\nsample logs LOSO overlap: hmm {ours['mean']['overlap']:.3f} (causal "
          f"{ours['mean']['causal_overlap']:.3f}), paper {paper['mean']['overlap']:.3f}")
    assert ours["mean"]["overlap"] > paper["mean"]["overlap"]
    assert ours["mean"]["accuracy"] > paper["mean"]["accuracy"]
    assert ours["mean"]["overlap"] > 0.7


@pytest.mark.shared
def test_default_beats_paper_on_jigsaws_knot_tying_loso(jigsaws_logs) -> None:  # type: ignore[no-untyped-def]
    tr = [load_track(p) for p in jigsaws_logs]
    assert sorted({t.subject for t in tr}) == ["E", "G", "H", "I"]
    ours = loso(tr, "hmm")
    # 2000-frame trials: the baseline's EM dominates the suite, so it runs at 15 Hz here
    paper = loso(tr, "paper", {**PAPER_TEST_PARAMS, "max_iter": 20, "frame_rate_hz": 15.0}, causal=False)
    print(f"\nJIGSAWS knot tying LOSO overlap: hmm {ours['mean']['overlap']:.3f} (causal "
          f"{ours['mean']['causal_overlap']:.3f}), paper {paper['mean']['overlap']:.3f}")
    assert ours["mean"]["overlap"] > paper["mean"]["overlap"] + 0.1
    # the grammar is learned, not left-to-right: repeated gestures are decoded as such
    seg = HSMMSegmenter().fit(tr[1:], [t.labels for t in tr[1:]])
    names = [seg.label_name(int(v)) for v in runs(seg.predict(tr[0]))[2] if v >= 0]
    assert names.count("G13") >= 2 and names.count("G14") >= 2


def test_paper_prunes_to_the_known_number_of_subtasks(tracks) -> None:  # type: ignore[no-untyped-def]
    seg = PaperSegmenter(**PAPER_TEST_PARAMS).fit(tracks[:-1], [t.labels for t in tracks[:-1]])
    pred = seg.predict(tracks[-1])
    assert [int(v) for v in runs(pred)[2]] == seg.sequence_.tolist()


def test_sparse_viterbi_equals_the_dense_recursion(model, tracks) -> None:  # type: ignore[no-untyped-def]
    """The predecessor-list Viterbi decodes exactly the dense one: on every training log and on
    emissions built to tie (rounded, all equal, blocks of -inf)."""
    seg = model.segmenter
    logA, logs, loge, lab = seg._expanded()
    rng = np.random.default_rng(0)
    for tr in tracks:
        _, ll = seg.frame_loglik(tr)
        variants = [ll, np.round(ll), np.zeros_like(ll), rng.normal(size=ll.shape) * 50]
        blocked = ll.copy()
        blocked[:40, 2:] = -np.inf
        for v in [*variants, blocked]:
            dense = lab[HSMMSegmenter._viterbi_dense(logA, logs, loge, v[:, lab])]
            assert np.array_equal(seg._viterbi(v), dense)


# --------------------------------------------------------------------------------------------
# The estimator contract (scikit-learn's), over every learner: segmenters, constraints, risk


def _risk_runs() -> tuple[list[list[Any]], list[int | None], list[list[Any]], list[int | None]]:
    """Two sets of (violation runs, failure times): grips loosened without harm and grips that
    open until the block slips (at 0.38 rad of excess), with different harmless levels."""
    from .test_risk import DROPS, drop_time, ramp, viol

    harmless_a = [[viol("grasper", "upper", 1000, ramp(x))] for x in (0.2, 0.25, 0.33, 0.3)]
    harmless_b = [[viol("grasper", "upper", 1000, ramp(x))] for x in (0.05, 0.1, 0.12)]
    fails = [drop_time(x) for x in (0.8, 1.0, 1.2)]
    return harmless_a + DROPS, [None] * 4 + fails, harmless_b + DROPS, [None] * 3 + fails


def _estimators(tracks: list[Any]) -> list[tuple[Any, Any, Any, Any]]:
    """(unfitted estimator, fit on A, fit on B, predictions) per learner."""
    from ctxlog.analysis.constraints import SubtaskConstraints
    from ctxlog.analysis.risk import FailureRisk

    a, b, test = tracks[:3], tracks[3:6], tracks[-1]
    ra, fa, rb, fb = _risk_runs()

    def seg_pred(s: Any) -> Any:
        return (s.predict(test), s.predict_causal(test)) if s.causal_supported else (s.predict(test),)

    def cons_pred(c: Any) -> Any:
        keys = np.array([0, 1, 2, 3, 4, 99], np.int64)
        return (c.bounds(1.0), c.bounds({"left.z": 2.0}), *[x for t in c.edge_tables(1.0, "head", keys) for x in t])

    def risk_pred(r: Any) -> Any:
        return tuple(-1 if (al := r.alarm(run)) is None else al.t_ns for run in ra + rb)

    return [
        (HSMMSegmenter(), lambda e: e.fit(a, [t.labels for t in a]), lambda e: e.fit(b, [t.labels for t in b]),
         seg_pred),
        (PaperSegmenter(**PAPER_TEST_PARAMS), lambda e: e.fit(a, [t.labels for t in a]),
         lambda e: e.fit(b, [t.labels for t in b]), seg_pred),
        (SubtaskConstraints(), lambda e: e.fit(a, [t.labels for t in a]), lambda e: e.fit(b, [t.labels for t in b]),
         cons_pred),
        (FailureRisk(), lambda e: e.fit(ra, fa), lambda e: e.fit(rb, fb), risk_pred),
    ]


def _round_trip(est: Any) -> Any:
    from ctxlog.analysis.constraints import SubtaskConstraints
    from ctxlog.analysis.risk import FailureRisk

    if isinstance(est, FailureRisk):
        return FailureRisk.from_dict(json.loads(json.dumps(est.to_dict(), allow_nan=False)))
    doc = json.loads(json.dumps(est.to_json(), allow_nan=False))
    return SubtaskConstraints.from_json(doc) if isinstance(est, SubtaskConstraints) else segmenter_from_json(doc)


def _same(p: Any, q: Any) -> None:
    assert len(p) == len(q)
    for x, y in zip(p, q, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_every_learner_keeps_the_estimator_contract(tracks) -> None:  # type: ignore[no-untyped-def]
    from sklearn.base import BaseEstimator, clone
    from sklearn.exceptions import NotFittedError as SklearnNotFitted

    for est, fit_a, fit_b, pred in _estimators(tracks):
        name = type(est).__name__
        assert isinstance(est, BaseEstimator), name
        # unfitted: scikit-learn's NotFittedError, which is also ctxlog's ModelError (exit code 3)
        with pytest.raises(SklearnNotFitted) as ei:
            pred(est)
        assert isinstance(ei.value, ModelError) and isinstance(ei.value, NotFittedError)
        assert f"{name} is not fitted" in str(ei.value)
        assert fit_a(est) is est, name
        p_a = pred(est)
        # clone: same parameters, no learned state
        c = clone(est)
        assert c.get_params() == est.get_params() and not any(k.endswith("_") for k in vars(c)), name
        with pytest.raises(SklearnNotFitted):
            pred(c)
        # a JSON round trip predicts the same
        _same(pred(_round_trip(est)), p_a)
        # a second fit forgets the first: refitted on B it predicts what a fresh fit on B does
        p_b = pred(fit_b(est))
        _same(p_b, pred(fit_b(clone(est))))
        assert any(not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(p_a, p_b, strict=True)), \
            f"{name}: data sets A and B should give different predictions"


def test_set_params_changes_what_is_learned(tracks) -> None:  # type: ignore[no-untyped-def]
    from ctxlog.analysis.constraints import SubtaskConstraints

    c = SubtaskConstraints()
    assert c.set_params(parameters=("z",), arms=("left",)) is c
    c.fit(tracks[:3], [t.labels for t in tracks[:3]])
    assert c.keys == ["left.z"] and c.bounds(0.0).shape == (len(c.subtasks_), 1, 2)
    assert repr(c) == "SubtaskConstraints(arms=('left',), parameters=('z',))"


def test_an_unfitted_learner_at_the_cli_is_a_one_line_error_with_exit_3() -> None:
    import typer
    from typer.testing import CliRunner

    from ctxlog.analysis.constraints import SubtaskConstraints
    from ctxlog.cli.output import handle_errors
    from ctxlog.errors import EXIT_INPUT

    app = typer.Typer()

    @app.command()
    @handle_errors
    def bounds() -> None:
        SubtaskConstraints().bounds(1.0)

    res = CliRunner().invoke(app, [])
    assert res.exit_code == EXIT_INPUT, res.output
    assert "error: SubtaskConstraints is not fitted: call fit() first" in res.output
    assert "internal error" not in res.output and "Traceback" not in res.output

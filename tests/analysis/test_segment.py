"""Segmenters: interface contract, JSON round trip, and leave-one-subject-out accuracy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctxlog.analysis.features import load_track, runs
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
        np.testing.assert_array_equal(seg2.predict(test), seg.predict(test))
        if seg.causal_supported:
            np.testing.assert_array_equal(seg2.predict_causal(test), seg.predict_causal(test))
    with pytest.raises(ModelError):
        make_segmenter("nope")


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
    names = [seg.names_[int(v)] for v in runs(seg.predict(tr[0]))[2] if v >= 0]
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

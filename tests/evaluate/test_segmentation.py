"""Segmentation metrics on small hand-built label arrays with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from ctxlog.evaluate.segmentation import (
    _levenshtein,
    coverage_jaccard,
    edit_score,
    f1_at_k,
    iou_jaccard,
    jitter,
    score_all,
    segments,
    transition_jaccard,
    transitions,
)

GT = np.array([0] * 10 + [1] * 10 + [2] * 10)


def test_segments_and_transitions():
    s, e, lab = segments(np.array([5, 5, 1, 1, 1, 5]))
    assert s.tolist() == [0, 2, 5] and e.tolist() == [2, 5, 6] and lab.tolist() == [5, 1, 5]
    assert transitions(GT).tolist() == [10, 20]
    # transitions into or out of unlabelled (-1) frames do not count
    assert transitions(np.array([-1, -1, 0, 0, 1, -1])).tolist() == [4]


def test_perfect_prediction_scores_one():
    sc = score_all(GT, GT, tol=0)
    assert sc.coverage == 1.0 and sc.iou == 1.0 and sc.transition_jaccard == 1.0
    assert sc.edit == 100.0 and sc.f1_10 == sc.f1_25 == sc.f1_50 == 1.0
    assert sc.jitter_frames == [0.0, 0.0]


def test_coverage_vs_iou_on_a_late_boundary():
    pred = np.array([0] * 15 + [1] * 5 + [2] * 10)  # first boundary 5 frames late
    # coverage: seg0 10/10, seg1 5/10, seg2 10/10 -> mean 5/6
    assert coverage_jaccard(pred, GT) == pytest.approx((1 + 0.5 + 1) / 3)
    # IoU: class0 10/15, class1 5/10, class2 10/10
    assert iou_jaccard(pred, GT) == pytest.approx((10 / 15 + 0.5 + 1) / 3)
    j = jitter(pred, GT)
    assert j.offset.tolist() == [5.0, 0.0]
    assert j.from_label.tolist() == [0, 1] and j.to_label.tolist() == [1, 2]
    stats = j.by_transition()
    assert stats[(0, 1)]["mean"] == 5.0 and stats[(1, 2)]["n"] == 1


def test_jitter_is_signed_and_unmatched_is_nan():
    early = np.array([0] * 7 + [1] * 13 + [2] * 10)
    assert jitter(early, GT).offset.tolist() == [-3.0, 0.0]
    missing = np.array([0] * 20 + [2] * 10)  # never enters label 1
    off = jitter(missing, GT).offset
    assert np.isnan(off[0]) and off[1] == 0.0
    assert np.isnan(jitter(early, GT, max_offset=2).offset[0])


def test_transition_jaccard_tolerance():
    pred = np.array([0] * 12 + [1] * 8 + [2] * 3 + [0] * 2 + [2] * 5)  # 10->12, 20 ok, 2 spurious
    p = transitions(pred)
    assert p.tolist() == [12, 20, 23, 25]
    assert transition_jaccard(pred, GT, tol=2) == pytest.approx(2 / (4 + 2 - 2))
    assert transition_jaccard(pred, GT, tol=1) == pytest.approx(1 / (4 + 2 - 1))
    # unlabelled ground-truth frames are not compared
    gt = GT.copy()
    gt[22:] = -1
    assert transition_jaccard(pred, gt, tol=2) == pytest.approx(1.0)


def test_levenshtein_and_edit_score():
    assert _levenshtein(np.array([1, 2, 3]), np.array([1, 2, 3])) == 0
    assert _levenshtein(np.array([1, 2, 3]), np.array([1, 3])) == 1
    assert _levenshtein(np.array([0, 1, 2, 3]), np.array([1, 0, 3])) == 2  # "kitten"-style cases
    assert _levenshtein(np.array([3, 1, 4, 1, 5]), np.array([1, 4, 5, 9])) == 3
    assert _levenshtein(np.array([], np.int64), np.array([1, 2])) == 2
    pred = np.array([0] * 10 + [1] * 5 + [0] * 2 + [1] * 3 + [2] * 10)  # segments 0 1 0 1 2
    assert edit_score(pred, GT) == pytest.approx(100 * (1 - 2 / 5))


def test_f1_at_k():
    # segments: pred [0:0-10) [1:10-14) [2:14-30); gt [0:0-10) [1:10-20) [2:20-30)
    pred = np.array([0] * 10 + [1] * 4 + [2] * 16)
    # IoUs: 1.0, 0.4, 10/16=0.625
    assert f1_at_k(pred, GT, 0.10) == 1.0
    assert f1_at_k(pred, GT, 0.50) == pytest.approx(2 * (2 / 3) * (2 / 3) / (4 / 3))
    assert f1_at_k(pred, GT, 0.70) == pytest.approx(2 * (1 / 3) * (1 / 3) / (2 / 3))
    # an over-segmented prediction: two pred segments on one gt segment, the second is a FP
    over = np.array([0] * 5 + [0] * 0 + [1] * 0 + [0] * 5 + [1] * 6 + [3] * 1 + [1] * 3 + [2] * 10)
    # pred segs: 0[0,10) 1[10,16) 3[16,17) 1[17,20) 2[20,30) -> TP 0,1(IoU .6),2 ; FP 3, 1b
    assert f1_at_k(over, GT, 0.5) == pytest.approx(2 * (3 / 5) * 1.0 / (3 / 5 + 1.0))


def test_ignore_frames_and_length_mismatch():
    gt = np.array([-1, -1, 0, 0, 1, 1])
    pred = np.array([7, 7, 0, 0, 1, 1])
    assert coverage_jaccard(pred, gt) == 1.0 and iou_jaccard(pred, gt) == 1.0
    assert edit_score(pred, gt) == 100.0 and f1_at_k(pred, gt, 0.5) == 1.0
    with pytest.raises(ValueError, match="frames"):
        coverage_jaccard(pred[:3], gt)

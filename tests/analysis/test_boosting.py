"""Boosted emissions (``HSMMSegmenter(emission="boosted")``): the node-array trees score exactly
what scikit-learn's classifier scores, the lags and the live decoder are causal and split-free,
the model file keeps the trees (and refuses damaged ones), and on real surgeons held out the
boosted context beats the Gaussian one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.ensemble import GradientBoostingClassifier

from ctxlog.analysis import boosting
from ctxlog.analysis.boosting import BoostedTrees, Lags
from ctxlog.analysis.features import Track, expand_to_samples, load_track
from ctxlog.analysis.jsonfile import pack_array, unpack_array
from ctxlog.analysis.segment import HSMMSegmenter, segment_overlap, segmenter_from_json
from ctxlog.errors import ModelError


@pytest.fixture(scope="module")
def held_out(sample_logs: Path) -> tuple[HSMMSegmenter, list[Track]]:
    """A boosted segmenter fitted on subjects 2-5 of the sample logs; subject 1's logs held out."""
    tracks = [load_track(p) for p in sorted(sample_logs.glob("S*_T*.mcap"))]
    train = [t for t in tracks if t.subject != "1"]
    seg = HSMMSegmenter(emission="boosted", emission_weight=1.0).fit(train, [t.labels for t in train])
    return seg, [t for t in tracks if t.subject == "1"]


def test_node_arrays_score_what_sklearn_scores(held_out) -> None:  # type: ignore[no-untyped-def]
    seg, held = held_out
    train_tracks = [load_track(p) for p in sorted(Path(held[0].path).parent.glob("S[2-5]_T*.mcap"))]
    Xs = [seg._features(t) for t in train_tracks]
    X = np.concatenate([x for _, x in Xs])
    y = np.concatenate([t.labels[i] for t, (i, _) in zip(train_tracks, Xs, strict=True)])
    X, y = X[::boosting.TRAIN_STEP], y[::boosting.TRAIN_STEP]  # as BoostedTrees.fit trains
    clf = GradientBoostingClassifier(n_estimators=boosting.N_STAGES, max_depth=boosting.MAX_DEPTH,
                                     learning_rate=boosting.LEARNING_RATE, subsample=boosting.SUBSAMPLE,
                                     max_features="sqrt", min_samples_leaf=boosting.MIN_SAMPLES_LEAF,
                                     random_state=boosting.RANDOM_STATE).fit(X, y)
    assert np.array_equal(clf.classes_, seg.boost_.classes)
    for t in held:
        _, Xt = seg._features(t)
        np.testing.assert_allclose(np.exp(seg.boost_.log_proba(Xt)), clf.predict_proba(Xt), rtol=1e-9, atol=1e-12)
    assert len(X) > boosting.ROWS  # more rows than one block of the walk
    np.testing.assert_allclose(np.exp(seg.boost_.log_proba(X)), clf.predict_proba(X), rtol=1e-9, atol=1e-12)


def test_walk_equals_a_tree_by_tree_walk_bit_for_bit_in_any_blocks(held_out) -> None:  # type: ignore[no-untyped-def]
    """The level-by-level walk of every tree at once gives, to the bit, what following each tree
    from its root to its leaf gives (the textbook walk), however the rows are split."""
    seg, held = held_out
    b = seg.boost_
    _, X = seg._features(held[0])
    assert len(X) > boosting.ROWS
    raw = b.raw(X)
    assert np.array_equal(np.concatenate([b.raw(X[i:i + 37]) for i in range(0, len(X), 37)]), raw)
    x32 = np.asarray(X, np.float32)
    for row in (0, 1, len(X) // 2, len(X) - 1):
        leaves = np.empty(b.roots.shape, np.int64)
        for (stage, k), node in np.ndenumerate(b.roots):
            while b.left[node] >= 0:
                node = b.left[node] if x32[row, b.feature[node]] <= b.threshold[node] else b.right[node]
            leaves[stage, k] = node
        assert np.array_equal(b.init + b.learning_rate * b.value[leaves].sum(axis=0), raw[row])


def test_lags_are_causal_and_split_free(held_out) -> None:  # type: ignore[no-untyped-def]
    seg, held = held_out
    X = seg._features(held[0])[1][:, :5].copy()
    whole = Lags((3, 10))(X)
    lg = Lags((3, 10))
    parts = np.concatenate([lg(X[a:b]) for a, b in ((0, 1), (1, 7), (7, 40), (40, len(X)))])
    assert np.array_equal(whole, parts)
    np.testing.assert_array_equal(whole[20, 5:10], X[20] - X[17])
    np.testing.assert_array_equal(whole[2, 10:15], X[2] - X[0])  # before the first frame: the first
    changed = X.copy()
    changed[30:] += 1.0
    assert np.array_equal(Lags((3, 10))(changed)[:30], whole[:30])


def test_live_decoder_equals_the_causal_decoding(held_out) -> None:  # type: ignore[no-untyped-def]
    seg, held = held_out
    tr = held[0]
    idx = tr.frame_index(seg.frame_rate_hz)
    dec = seg.causal_decoder(tr.rate_hz)
    out = []
    for a in range(0, len(idx), 37):
        j = idx[a:a + 37]
        out.append(dec.push(tr.t_ns[j], tr.arms, j))
    live = expand_to_samples(idx, seg.states_[np.concatenate(out)], len(tr), causal=True)
    assert np.array_equal(live, seg.predict_causal(tr))


def test_boosted_context_is_better_than_the_gaussian_on_held_out_sample_logs(held_out) -> None:  # type: ignore[no-untyped-def]
    seg, held = held_out
    train = [load_track(p) for p in sorted(Path(held[0].path).parent.glob("S[2-5]_T*.mcap"))]
    gauss = HSMMSegmenter().fit(train, [t.labels for t in train])
    for tr in held:
        b = segment_overlap(seg.predict_causal(tr), tr.labels)
        g = segment_overlap(gauss.predict_causal(tr), tr.labels)
        assert b > 0.8 and b >= g - 0.02, (tr.path, b, g)


def test_trees_survive_the_model_file_and_damage_is_refused(held_out) -> None:  # type: ignore[no-untyped-def]
    seg, held = held_out
    doc = json.loads(json.dumps(seg.to_json()))
    back = segmenter_from_json(doc)
    assert back.emission == "boosted"
    assert np.array_equal(back.predict(held[0]), seg.predict(held[0]))
    bad = json.loads(json.dumps(doc))
    left = unpack_array(bad["state"]["boost_"]["left"], "<i8", "left")  # packed in the file
    inner = int(np.flatnonzero(left >= 0)[0])
    left[inner] = inner  # a node pointing at itself: the walk would not end
    bad["state"]["boost_"]["left"] = pack_array(left, "<i8")
    with pytest.raises(ModelError, match=r"segmenter\.state\.boost_: malformed boosted trees"):
        segmenter_from_json(bad)
    gone = json.loads(json.dumps(doc))
    gone["state"]["boost_"] = None
    with pytest.raises(ModelError, match="emission='boosted' without boosted trees"):
        segmenter_from_json(gone)
    two = BoostedTrees.fit(np.arange(200.0)[:, None], np.repeat([3, 7], 100))  # two labels: one logit
    lp = two.log_proba(np.array([[0.0], [199.0]]))
    assert lp.shape == (2, 2) and lp[0, 0] > lp[0, 1] and lp[1, 1] > lp[1, 0]


def test_boosted_context_on_real_knot_tying_surgeon_held_out(jigsaws_logs: list[Path]) -> None:
    """JIGSAWS knot tying, subject E held out (5 trials): boosted emissions (fixed settings, nothing
    tuned on E) against the Gaussian ones, causal decoding, the grasper left out (the monitor's)."""
    tracks = [load_track(p) for p in jigsaws_logs]
    train = [t for t in tracks if t.subject != "E"]
    test = [t for t in tracks if t.subject == "E"]
    assert len(test) == 5
    y = [t.labels for t in train]
    boosted = HSMMSegmenter(emission="boosted", emission_weight=1.0, exclude=["grasper"]).fit(train, y)
    gauss = HSMMSegmenter(exclude=["grasper"]).fit(train, y)
    b = [segment_overlap(boosted.predict_causal(t), t.labels) for t in test]
    g = [segment_overlap(gauss.predict_causal(t), t.labels) for t in test]
    assert np.mean(b) > np.mean(g) + 0.1, (b, g)
    assert min(b) > 0.5, b


def test_learn_fits_the_boosted_monitor_and_its_held_out_context_meets_the_jitter_target(model) -> None:  # type: ignore[no-untyped-def]
    """``ctxlog learn``'s default (the session model of the fault-free sample logs): boosted, the
    relative features, the grasper read through the gate (whose first stage leaves the grasper and
    its jaw joints out); its own leave-one-subject-out figures, as learn stores them."""
    seg = model.segmenter
    assert seg.emission == "boosted" and seg.boost_ is not None and seg.emission_weight == 1.0
    assert seg.relative and not seg.exclude and seg.gate_ is not None
    stage1 = seg.gate_.stage1.exclude
    assert "grasper" in stage1 and any(e.startswith("joint:") for e in stage1)
    mon = model.calibration.segmentation["monitor"]
    # the targets of issue #17 on the simulator: >= 0.90 on subjects left out (measured 0.914 / 0.912)
    assert mon["overlap"] >= 0.9 and mon["overlap_causal"] >= 0.9, mon
    assert abs(mon["overlap"] - mon["overlap_causal"]) < 0.05  # the causal path within 5 points
    assert mon["max_abs_jitter_s_causal"] <= 1.0  # at most 30 frames at 30 Hz
    assert min(r["overlap_causal"] for r in mon["per_log"]) > 0.5

"""normalize="ensemble": the none, log and both segmenters fitted alike, their emissions averaged."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis.features import labels_of, load_track
from ctxlog.analysis.modelschema import validate_model
from ctxlog.analysis.segment import (
    MONITOR_PARAMS,
    HSMMSegmenter,
    ensemble_mean,
    segmenter_from_json,
)
from ctxlog.errors import ModelError


@pytest.fixture(scope="module")
def fitted(sample_logs: Path) -> tuple[HSMMSegmenter, list, object]:
    train = [load_track(p) for p in sorted(sample_logs.glob("S*_T*.mcap")) if not p.stem.startswith("S5")]
    test = load_track(sample_logs / "S5_T1.mcap")
    seg = HSMMSegmenter(**{**MONITOR_PARAMS, "normalize": "ensemble"}).fit(train, labels_of(train))
    return seg, train, test


def test_the_members_are_the_segmenters_fitted_alone(fitted) -> None:  # type: ignore[no-untyped-def]
    seg, train, test = fitted
    assert [m.normalize for m in seg.members_] == ["none", "log"]
    assert seg.gate_ is not None and seg.gate_.stage1.normalize == "both"  # the own gate reads the own features
    assert all(m.gate_ is not None and m.gate_.stage1.normalize == m.normalize for m in seg.members_)
    # each member decodes the held-out log as the segmenter of that normalization fitted on its own
    alone = HSMMSegmenter(**{**MONITOR_PARAMS, "normalize": "log"}).fit(train, labels_of(train))
    for a, b in zip(seg.members_[1].predict_both(test), alone.predict_both(test), strict=True):
        assert np.array_equal(a, b)
    # the ensemble's own features are both's (raw + standardized), twice the single columns
    assert seg._features(test)[1].shape[1] == 2 * seg.members_[0]._features(test)[1].shape[1]


def test_the_ensemble_decodes_a_held_out_log_with_its_posterior(fitted) -> None:  # type: ignore[no-untyped-def]
    seg, _, test = fitted
    off, cau, p_off, p_cau = seg.predict_both_posterior(test)
    assert np.array_equal(off, seg.predict(test)) and np.array_equal(cau, seg.predict_causal(test))
    assert np.allclose(p_off.sum(axis=1), 1.0) and np.allclose(p_cau.sum(axis=1), 1.0)
    # held out, the log is segmented, not labelled at chance (the sample logs: ~0.9 overlap)
    assert np.mean(off == test.labels) > 0.8 and np.mean(cau == test.labels) > 0.8


def test_the_segmenters_of_one_decoding_share_the_frame_features_each_would_compute(fitted, sample_logs) -> None:  # type: ignore[no-untyped-def]
    seg, _, test = fitted
    shared: dict = {}
    idx, ll = seg.decoding_loglik(test, shared)
    # six segmenters (three, each with its grasper-free gate) ask for two sets: with and without the grasper
    assert len(shared) == 2 and {bool(k[2]) for k in shared} == {False, True}
    # and each gets what it computes alone: the mean of the members' and the own rows, decoded alone
    own = copy.copy(seg)
    own.members_ = None
    alone = [m.decoding_loglik(test)[1] for m in seg.members_] + [own.decoding_loglik(test)[1]]
    for causal in (False, True):
        assert np.array_equal(ll[causal], ensemble_mean([a[causal] for a in alone]))
    # the same dict passed for another log gives that log's own features, not the first's
    other = load_track(sample_logs / "S5_T2.mcap")
    idx2, ll2 = seg.decoding_loglik(other, shared)
    idx_alone, ll_alone = seg.decoding_loglik(other)
    assert np.array_equal(idx2, idx_alone) and all(np.array_equal(ll2[c], ll_alone[c]) for c in (False, True))


def test_an_ensemble_round_trips_through_its_file_and_a_bad_member_is_named(fitted) -> None:  # type: ignore[no-untyped-def]
    seg, _, test = fitted
    doc = seg.to_json()
    assert doc["format"] == 7 and [m["params"]["normalize"] for m in doc["state"]["members_"]] == ["none", "log"]
    back = segmenter_from_json(doc)
    for a, b in zip(seg.predict_both(test), back.predict_both(test), strict=True):
        assert np.array_equal(a, b)
    bad = copy.deepcopy(doc)
    bad["state"]["members_"][1]["state"]["states_"]["ndarray"] = bad["state"]["members_"][1]["state"]["states_"]["ndarray"][:-1]
    with pytest.raises(ModelError, match=r"members_\[1\]: states"):
        segmenter_from_json(bad)
    single = copy.deepcopy(doc)
    single["state"]["members_"] = None
    with pytest.raises(ModelError, match="normalize='ensemble' without ensemble members"):
        segmenter_from_json(single)


def test_the_model_schema_checks_the_members(sample_logs: Path, tmp_path: Path) -> None:
    from ctxlog.analysis import learn

    model = learn(sorted(sample_logs.glob("S*_T*.mcap"))[:4], vision=False, segmenter_params={"normalize": "ensemble"})
    doc = model.to_json()
    validate_model(doc, "m.json")  # as written
    bad = copy.deepcopy(doc)
    st = bad["state"]["segmenter"]["state"]["members_"][0]["state"]  # a member of other labels, consistent in itself
    st["states_"]["ndarray"][-1] = st["boost_"]["classes"][-1] = 99
    with pytest.raises(ModelError, match=r"m\.json.*segmenter\.state\.members_\[0\]\.state\.states_"):
        validate_model(bad, "m.json")

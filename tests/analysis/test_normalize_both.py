"""normalize="both": the raw features and the per-log standardized ones side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis.features import frame_features, labels_of, load_track
from ctxlog.analysis.segment import MONITOR_PARAMS, HSMMSegmenter, segmenter_from_json
from ctxlog.errors import ModelError


def test_both_is_the_raw_then_the_standardized_rows(sample_logs: Path) -> None:
    tr = load_track(sample_logs / "S2_T1.mcap")
    seg = {v: HSMMSegmenter(**{**MONITOR_PARAMS, "normalize": v}) for v in ("none", "log", "both")}
    _, raw = seg["none"]._features(tr)
    _, std = seg["log"]._features(tr)
    idx, both = seg["both"]._features(tr)
    assert both.shape == (len(idx), raw.shape[1] + std.shape[1])
    assert np.array_equal(both[:, :raw.shape[1]], raw)
    assert np.array_equal(both[:, raw.shape[1]:], std)
    # the live monitor pushes frames in blocks: the running state gives the one-push rows
    _, X = frame_features(tr, 30.0, (), True)
    pipe = seg["both"].pipeline()
    blocks = np.concatenate([pipe(X[a:b]) for a, b in ((0, 1), (1, 40), (40, 41), (41, len(X)))])
    assert np.array_equal(blocks, both)


def test_a_both_model_round_trips_and_decodes_alike(sample_logs: Path) -> None:
    train = [load_track(p) for p in sorted(sample_logs.glob("S*_T*.mcap")) if not p.stem.startswith("S5")]
    test = load_track(sample_logs / "S5_T1.mcap")
    seg = HSMMSegmenter(**{**MONITOR_PARAMS, "normalize": "both"}).fit(train, labels_of(train))
    assert seg.gate_ is not None and seg.gate_.stage1.normalize == "both"  # the gate's context too
    back = segmenter_from_json(seg.to_json())
    off, cau = seg.predict_both(test)
    off2, cau2 = back.predict_both(test)
    assert np.array_equal(off, off2) and np.array_equal(cau, cau2)
    # the held-out trial is segmented, not labelled at chance (sample logs: ~0.9 overlap held out)
    assert np.mean(off == test.labels) > 0.7


def test_an_unknown_normalization_names_the_choices(sample_logs: Path) -> None:
    tr = load_track(sample_logs / "S1_T1.mcap")
    with pytest.raises(ModelError, match="none, log, both"):
        HSMMSegmenter(normalize="zscore")._features(tr)

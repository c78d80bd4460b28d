"""Segment confidence and the context-reliability verdict, on the sample logs and on real
JIGSAWS Needle Passing trials (subjects held out of the fit)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader

from ctxlog.analysis.confidence import (
    LOW_CONFIDENCE,
    MAX_LOW_FRACTION,
    context_reliability,
    decode_with_confidence,
)
from ctxlog.analysis.features import grasper_joints, load_track
from ctxlog.analysis.segment import MONITOR_PARAMS, HSMMSegmenter, PaperSegmenter, segment_overlap
from ctxlog.log import Labels, LogReader, LogWriter
from ctxlog.log.schemas import LABEL_SCHEMA, file_descriptor_set_bytes


def _monitor_segmenter(train, **kw):  # type: ignore[no-untyped-def]
    """The grasper-free Gaussian segmenter (no grasper, no jaw joints) the confidence thresholds
    were first chosen on (``ctxlog learn`` now fits the gated boosted one, ``MONITOR_PARAMS``)."""
    excl = ["grasper"] + [f"joint:{j}" for j in grasper_joints(train)]
    return HSMMSegmenter(exclude=excl, **kw).fit(train, [t.labels for t in train])


@pytest.fixture(scope="module")
def held_out_sample(tracks):  # type: ignore[no-untyped-def]
    """Subject 1's first log and a segmenter fitted on subjects 2-5."""
    train = [t for t in tracks if t.subject != "1"]
    test = next(t for t in tracks if Path(t.path).stem == "S1_T1")
    return _monitor_segmenter(train), test


def test_confidence_is_the_posterior_of_the_decoded_label(held_out_sample) -> None:  # type: ignore[no-untyped-def]
    seg, t = held_out_sample
    ids, conf = decode_with_confidence(seg, t)
    off, cau = seg.predict_both(t)
    assert np.array_equal(ids["offline"], off) and np.array_equal(ids["causal"], cau)
    assert conf is not None
    for p, causal in (("offline", False), ("causal", True)):
        post = seg.posterior(t, causal=causal)
        pc = conf[p]
        assert pc.per_sample.shape == (len(t),)
        assert ((pc.per_sample >= 0) & (pc.per_sample <= 1 + 1e-12)).all()
        # the causal label is the argmax of the filtered marginal: its confidence is the row maximum
        if causal:
            assert np.allclose(pc.per_sample, post.max(axis=1))
        col = list(seg.states_).index(int(ids[p][len(t) // 2]))
        assert pc.per_sample[len(t) // 2] == pytest.approx(post[len(t) // 2, col])
        st, en, v, c = pc.segments()
        assert np.array_equal(v, ids[p][st]) and (en > st).all()
        assert c[0] == pytest.approx(pc.per_sample[st[0]:en[0]].mean())


def test_a_sample_log_is_reliable(held_out_sample) -> None:  # type: ignore[no-untyped-def]
    seg, t = held_out_sample
    _, conf = decode_with_confidence(seg, t)
    rel = context_reliability(t.t_ns, conf)
    assert rel.reliable, rel.message()
    assert rel.low_fraction["offline"] <= MAX_LOW_FRACTION
    assert rel.mean_confidence["offline"] > LOW_CONFIDENCE
    assert rel.to_dict()["message"].startswith("context reliable")


def test_the_verdict_follows_the_limit(held_out_sample) -> None:  # type: ignore[no-untyped-def]
    """Stricter limits turn the same log unreliable, and the low spans are what they count."""
    seg, t = held_out_sample
    _, conf = decode_with_confidence(seg, t)
    strict = context_reliability(t.t_ns, conf, threshold=0.999, max_low_fraction=0.0)
    assert not strict.reliable and strict.low_fraction["offline"] > 0
    covered = sum(b - a for a, b in strict.low_spans["offline"]) / ((t.t_ns[-1] - t.t_ns[0]) + np.median(np.diff(t.t_ns)))
    assert covered == pytest.approx(strict.low_fraction["offline"], rel=1e-6)
    assert "unreliable" in strict.message() and "bounds mean little" in strict.message()


def test_confidence_round_trips_through_the_label_channel(held_out_sample, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    seg, t = held_out_sample
    _, conf = decode_with_confidence(seg, t)
    names = seg.names()
    lb = conf["offline"].labels(t.t_ns, names, end_ns=int(t.t_ns[-1]) + 1)
    out = tmp_path / "conf.mcap"
    with LogWriter(out) as w:
        w.write_labels("/labels/subtask", Labels.from_samples(t.t_ns, t.labels, names), kind="subtask")
        w.write_labels("/ctxlog/subtask", lb, kind="subtask")
    with LogReader(out) as r:
        back = r.labels("/ctxlog/subtask")
        truth = r.labels("/labels/subtask")
    assert truth.confidence is None
    assert np.array_equal(back.ids, lb.ids)
    assert np.allclose(back.confidence[:-1], conf["offline"].segments()[3]) and np.isnan(back.confidence[-1])
    # the confidence channel declares the field; the ground-truth channel keeps the original schema bytes
    with open(out, "rb") as f:
        s = make_reader(f).get_summary()
    by_topic = {c.topic: s.schemas[c.schema_id] for c in s.channels.values()}
    assert by_topic["/labels/subtask"].data == file_descriptor_set_bytes()
    fds = descriptor_pb2.FileDescriptorSet.FromString(by_topic["/ctxlog/subtask"].data)
    label = next(m for m in fds.file[0].message_type if m.name == "Label")
    assert {f.name: f.number for f in label.field}["confidence"] == 4
    assert by_topic["/ctxlog/subtask"].name == LABEL_SCHEMA


def test_logs_without_confidence_keep_their_schema_bytes(sample_logs: Path) -> None:
    """The shipped sample logs (written before the field existed) carry exactly today's default
    schema data, so they still regenerate bit for bit."""
    with open(sample_logs / "S1_T1.mcap", "rb") as f:
        s = make_reader(f).get_summary()
    label = [sc for sc in s.schemas.values() if sc.name == LABEL_SCHEMA]
    assert label and all(sc.data == file_descriptor_set_bytes() for sc in label)


def test_labels_refuse_a_confidence_per_label_mismatch() -> None:
    with pytest.raises(ValueError, match="2 confidence values for 3 labels"):
        Labels([0, 10, 20], [1, 2, -1], {1: "a", 2: "b"}, [0.5, 0.9])


def test_the_paper_baseline_has_no_confidence(tracks) -> None:  # type: ignore[no-untyped-def]
    train = [t for t in tracks if t.subject != "1"]
    seg = PaperSegmenter(max_iter=20).fit(train, [t.labels for t in train])
    t = next(t for t in tracks if t.subject == "1")
    ids, conf = decode_with_confidence(seg, t)
    assert conf is None and np.array_equal(ids["offline"], ids["causal"])


@pytest.fixture(scope="module")
def needle_passing(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> list:  # type: ignore[type-arg]
    """The 14 real Needle Passing trials (subjects B, C, D, E) as tracks."""
    import converters

    out = tmp_path_factory.mktemp("needle_passing")
    converters.convert(shared_data / "JIGSAWS_errors" / "Needle_Passing", out)
    return [load_track(p) for p in sorted(out.glob("*.mcap"))]


def test_a_badly_segmented_needle_passing_trial_is_unreliable(needle_passing) -> None:  # type: ignore[no-untyped-def]
    """Needle_Passing_B002 held out with the monitor's segmenter (``MONITOR_PARAMS``) fitted on
    subjects C, D and E (D004 left out: its transcription is C004's, docs/results.md): the novice's
    trial is among the task's worst decoded, and the verdict says the context cannot be relied on;
    E005, decoded well by a segmenter that never saw subject E, is reliable."""
    def fit(held_out: str) -> HSMMSegmenter:
        train = [t for t in needle_passing if t.subject != held_out and Path(t.path).stem != "Needle_Passing_D004"]
        return HSMMSegmenter(**MONITOR_PARAMS).fit(train, [t.labels for t in train])

    t = next(t for t in needle_passing if Path(t.path).stem == "Needle_Passing_B002")
    ids, conf = decode_with_confidence(fit("B"), t)
    assert segment_overlap(ids["offline"], t.labels) < 0.7
    rel = context_reliability(t.t_ns, conf)
    assert not rel.reliable, rel.message()
    assert rel.low_fraction["offline"] > MAX_LOW_FRACTION
    assert rel.longest_low_s["offline"] > 5.0  # a long stretch, not scattered frames
    good = next(t for t in needle_passing if Path(t.path).stem == "Needle_Passing_E005")
    ids, conf = decode_with_confidence(fit("E"), good)
    assert segment_overlap(ids["offline"], good.labels) > 0.8
    assert context_reliability(good.t_ns, conf).reliable

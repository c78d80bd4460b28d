"""annotate writes the segmenter's confidence (label field, metadata, --json), warns on an
unreliable context, and review shows the confidence as a series."""

from __future__ import annotations

import collections
import json
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from ctxlog.analysis import annotate_log, learn
from ctxlog.analysis.confidence import decode_with_confidence
from ctxlog.analysis.features import load_track
from ctxlog.cli.app import app
from ctxlog.log import Analysis, LogReader, Meta
from ctxlog.log.cut import CutWindow, cut_log
from viewers.review import export_review


@pytest.fixture(scope="module")
def annotated(model, sample_logs: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    out = tmp_path_factory.mktemp("conf") / "S2_T1_ann.mcap"
    return annotate_log(sample_logs / "S2_T1.mcap", out, model, vision=False), out


def test_the_context_channels_carry_each_segments_confidence(annotated, model, sample_logs: Path) -> None:  # type: ignore[no-untyped-def]
    s, out = annotated
    _, conf = decode_with_confidence(model.segmenter, load_track(sample_logs / "S2_T1.mcap"))
    with LogReader(out) as r:
        for p in ("offline", "causal"):
            lb = r.labels(Analysis.subtask(p))
            assert lb.confidence is not None and np.isnan(lb.confidence[-1])
            c = lb.confidence[:-1]
            assert ((c >= 0) & (c <= 1)).all()
            _, _, ids, want = conf[p].segments()
            assert np.array_equal(lb.ids[:-1], ids) and np.allclose(c, want)
        meta = json.loads(r.metadata()[Meta.ANNOTATION]["context_reliability"])
        assert r.labels("/labels/subtask").confidence is None  # ground truth has none
    assert meta == json.loads(json.dumps(s.extra["context_reliability"]))
    assert meta["reliable"] and meta["decided_by"] == "offline"
    assert s.to_dict()["context_reliability"]["reliable"]


def test_cut_keeps_the_confidence_of_the_segment_it_starts_in(annotated, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, out = annotated
    with LogReader(out) as r:
        full = r.labels(Analysis.SUBTASK)
    mid = int(full.t_ns[2] + (full.t_ns[3] - full.t_ns[2]) // 2)  # inside the third segment
    cut_log(out, tmp_path / "cut.mcap", CutWindow(mid, int(full.t_ns[-1]), "test"))
    with LogReader(tmp_path / "cut.mcap") as r:
        part = r.labels(Analysis.SUBTASK)
    assert part.t_ns[0] == mid and part.ids[0] == full.ids[2]
    assert part.confidence is not None and part.confidence[0] == full.confidence[2]


def test_oracle_context_has_no_confidence(model, sample_logs: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    s = annotate_log(sample_logs / "S2_T1.mcap", tmp_path / "o.mcap", model, vision=False, oracle_context=True)
    assert s.extra["context_reliability"] is None
    with LogReader(tmp_path / "o.mcap") as r:
        assert r.labels(Analysis.SUBTASK).confidence is None
        assert json.loads(r.metadata()[Meta.ANNOTATION]["context_reliability"]) is None


def test_review_shows_the_confidence(annotated, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, out = annotated
    rrd = tmp_path / "r.rrd"
    export_review(out, rrd, video=False)
    chunks: dict[str, list] = collections.defaultdict(list)
    for c in RrdReader(str(rrd)).stream():
        if "time" in c.timeline_names:
            chunks[c.entity_path].append(c)
    with LogReader(out) as r:
        lb = r.labels(Analysis.SUBTASK)
    vals: list = []
    for c in chunks["/monitor/confidence/offline"]:
        vals += c.to_record_batch().column("Scalars:scalars").to_pylist()
    got = np.array([v[0] for v in vals])
    assert np.allclose(got, np.repeat(lb.confidence[:-1], 2))  # a step per segment
    assert "/monitor/confidence/causal" in chunks


@pytest.fixture(scope="module")
def needle_passing_d004(shared_data: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Needle_Passing_D004 and a model learned on six trials of subjects B, C and E, with the
    Gaussian emissions (the boosted ones are sure of D004's wrong context: docs/analysis.md)."""
    import converters

    out = tmp_path_factory.mktemp("np")
    converters.convert(shared_data / "JIGSAWS_errors" / "Needle_Passing", out)
    train = [out / f"Needle_Passing_{x}.mcap" for x in ("B001", "B003", "C004", "C005", "E001", "E004")]
    m = learn(train, vision=False, margins=(3.0,), segmenter_params={"normalize": "log", "emission": "gaussian"})
    path = out / "model.json"
    m.save(path)
    return out / "Needle_Passing_D004.mcap", path


def test_annotate_warns_when_the_context_is_unreliable(needle_passing_d004, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    log, model_path = needle_passing_d004
    before = log.read_bytes()
    out = tmp_path / "D004_ann.mcap"
    res = CliRunner().invoke(app, ["annotate", str(log), "-m", str(model_path), "-o", str(out), "--no-vision",
                                   "--json"])
    assert res.exit_code == 0, res.output
    assert "context unreliable" in res.stderr and "Needle_Passing_D004" in res.stderr
    doc = json.loads(res.stdout)
    cr = doc["context_reliability"]
    assert not cr["reliable"] and cr["low_fraction"]["offline"] > cr["max_low_fraction"]
    with LogReader(out) as r:
        assert not json.loads(r.metadata()[Meta.ANNOTATION]["context_reliability"])["reliable"]
    assert log.read_bytes() == before  # the input is never modified
    # the text output warns too
    res = CliRunner().invoke(app, ["annotate", str(log), "-m", str(model_path), "-o", str(out), "--no-vision",
                                   "--force"])
    assert res.exit_code == 0 and "context unreliable" in res.stderr


def test_the_monitors_segmenter_flags_the_knot_tying_trial_it_gets_worst(jigsaws_logs: list[Path]) -> None:
    """Leave subject G out of knot tying, fit the monitor's own segmenter (learn's default) on the
    other ten trials: the verdict calls G001, whose context is the worst decoded of the task
    (docs/analysis.md), unreliable and G002 reliable, and the unreliable one is decoded worse."""
    from ctxlog.analysis.confidence import context_reliability
    from ctxlog.analysis.segment import MONITOR_PARAMS, HSMMSegmenter, segment_overlap

    tracks = [load_track(p) for p in jigsaws_logs]
    train = [t for t in tracks if t.subject != "G"]
    seg = HSMMSegmenter(**MONITOR_PARAMS).fit(train, [t.labels for t in train])
    verdict, overlap = {}, {}
    for t in (t for t in tracks if Path(t.path).stem in ("Knot_Tying_G001", "Knot_Tying_G002")):
        ids, conf = decode_with_confidence(seg, t)
        assert conf is not None
        verdict[Path(t.path).stem] = context_reliability(t.t_ns, conf)
        overlap[Path(t.path).stem] = segment_overlap(ids["offline"], t.labels)
    bad, good = verdict["Knot_Tying_G001"], verdict["Knot_Tying_G002"]
    assert not bad.reliable and bad.low_fraction["offline"] > bad.max_low_fraction
    assert good.reliable
    assert overlap["Knot_Tying_G001"] < overlap["Knot_Tying_G002"]

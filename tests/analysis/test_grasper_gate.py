"""The grasper gate (``HSMMSegmenter(grasper_gate=True)``, what ``ctxlog learn`` fits): the
context reads the grasper, but a jaw forced open while the block is carried (a real fault,
injected by ``ctxlog.faults`` with the simulator's inverse kinematics) does not move it, while the
same segmenter reading the grasper everywhere follows the fault; the live decoder equals the
whole-log causal decoding; the gate survives the model file and a damaged gate is refused."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis import load_model
from ctxlog.analysis.features import Track, expand_to_samples, grasper_joints, load_track
from ctxlog.analysis.segment import HSMMSegmenter, make_segmenter, segment_overlap
from ctxlog.errors import ModelError
from ctxlog.faults.inject import faulty_kinematics
from ctxlog.faults.models import FaultSpec, Window

from .synthetic import random_blocks

FORMAT1 = Path(__file__).parent / "data" / "model_format1.json"


@pytest.fixture(scope="module")
def fitted(sample_logs: Path) -> tuple[dict[str, HSMMSegmenter], list[Track]]:
    """Segmenters fitted on subjects 2-5 of the sample logs; subject 1's logs held out."""
    tracks = [load_track(p) for p in sorted(sample_logs.glob("S*_T*.mcap"))]
    train = [t for t in tracks if t.subject != "1"]
    y = [t.labels for t in train]
    segs = {"gated": make_segmenter("hmm", grasper_gate=True).fit(train, y),
            "everywhere": make_segmenter("hmm").fit(train, y),
            "without": make_segmenter("hmm", exclude=["grasper", *(f"joint:{j}" for j in grasper_joints(train))]
                                      ).fit(train, y)}
    return segs, [t for t in tracks if t.subject == "1"]  # type: ignore[return-value]


@pytest.mark.parametrize("target", [0.8, 1.2])
def test_a_jaw_forced_open_while_carrying_does_not_move_the_gated_context(fitted, target: float) -> None:  # type: ignore[no-untyped-def]
    segs, held = fitted
    assert segs["gated"].gate_ is not None and segs["everywhere"].gate_ is None
    for tr in held:
        spec = FaultSpec("grasper", target, Window(subtask="Moving up", offset_frac=0.3, duration_s=1.0),
                         mode="ramp", ramp_s=0.3)
        kin, win = faulty_kinematics(tr.path, spec)
        faulty = dataclasses.replace(tr, arms={**tr.arms, "left": kin})
        # the fault and the features' memory of it (2 s of trailing speeds and 5 frames of differences)
        m = (tr.t_ns >= win.start_ns) & (tr.t_ns <= win.end_ns + 2_200_000_000)
        moved = {}
        for name in ("gated", "everywhere"):
            clean, bad = segs[name].predict_both(tr), segs[name].predict_both(faulty)
            moved[name] = [float(np.mean(a[m] != b[m])) for a, b in zip(clean, bad, strict=True)]
        # read everywhere, the opening is decoded as the drop on ~40-50 % of the window; gated it
        # moves a boundary by a few frames at most
        assert min(moved["everywhere"]) > 0.35, (tr.path, moved)
        assert max(moved["gated"]) < 0.15, (tr.path, moved)


def test_the_gated_context_beats_the_grasper_free_one_on_held_out_logs(fitted) -> None:  # type: ignore[no-untyped-def]
    segs, held = fitted
    gated = np.array([[segment_overlap(p, tr.labels) for p in segs["gated"].predict_both(tr)] for tr in held])
    without = np.array([[segment_overlap(p, tr.labels) for p in segs["without"].predict_both(tr)] for tr in held])
    # per log and decoding never worse, and better on average in both decodings
    assert (gated >= without).all() and (gated.mean(axis=0) > without.mean(axis=0) + 0.05).all(), (gated, without)


def test_the_live_decoder_gives_the_whole_log_causal_context_in_any_blocks(fitted) -> None:  # type: ignore[no-untyped-def]
    segs, held = fitted
    seg, tr = segs["gated"], held[0]
    spec = FaultSpec("grasper", 0.8, Window(subtask="Moving up", offset_frac=0.3, duration_s=1.0), mode="ramp",
                     ramp_s=0.3)
    kin, _ = faulty_kinematics(tr.path, spec)
    for track in (tr, dataclasses.replace(tr, arms={**tr.arms, "left": kin})):
        idx = track.frame_index(seg.frame_rate_hz)
        dec = seg.causal_decoder(track.rate_hz)
        out = [dec.push(track.t_ns[idx[a:b]], track.arms, idx[a:b]) for a, b in random_blocks(len(idx), 7, 90)]
        live = expand_to_samples(idx, seg.states_[np.concatenate(out)], len(track), causal=True)
        np.testing.assert_array_equal(live, seg.predict_causal(track))


def test_the_gate_survives_the_model_file_and_a_damaged_gate_is_refused(fitted, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    segs, held = fitted
    model = dataclasses.replace(load_model(FORMAT1), segmenter=segs["gated"])
    p = model.save(tmp_path / "gated.json")
    again = load_model(p)
    assert isinstance(again.segmenter, HSMMSegmenter) and again.segmenter.gate_ is not None
    for a, b in zip(again.segmenter.predict_both(held[1]), segs["gated"].predict_both(held[1]), strict=True):
        np.testing.assert_array_equal(a, b)
    doc = json.loads(p.read_text())
    doc["state"]["segmenter"]["state"]["gate_"]["lo"]["ndarray"][0].pop()
    p.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match=r"gated\.json: invalid model file .*state\.segmenter\.state\.gate_\.lo"):
        load_model(p)

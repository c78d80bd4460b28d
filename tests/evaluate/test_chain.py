"""The inject -> violation -> failure chain on simulated demonstrations (simulator + analyzer).

Uses the shipped sample logs when present, else generates three small demos with ctxlog.sim.
One replayed fault: the grasper snaps open while the block is lifted; the simulator's world
drops the block, and the causal monitor raises a violation inside the fault window.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ctxlog.evaluate import analyzer
from ctxlog.evaluate.campaign import truth_outcome
from ctxlog.faults import FaultSpec, Window, inject
from ctxlog.log import LogReader, Topic

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory, sample_logs: Path) -> list[Path]:
    shipped = sorted(sample_logs.glob("S*_T1.mcap"))
    if len(shipped) >= 3:
        return shipped[:3]
    from ctxlog.sim.output import write_mcap
    from ctxlog.sim.replay import generate

    d = tmp_path_factory.mktemp("demos")
    out = []
    for s in (1, 2, 3):
        p = d / f"S{s}_T1.mcap"
        write_mcap(generate(s, 1, seed=10 + s, width=160, height=120), p)
        out.append(p)
    return out


def test_block_drop_is_replayed_and_flagged_before_it_happens(demos: list[Path], tmp_path: Path):
    model_path = analyzer.learn_to(demos[:2], tmp_path / "model.json", vision=False)
    faulty = tmp_path / "drop.mcap"
    spec = FaultSpec("grasper", 1.2, Window(subtask="Moving up", offset_frac=0.6, duration_s=1.0))
    res = inject(demos[2], faulty, spec)
    assert res.consequences == "replayed"
    truth = truth_outcome(faulty)
    assert truth["failure"] and truth["type"] == "block_dropped_unintended"
    assert res.window.start_ns <= truth["t_ns"] < res.window.end_ns  # released when the jaws open
    with LogReader(demos[2]) as r0, LogReader(faulty) as r:
        assert r.has(Topic.TRUTH_FAULT) and r.metadata()["ctxlog.fault"]["consequences"] == "replayed"
        assert r.channel("/camera/endoscope").count == r0.channel("/camera/endoscope").count
        f0 = list(r0.frames("/camera/endoscope"))
        f1 = list(r.frames("/camera/endoscope"))
        assert [f.t_ns for f in f0] == [f.t_ns for f in f1]
        before = [i for i, f in enumerate(f0) if f.t_ns < res.window.start_ns]
        assert before and all(f0[i].data == f1[i].data for i in before)  # same world: same frames
        assert any(a.data != b.data for a, b in zip(f0[len(before):], f1[len(before):], strict=True))
        k0, k = r0.kinematics(Topic.KIN_LEFT), r.kinematics(Topic.KIN_LEFT)
        inside = (k.t_ns >= res.window.start_ns) & (k.t_ns < res.window.end_ns)
        assert (k.joint_positions[inside] != k0.joint_positions[inside]).any()  # IK-consistent jaws
        assert (k.joint_positions[~inside] == k0.joint_positions[~inside]).all()
    ann = analyzer.annotate(faulty, tmp_path / "ann.mcap", analyzer.load(model_path), "1", vision=False)
    causal = ann["violations"]["causal"]
    inside = [t for t in causal["times_ns"] if res.window.start_ns <= t < res.window.end_ns]
    assert inside, "the causal monitor raised no violation during the fault"

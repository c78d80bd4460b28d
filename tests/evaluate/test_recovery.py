"""Recovery of the causal context after injected faults, on the sample logs (leave one subject out)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis.features import load_track
from ctxlog.evaluate.recovery import markdown, recovery_study, resync_time, summarize
from ctxlog.faults import FaultSpec, Window, faulty_kinematics
from ctxlog.log import LogReader, Topic

FAULTS = (("jump 5 cm 0.35 s", "jump", 0.05, 0.35, "step"),
          ("grasper open 1.2 rad 1 s", "grasper", 1.2, 1.0, "ramp"))


@pytest.fixture(scope="module")
def study(sample_logs: Path):  # type: ignore[no-untyped-def]
    logs = [sample_logs / f"S{s}_T1.mcap" for s in (1, 2, 3)]
    return logs, recovery_study(logs, faults=FAULTS, offsets=(0.5,))


def test_every_subtask_span_gets_each_fault(study) -> None:  # type: ignore[no-untyped-def]
    logs, rows = study
    for p in logs:
        t = load_track(p)
        mine = [r for r in rows if r.log == p.stem]
        spans = np.flatnonzero(np.r_[True, t.labels[1:] != t.labels[:-1]])
        assert len(mine) == len(spans) * len(FAULTS) * 3  # three segmenters
        for r in mine:
            k = np.searchsorted(t.t_ns, r.start_ns)
            assert t.labels[k] == r.subtask  # the fault starts inside its subtask
            assert r.observed_s == (0.0 if r.end_ns > t.t_ns[-1] else pytest.approx((t.t_ns[-1] - r.end_ns) / 1e9 + 1e-3))


def test_a_grasper_fault_moves_the_gated_monitor_less_than_reading_the_grasper_everywhere(study) -> None:  # type: ignore[no-untyped-def]
    """The grasper-free segmenter ignores the grasper: a forced opening cannot re-segment the
    log. The monitor (grasper gated) is disturbed for less of the time than the segmenter reading
    the grasper everywhere, and it re-synchronises after every grasper fault."""
    _, rows = study
    g = [r for r in rows if r.fault.startswith("grasper")]
    assert g and not any(r.diverged for r in g if r.segmenter == "grasper-free")
    disturbed = {s: sum(r.disturbed_s for r in g if r.segmenter == s) for s in ("monitor", "all signals")}
    assert any(r.diverged and r.resync_s > 0 for r in g if r.segmenter == "all signals")
    assert disturbed["monitor"] < 0.75 * disturbed["all signals"], disturbed
    assert all(r.resynced for r in g if r.segmenter == "monitor" and r.observed_s > 0)


def test_a_jump_diverges_only_after_it_starts(study) -> None:  # type: ignore[no-untyped-def]
    """The causal context cannot see a fault coming: the first difference is at or after its
    start; the re-sync time never exceeds the log left after the fault."""
    _, rows = study
    j = [r for r in rows if r.fault.startswith("jump") and r.segmenter == "monitor"]
    assert sum(r.diverged for r in j) >= len(j) // 2
    for r in j:
        assert r.diverged == (not np.isnan(r.lead_s))
        if r.diverged:
            assert r.lead_s >= 0.0
            assert r.resync_s <= r.observed_s + 1e-3
            assert r.disturbed_s <= (r.end_ns - r.start_ns) / 1e9 - r.lead_s + r.resync_s + 1e-3
        else:
            assert r.resync_s == 0.0 and r.disturbed_s == 0.0 and r.resynced


def test_summary_statistics(study) -> None:  # type: ignore[no-untyped-def]
    _, rows = study
    summ = summarize(rows)
    allrow = next(s for s in summ if s["segmenter"] == "monitor" and s["fault"] == FAULTS[0][0]
                  and s["subtask"] == "all subtasks")
    seen = [r.resync_s for r in rows if r.segmenter == "monitor" and r.fault == FAULTS[0][0] and r.observed_s > 0]
    assert allrow["runs"] == len([r for r in rows if r.segmenter == "monitor" and r.fault == FAULTS[0][0]])
    assert allrow["median_s"] == pytest.approx(float(np.median(seen)))
    assert allrow["max_s"] == pytest.approx(max(seen))
    assert markdown(summ).count("\n") == len(summ) + 1


def test_resync_time_of_an_undisturbed_context(sample_logs: Path) -> None:
    t = load_track(sample_logs / "S1_T1.mcap")
    assert resync_time(t.t_ns, t.labels, t.labels.copy(), int(t.t_ns[100])) == (False, 0.0, 0.0, True, None)
    late = t.labels.copy()
    late[-10:] = 99  # still different at the end of the log: not re-synchronised
    d, dist, rs, ok, first = resync_time(t.t_ns, t.labels, late, int(t.t_ns[100]))
    assert d and not ok and first == t.t_ns[-10] and dist == pytest.approx(10 * 1e-3) and rs == pytest.approx((t.t_ns[-1] - t.t_ns[100]) / 1e9 + 1e-3)


def test_faulty_kinematics_is_what_inject_writes(sample_logs: Path, tmp_path: Path) -> None:
    """The in-memory fault equals the written one (kinematics-only injection of the same spec,
    then the simulator's IK of the replay path is the only difference: joints and orientation)."""
    from ctxlog.faults import inject

    spec = FaultSpec("jump", 0.02, Window(subtask="Moving up", offset_frac=0.5, duration_s=0.35), seed=3)
    kin, win = faulty_kinematics(sample_logs / "S1_T2.mcap", spec)
    res = inject(sample_logs / "S1_T2.mcap", tmp_path / "f.mcap", spec, replay=False)
    with LogReader(res.path) as r:
        written = r.kinematics(Topic.KIN_LEFT)
    assert (win.start_ns, win.end_ns) == (res.window.start_ns, res.window.end_ns)
    assert np.array_equal(kin.position, written.position)
    m = win.mask(kin.t_ns)
    assert not np.array_equal(kin.joint_positions[m], written.joint_positions[m])  # IK-consistent joints
    assert np.array_equal(kin.joint_positions[~m], written.joint_positions[~m])


def test_only_the_path_length_remembers_a_jump(sample_logs: Path) -> None:
    """After a jump and the trailing windows (2 s), every feature is back to its fault-free value
    except the cumulative path length, which keeps the jump's extra distance for the rest of the
    log; ``exclude=("path",)`` leaves it out. The relative positions are back too (their origin
    is the log's first frame)."""
    import dataclasses

    from ctxlog.analysis.features import frame_features

    t = load_track(sample_logs / "S1_T1.mcap")
    spec = FaultSpec("jump", 0.02, Window(subtask="Moving to the block", offset_frac=0.5, duration_s=0.35), seed=2)
    kin, win = faulty_kinematics(t.path, spec)
    ft = dataclasses.replace(t, arms={**t.arms, "left": kin})
    for exclude, same in ((("grasper",), False), (("grasper", "path"), True)):
        # the relative features keep the log's first position, which the jump does not move
        idx, a = frame_features(t, exclude=exclude, relative=True)
        _, b = frame_features(ft, exclude=exclude, relative=True)
        late = t.t_ns[idx] > win.end_ns + 2.2e9
        assert late.sum() > 30
        assert np.allclose(a[late], b[late]) == same
        if not same:  # the one column that differs: the left arm's path, longer by about twice the jump
            cols = np.flatnonzero(~np.isclose(a[late], b[late]).all(axis=0))
            assert len(cols) == 1
            extra = b[late][:, cols[0]] - a[late][:, cols[0]]
            assert extra.min() > 0.02 and extra.max() < 0.045

"""Fixtures for the live monitor tests: the sample logs' model and a risk model fitted on them."""

from __future__ import annotations

from pathlib import Path

import pytest

from ctxlog.analysis import FailureRisk, learn
from ctxlog.analysis.annotate import ViolationSettings
from ctxlog.analysis.features import load_track
from ctxlog.analysis.violations import detect_violations
from ctxlog.log import LogReader


@pytest.fixture(scope="session")
def live_model(sample_logs: Path):  # type: ignore[no-untyped-def]
    """The default model learned from the fault-free sample logs."""
    logs = sorted(sample_logs.glob("S*_T*.mcap"))
    if len(logs) < 6:
        pytest.skip(f"need the fault-free sample logs in {sample_logs}")
    return learn(logs)


def causal_violations(model, path: Path, margin: float = 0.0):  # type: ignore[no-untyped-def]
    """What ``annotate_log`` computes for the causal decoding of ``path``: (track, ids, violations)."""
    tr = load_track(path)
    ids = model.segmenter.predict_causal(tr)
    cfg = ViolationSettings.of(model, margin)
    return tr, ids, detect_violations(tr, ids, model.constraints, **cfg.kwargs("causal"))


def first_failure_ns(path: Path) -> int | None:
    with LogReader(path) as r:
        if not r.has("/truth/events"):
            return None
        ts = [e.start_ns for e in r.events("/truth/events")
              if e.metadata.get("type") in ("block_dropped_unintended", "drop_failed", "collision_table")]
    return min(ts) if ts else None


@pytest.fixture(scope="session")
def live_risk(live_model, sample_logs: Path) -> FailureRisk:  # type: ignore[no-untyped-def]
    """A risk model fitted on the causal violations of the F1 drop against two fault-free runs."""
    paths = [sample_logs / "F1_grasper_open.mcap", sample_logs / "S2_T1.mcap", sample_logs / "S3_T2.mcap"]
    runs = [causal_violations(live_model, p)[2] for p in paths]
    fails = [first_failure_ns(p) for p in paths]
    return FailureRisk(min_samples_leaf=1).fit(runs, fails, ["block_dropped_unintended", "", ""],
                                               context={"margin": "0", "model_sha256": [live_model.sha256]})

"""Small canonical logs built with the real LogWriter for campaign tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ctxlog.log import Kinematics, Labels, LogWriter, Topic

T0 = 1_767_225_600_000_000_000
NAMES = {1: "Moving to the block", 2: "Grabbing the block", 3: "Moving up"}


def write_log(path: Path, subject: str, n: int = 300, *, provenance: dict[str, str] | None = None,
              truth_events: tuple[list, dict[str, str]] | None = None) -> Path:
    """A 3 s, 100 Hz left-arm log with three subtasks; ``provenance`` replaces the default record,
    ``truth_events`` = (events as ``write_events`` takes them, channel metadata) adds /truth/events."""
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    s = np.arange(n) / 100.0
    pos = np.stack([0.01 * s, 0.02 * np.sin(s), -0.005 * s], axis=1)
    kin = Kinematics(t_ns=t, position=pos, position_desired=pos, grasper_angle=np.full(n, 1.2))
    ids = np.repeat([1, 2, 3], [n // 3, n // 3, n - 2 * (n // 3)])
    with LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin, {"arm": "left"})
        w.write_labels(Topic.LABEL_SUBTASK, Labels.from_samples(t, ids, NAMES), kind="subtask")
        if truth_events is not None:
            w.write_events(Topic.TRUTH_EVENTS, [(int(t[i]), int(t[i]), e) for i, e in truth_events[0]],
                           metadata=truth_events[1])
        w.add_metadata("ctxlog.provenance", provenance or {"source_format": "raven-csv", "subject": subject})
    return path


@pytest.fixture
def small_logs(tmp_path: Path) -> list[Path]:
    d = tmp_path / "logs"
    d.mkdir()
    return [write_log(d / f"S{i}_T1.mcap", str(i)) for i in (1, 2)]

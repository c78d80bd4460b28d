"""A small canonical log built with the real LogWriter: 2 s at 100 Hz, 3 subtasks, one camera."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ctxlog.log import Kinematics, Labels, LogWriter, Topic

T0 = 1_767_225_600_000_000_000
N = 200  # 2 s at 100 Hz
NAMES = {1: "Moving to the block", 2: "Grabbing the block", 3: "Moving up"}


def make_kin() -> Kinematics:
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    s = np.arange(N) / 100.0
    pos = np.stack([0.01 * s, 0.02 * np.sin(s), -0.005 * s**2], axis=1)
    return Kinematics(t_ns=t, position=pos, position_desired=pos + 1e-4,
                      orientation=np.tile([0.0, 0.0, 0.0, 1.0], (N, 1)),
                      joint_positions=np.tile([0.1, 0.2, 0.3], (N, 1)),
                      grasper_angle=np.full(N, 1.57))


def labels(t: np.ndarray) -> Labels:
    ids = np.r_[np.full(80, 1), np.full(60, 2), np.full(60, 3)]
    return Labels.from_samples(t, ids, NAMES)


@pytest.fixture
def clean_log(tmp_path: Path) -> Path:
    kin = make_kin()
    p = tmp_path / "clean.mcap"
    with LogWriter(p) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin, {"arm": "left", "robot": "raven2"})
        w.write_kinematics(Topic.KIN_RIGHT, kin, {"arm": "right", "robot": "raven2"})
        for i in range(0, N, 10):
            ok, jpg = cv2.imencode(".jpg", np.full((24, 32, 3), i, np.uint8))
            w.add_frame("/camera/endoscope", int(kin.t_ns[i]), jpg.tobytes(), frame_id="endoscope")
        w.write_labels(Topic.LABEL_SUBTASK, labels(kin.t_ns), kind="subtask")
        w.write_events("/ctxlog/violations", [(int(kin.t_ns[5]), int(kin.t_ns[5]), {"parameter": "x"})])
        w.add_metadata("ctxlog.provenance", {"source_format": "raven-csv", "subject": "1"})
    return p

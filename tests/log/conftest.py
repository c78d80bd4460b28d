from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ctxlog.log import Kinematics, Labels, LogWriter, Topic

T0 = 1_700_000_000_000_000_000


def make_kin(n: int, seed: int = 0, t0: int = T0, period_ns: int = 1_000_000) -> Kinematics:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Kinematics(t_ns=t0 + np.arange(n, dtype=np.int64) * period_ns,
                      position=rng.normal(scale=0.05, size=(n, 3)), orientation=q,
                      joint_positions=rng.normal(size=(n, 8)), grasper_angle=rng.uniform(0.1, 1.5, n),
                      position_desired=rng.normal(scale=0.05, size=(n, 3)))


@pytest.fixture
def kin() -> Kinematics:
    return make_kin(5000)


@pytest.fixture
def log_file(tmp_path: Path, kin: Kinematics) -> Path:
    """A 5 s two-arm 1 kHz log with 30 fps video, labels, events, metadata and an attachment."""
    path = tmp_path / "log.mcap"
    with LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin, {"arm": "left"})
        w.write_kinematics(Topic.KIN_RIGHT, make_kin(5000, seed=1), {"arm": "right"})
        for i in range(150):
            img = np.full((48, 64, 3), (i * 7) % 255, np.uint8)
            ok, jpg = cv2.imencode(".jpg", img)
            w.add_frame("/camera/endoscope", T0 + i * 33_333_333, jpg.tobytes(), frame_id="endoscope")
        ids = np.arange(5000) // 1000
        w.write_labels(Topic.LABEL_SUBTASK, Labels.from_samples(kin.t_ns, ids, {i: f"S{i}" for i in range(5)}),
                       kind="subtask")
        w.write_events(Topic.TRUTH_EVENTS, [(T0 + 2 * 10**9, T0 + 2 * 10**9, {"type": "block_released"})])
        w.add_metadata("ctxlog.provenance", {"source_format": "test", "trial": "T1"})
        w.add_attachment("note.txt", "text/plain", b"hello")
    return path

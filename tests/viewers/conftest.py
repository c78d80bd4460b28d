"""Fixture logs for the review export, built with the real LogWriter and OpenCV JPEG frames."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from ctxlog.log import Kinematics, Labels, LogWriter, Topic

T0 = 1_700_000_000_000_000_000  # ns since the Unix epoch
RATE = 500  # Hz
DURATION = 10.0  # s
FPS = 10
SUBTASKS = {1: "Reaching", 2: "Grabbing the block", 3: "Transporting"}
CHANGES_S = [0.0, 3.0, 6.0]  # subtask 1, 2, 3 start here (s); the track ends at DURATION
BOUNDS = {  # (arm, parameter, unit) -> {subtask id: [lower, upper]}
    ("left", "x", "m"): {1: [-0.05, 0.05], 2: [-0.02, 0.03], 3: [0.0, 0.08]},
    ("left", "z", "m"): {1: [-0.01, 0.02], 2: [-0.015, 0.01], 3: [-0.02, 0.004]},
    ("right", "grasper", "rad"): {1: [1.2, 1.6], 2: [0.05, 1.6], 3: [0.05, 0.3]},
}
VIOLATION_S = (6.5, 6.8)  # left z above its upper bound in subtask 3
FAILURE_S = 8.0
TTR_S = FAILURE_S - VIOLATION_S[0]
LONG_SCALE = 7.2  # the long fixture lasts DURATION * LONG_SCALE = 72 s


def ns(t_s: float) -> int:
    return T0 + round(t_s * 1e9)


def kinematics(phase: float, scale: float = 1.0) -> Kinematics:
    """DURATION * scale s at RATE Hz; the signals are those of the 10 s log, stretched in time."""
    n = int(DURATION * scale * RATE)
    t = np.arange(n) / RATE / scale
    z = 0.005 * np.sin(t + phase)
    if phase == 0.0:  # the left arm lifts above subtask 3's upper z bound around VIOLATION_S
        z = z + 0.006 * np.exp(-(((t - 6.65) / 0.12) ** 2))
    pos = np.stack([0.03 * np.sin(t / 2 + phase), 0.02 * np.cos(t / 3), z], 1)
    grasper = np.where(t < 3, 1.5, np.where(t < 6, 0.8, 0.1))
    return Kinematics(t_ns=T0 + (t * scale * 1e9).astype(np.int64), position=pos,
                      orientation=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                      joint_positions=np.stack([np.sin(t * (k + 1) / 5) for k in range(7)], 1),
                      grasper_angle=grasper)


def bounds_json() -> bytes:
    doc = {"margin_sd": 3.0, "subtasks": {str(k): v for k, v in SUBTASKS.items()},
           "parameters": [{"arm": a, "parameter": p, "unit": u,
                           "bounds": {str(k): v for k, v in b.items()}}
                          for (a, p, u), b in BOUNDS.items()]}
    return json.dumps(doc).encode()


def write_log(path: Path, *, annotated: bool, scale: float = 1.0) -> Path:
    """A 10 s two-arm log at 500 Hz with 10 fps 64x48 JPEG video, optionally annotated.

    ``scale`` stretches every time (the log lasts DURATION * scale s; the event times scale too)
    at the same sample and frame rates: a long log with the same picture as the short one.
    """

    def ns(t_s: float) -> int:
        return T0 + round(t_s * scale * 1e9)

    with LogWriter(path) as w:
        w.write_kinematics(Topic.KIN_LEFT, kinematics(0.0, scale), {"arm": "left", "robot": "raven2"})
        w.write_kinematics(Topic.KIN_RIGHT, kinematics(1.0, scale), {"arm": "right", "robot": "raven2"})
        for i in range(int(DURATION * scale * FPS)):
            img = np.full((48, 64, 3), (i * 7) % 255, np.uint8)
            cv2.putText(img, str(i), (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
            ok, jpg = cv2.imencode(".jpg", img)
            assert ok
            w.add_frame("/camera/endoscope", T0 + round(i / FPS * 1e9), jpg.tobytes(), frame_id="endoscope")
        truth = Labels(np.array([ns(0.0), ns(2.9), ns(6.1), ns(DURATION)]), np.array([1, 2, 3, -1]),
                       SUBTASKS)
        w.write_labels(Topic.LABEL_SUBTASK, truth, kind="subtask")
        w.write_events(Topic.TRUTH_EVENTS, [(ns(FAILURE_S - 0.1), ns(FAILURE_S - 0.1),
                                             {"type": "block_released", "arm": "right"})])
        if annotated:
            lb = Labels(np.array([ns(s) for s in [*CHANGES_S, DURATION]]), np.array([1, 2, 3, -1]),
                        SUBTASKS)
            w.write_labels("/ctxlog/subtask", lb, kind="subtask",
                           metadata={"decoding": "offline", "method": "test"})
            w.write_events("/ctxlog/violations", [
                (ns(VIOLATION_S[0]), ns(VIOLATION_S[1]),
                 {"parameter": "z", "arm": "left", "subtask": "3", "subtask_name": SUBTASKS[3],
                  "bound": "upper", "limit": "0.004", "extreme": "0.0078", "unit": "m",
                  "margin_sd": "3.0", "decoding": "offline"}),
                (ns(7.0), ns(7.2),
                 {"parameter": "grasper", "arm": "right", "subtask": "3", "subtask_name": SUBTASKS[3],
                  "bound": "upper", "limit": "0.3", "extreme": "0.35", "unit": "rad",
                  "margin_sd": "3.0", "decoding": "causal"}),
            ])
            w.write_events("/ctxlog/failures", [(ns(FAILURE_S), ns(FAILURE_S + 0.2),
                                                 {"type": "block_drop", "method": "ssim",
                                                  "confidence": "0.91"})])
            w.write_events("/ctxlog/time_to_react", [(ns(VIOLATION_S[0]), ns(FAILURE_S),
                                                      {"seconds": f"{TTR_S:.3f}",
                                                       "failure_type": "block_drop",
                                                       "parameter": "z", "decoding": "offline"})])
            ft = T0 + np.round(np.arange(1, int(DURATION * scale * FPS)) / FPS * 1e9).astype(np.int64)
            ssim = np.where(np.abs(ft - ns(FAILURE_S)) < 50_000_000, 0.4, 0.97)
            w.write_scalars("/ctxlog/ssim/endoscope", ft, ssim, {"unit": "1"})
            w.add_attachment("ctxlog.bounds.json", "application/json", bounds_json())
            w.add_metadata("ctxlog.annotation", {"model": "test", "decodings": "offline,causal"})
    return path


@pytest.fixture(scope="session")
def annotated_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("logs") / "annotated.mcap", annotated=True)


@pytest.fixture(scope="session")
def plain_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_log(tmp_path_factory.mktemp("logs") / "plain.mcap", annotated=False)


@pytest.fixture(scope="session")
def long_annotated_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The annotated log stretched to 72 s (violations at 47 s and 50 s, failure at 58 s)."""
    return write_log(tmp_path_factory.mktemp("logs") / "long.mcap", annotated=True, scale=LONG_SCALE)

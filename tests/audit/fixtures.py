"""Small real logs for the audit tests, written with the real LogWriter, and per-log stand-ins.

``fake_annotate`` stands in for ``ctxlog.analysis.annotate_log``: the fixture logs already carry
``/ctxlog/...`` analysis channels (as the analyzer writes them, docs/log-format.md), so it only
copies the input; everything downstream (findings, index, report) is the real code.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ctxlog.audit import AuditTask
from ctxlog.log import Kinematics, Labels, LogWriter, Topic

T0 = 1_700_000_000_000_000_000
RATE = 100.0
SUBTASKS = {1: "Reaching", 2: "Grabbing the block", 3: "Carrying", 4: "Releasing"}


def write_log(path: Path, *, seconds: float = 8.0, violations: int = 0, failure: bool = False,
              ttr_s: float | None = 0.8, gap: bool = False, seed: int = 0, chunk_size: int = 1 << 20,
              frames: int = 6, repairs: bool = False) -> Path:
    """A canonical log with kinematics, a camera, subtask labels and analysis channels."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE)
    t = T0 + seed * 10**12 + (np.arange(n) * (1e9 / RATE)).astype(np.int64)
    if gap:
        t[n // 2:] += 3 * 10**9  # a 3 s hole in the recording
    pos = np.cumsum(rng.normal(0, 1e-4, (n, 3)), axis=0)
    kin = Kinematics(t, position=pos, grasper_angle=np.full(n, 1.2))
    ids = np.minimum(np.arange(n) * 4 // n + 1, 4)
    with LogWriter(path, chunk_size=chunk_size) as w:
        w.write_kinematics(Topic.KIN_LEFT, kin, {"arm": "left", "robot": "raven2"})
        import cv2

        for i in range(frames):
            ok, jpg = cv2.imencode(".jpg", np.full((24, 32, 3), 40 * i % 255, np.uint8))
            w.add_frame("/camera/endoscope", int(t[i * (n - 1) // (frames - 1)]), jpg.tobytes(),
                        frame_id="endoscope")
        labels = Labels.from_samples(t, ids, SUBTASKS)
        w.write_labels(Topic.LABEL_SUBTASK, labels, kind="subtask")
        w.write_labels("/ctxlog/subtask", labels, kind="subtask", metadata={"decoding": "offline"})
        w.write_events("/ctxlog/subtask_spans", [
            (s, e - 1, {"id": str(i), "name": SUBTASKS[i], "decoding": "offline"})
            for s, e, i in labels.spans()])
        vt = [int(t[n // 2 + 10 * k]) for k in range(violations)]
        w.write_events("/ctxlog/violations", [
            (v, v + 10**7, {"parameter": "z" if k % 2 else "grasper", "arm": "left", "subtask": "3",
                            "subtask_name": "Carrying", "bound": "upper", "limit": "0.01",
                            "extreme": f"{0.012 + 0.001 * k}", "unit": "m", "margin_sd": "3",
                            "decoding": "offline"})
            for k, v in enumerate(vt)])
        if failure:
            tf = int(t[int(0.8 * n)])
            w.write_events("/ctxlog/failures", [(tf, tf + 10**8, {"type": "block-drop",
                                                                  "method": "ssim",
                                                                  "confidence": "0.9"})])
            if ttr_s is not None:
                w.write_events("/ctxlog/time_to_react", [
                    (tf - int(ttr_s * 1e9), tf, {"seconds": f"{ttr_s}", "failure_type": "block-drop",
                                                 "parameter": "grasper", "decoding": "offline"})])
        if repairs:
            w.add_metadata("ctxlog.repairs", {"summary": "dropped 3 duplicated stamps",
                                              "repairs": [{"kind": "duplicate", "where": "row 7",
                                                           "detail": "x"}]})
    return path


def make_archive(root: Path) -> dict[str, Path]:
    """3 clean logs, 1 with violations and a failure, 1 with a gap, 1 truncated, 1 not MCAP."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "day1").mkdir(exist_ok=True)
    (root / "day2" / "nested").mkdir(parents=True, exist_ok=True)
    logs = {
        "clean1": write_log(root / "day1" / "clean1.mcap", seed=1),
        "clean2": write_log(root / "day1" / "clean2.mcap", seed=2),
        "clean3": write_log(root / "day2" / "clean3.mcap", seed=3),
        "faulty": write_log(root / "day2" / "nested" / "faulty.mcap", seed=4, violations=5,
                            failure=True, ttr_s=0.5),
        "gappy": write_log(root / "day2" / "gappy.mcap", seed=5, gap=True, repairs=True),
    }
    full = write_log(root / "trunc_src.mcap", seed=6, chunk_size=2048, seconds=12)
    data = full.read_bytes()
    trunc = root / "day2" / "truncated.mcap"
    trunc.write_bytes(data[: int(len(data) * 0.6)])
    full.unlink()
    logs["truncated"] = trunc
    bad = root / "day1" / "garbage.mcap"
    bad.write_bytes(b"this is not an mcap file at all\n" * 10)
    logs["garbage"] = bad
    return logs


def model_file(path: Path) -> Path:
    path.write_text('{"format": 1, "kind": "test-model", "params": {}, "state": {}}\n')
    return path


def fake_annotate(src: Path, dst: Path, task: AuditTask) -> dict[str, Any]:
    """Stand-in analyzer: the fixture already carries its analysis channels; copy atomically."""
    part = dst.with_name(dst.name + ".part")
    shutil.copyfile(src, part)
    os.replace(part, dst)
    return {"annotator": "fake", "margin": task.options.margin}


def fake_export(src: Path, dst: Path, task: AuditTask) -> None:
    dst.write_bytes(b"RRF2 fake review")


def crashing_annotate(src: Path, dst: Path, task: AuditTask) -> dict[str, Any]:
    """Kills its worker process on a log named *crash* (a segfault stand-in)."""
    if "crash" in task.name:
        os._exit(77)
    return fake_annotate(src, dst, task)


def slow_annotate(src: Path, dst: Path, task: AuditTask) -> dict[str, Any]:
    import time

    time.sleep(float(os.environ.get("CTXLOG_TEST_SLEEP", "0.3")))
    return fake_annotate(src, dst, task)

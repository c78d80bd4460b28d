"""Benchmark: `viewers.export_review` on a 10-minute 1 kHz two-arm log with 30 fps video.

Builds the log in a temp dir with LogWriter (two arms: position, orientation, 7 joints, grasper;
160x120 JPEG frames; /ctxlog subtask labels, bounds attachment, violations, failure, time to react,
SSIM), times the export (read MCAP + columnar sends + .rrd write), and compares it with per-row
logging (`rec.set_time` + `rec.log` per sample and entity, the naive way) measured in the same run
on the first WINDOW_S seconds and extrapolated by rows/s to the whole log. The per-row baseline is
given its data already in memory (no MCAP read), which favours it.

Usage: .venv/bin/python bench/review.py [--minutes 10] [--window 20]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from ctxlog.log import Key, Kinematics, Labels, LogReader, LogWriter, Topic
from viewers.review import export_review

T0 = 1_750_000_000_000_000_000
RATE = 1000
FPS = 30


def build(path: Path, minutes: float) -> None:
    n = int(minutes * 60 * RATE)
    t = np.arange(n) / RATE
    t_ns = T0 + np.arange(n, dtype=np.int64) * (1_000_000_000 // RATE)
    rng = np.random.default_rng(0)
    jpgs = []
    for i in range(FPS):  # 30 distinct 160x120 frames, cycled
        img = (rng.random((120, 160, 3)) * 60 + i * 6).astype(np.uint8)
        jpgs.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes())
    dur_ns = int(t_ns[-1] - T0)
    with LogWriter(path) as w:
        for k, topic in enumerate((Topic.KIN_LEFT, Topic.KIN_RIGHT)):
            kin = Kinematics(
                t_ns=t_ns,
                position=np.stack([0.03 * np.sin(t / 7 + k), 0.02 * np.cos(t / 5), 0.01 * np.sin(t / 3)], 1),
                orientation=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                joint_positions=np.stack([np.sin(t * (j + 1) / 11) for j in range(7)], 1),
                grasper_angle=0.8 + 0.7 * np.sin(t / 4))
            w.write_kinematics(topic, kin, {"arm": topic.rsplit("/", 1)[-1], "robot": "raven2"})
        n_frames = int(minutes * 60 * FPS)
        for i in range(n_frames):
            w.add_frame("/camera/endoscope", T0 + i * 1_000_000_000 // FPS, jpgs[i % FPS],
                        frame_id="endoscope")
        seg = np.linspace(T0, T0 + dur_ns, 41).astype(np.int64)  # 40 segments
        ids = np.r_[np.arange(40) % 4 + 1, -1]
        names = {1: "Reach", 2: "Grab", 3: "Transport", 4: "Release"}
        w.write_labels("/ctxlog/subtask", Labels(seg, ids, names), kind="subtask",
                       metadata={Key.DECODING: "offline"})
        params = [{"arm": a, "parameter": p, "unit": "m" if p != "grasper" else "rad",
                   "bounds": {str(s): [-0.05 + 0.01 * s, 0.05 + 0.01 * s] for s in names}}
                  for a in ("left", "right") for p in ("x", "y", "z", "grasper")]
        w.add_attachment("ctxlog.bounds.json", "application/json", json.dumps(
            {"margin_sd": 3.0, "subtasks": {str(k): v for k, v in names.items()},
             "parameters": params}).encode())
        vt = T0 + np.sort(rng.integers(0, dur_ns, 200))
        w.write_events("/ctxlog/violations", [
            (int(s), int(s) + 200_000_000, {"arm": "left", "parameter": "z", "bound": "upper",
                                            "limit": "0.01", "extreme": "0.012", "unit": "m",
                                            "subtask": "3", "subtask_name": "Transport",
                                            Key.DECODING: "offline"}) for s in vt])
        ft = int(vt[100]) + 1_500_000_000
        w.write_events("/ctxlog/failures", [(ft, ft, {"type": "block_drop", "method": "ssim",
                                                      "confidence": "0.9"})])
        w.write_events("/ctxlog/time_to_react", [(int(vt[100]), ft, {"seconds": "1.5",
                                                                     "failure_type": "block_drop",
                                                                     "parameter": "z",
                                                                     Key.DECODING: "offline"})])
        fts = T0 + np.arange(1, n_frames) * 1_000_000_000 // FPS
        w.write_scalars("/ctxlog/ssim/endoscope", fts, 0.9 + 0.05 * np.sin(np.arange(len(fts))),
                        {"unit": "1"})


def per_row(log: Path, out: Path, window_s: float) -> tuple[int, float]:
    """Naive export of the first window_s seconds: set_time + log per sample and entity."""
    with LogReader(log) as r:
        t0 = r.start_ns
        stop = t0 + int(window_s * 1e9)
        kins = {t.rsplit("/", 1)[-1]: r.kinematics(t, None, stop) for t in r.kinematics_topics()}
        frames = list(r.frames("/camera/endoscope", None, stop))
    rec = rr.RecordingStream("ctxlog-bench", recording_id="per-row")
    rec.save(str(out))
    rows = 0
    start = time.perf_counter()
    for arm, kin in kins.items():
        cols = kin.columns()
        jp = kin.joint_positions
        for i in range(len(kin)):
            rec.set_time("time", duration=np.timedelta64(int(kin.t_ns[i] - t0), "ns"))
            for p in ("x", "y", "z", "grasper"):
                rec.log(f"/kinematics/{arm}/{p}", rr.Scalars(cols[p][i]))
            rec.log(f"/kinematics/{arm}/joints", rr.Scalars(jp[i]))
            rows += 5
    for k, fr in enumerate(frames):
        rec.set_time("time", duration=np.timedelta64(int(fr.t_ns - t0), "ns"))
        rec.set_time("frame", sequence=k)
        rec.log("/camera/endoscope", rr.EncodedImage(contents=fr.data, media_type="image/jpeg"))
        rows += 1
    rec.flush()
    rec.disconnect()
    return rows, time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--window", type=float, default=20.0, help="seconds of log for the per-row baseline")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "bench.mcap"
        t = time.perf_counter()
        build(log, a.minutes)
        print(f"built {a.minutes:g} min log: {log.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t:.1f} s")
        export_review(log, Path(d) / "warmup.rrd", video=False)  # one-off rerun init, not timed
        t = time.perf_counter()
        s = export_review(log, Path(d) / "review.rrd")
        dt = time.perf_counter() - t
        total_rows = sum(s.rows.values())
        print(f"export_review: {dt:.2f} s for {total_rows:,} rows ({s.kinematic_samples:,} kinematic "
              f"samples, {s.frames:,} frames, {len(s.bounds_drawn)} bound pairs); "
              f"{total_rows / dt:,.0f} rows/s; rrd {s.size_bytes / 1e6:.1f} MB")
        rows, pr = per_row(log, Path(d) / "per_row.rrd", a.window)
        rate = rows / pr
        est = total_rows / rate
        print(f"per-row baseline (set_time + log), measured on the first {a.window:g} s: {rows:,} rows "
              f"in {pr:.2f} s = {rate:,.0f} rows/s; extrapolated to the whole log: {est:.1f} s")
        print(f"ratio: per-row / columnar export = {est / dt:.1f}x (export includes reading the MCAP; "
              f"the per-row baseline gets its data in memory)")


if __name__ == "__main__":
    main()

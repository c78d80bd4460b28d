"""Benchmark: the whole `annotate` step (read, segment offline + causal, violations, vision, write).

    python bench/annotate.py [--log sample_logs/S1_T1.mcap] [--repeat 7]

Builds a 640x480 / 30 fps version of a 1 kHz sample log (the sample set stores 192x144 frames:
each frame is decoded, upscaled with cv2.resize and re-encoded as JPEG quality 90, the rest of
the log is copied), learns a model from the fault-free sample logs, and times
``annotate_log`` with the default segmenter (``hmm``) and with the study's baseline (``paper``)
in the same run: video analysed at full rate here after the kinematics (the baseline), or
shared between the vision worker process (from the front, while the kinematics run here) and
this process (half of the rest, once the kinematics are done), at full rate, coarse to fine,
every third frame, or not at all. Prints median wall time (best; first call), samples/s,
frames/s, real-time factor (log duration / wall time), the ratio to the baseline and
hmm / paper. Target: >= 200x real time on 2 cores, judged on the exact modes (full rate and
coarse to fine give the same failures; every third frame does not).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ctxlog.analysis import annotate_log, learn  # noqa: E402
from ctxlog.analysis.features import load_track  # noqa: E402
from ctxlog.analysis.segment import PaperSegmenter  # noqa: E402
from ctxlog.log import LogReader, LogWriter, rewrite  # noqa: E402


def build_640(src: Path, dst: Path, camera: str = "/camera/endoscope") -> int:
    with LogReader(src) as r:
        frames = [(f.t_ns, f.image()) for f in r.frames(camera)]
        meta = r.channel(camera).metadata

    def add(w: LogWriter) -> None:
        for t, img in frames:
            big = cv2.resize(img, (640, 480), interpolation=cv2.INTER_LINEAR)
            ok, buf = cv2.imencode(".jpg", big, [cv2.IMWRITE_JPEG_QUALITY, 90])
            w.add_frame(camera, t, buf.tobytes(), frame_id=camera.rsplit("/", 1)[-1],
                        metadata={**meta, "width": "640", "height": "480"})

    rewrite(src, dst, drop=lambda t: t == camera or t.startswith("/ctxlog/"), add=add, overwrite=True)
    return len(frames)


# (label, segmenter, annotate_log keyword arguments); the first row is the baseline
RUNS = (
    ("hmm   full, serial (baseline)", "hmm", {"vision_workers": 0}),
    ("hmm   full, worker", "hmm", {"vision_workers": 1}),
    ("hmm   coarse, serial", "hmm", {"vision_mode": "coarse", "vision_workers": 0}),
    ("hmm   coarse, worker", "hmm", {"vision_mode": "coarse", "vision_workers": 1}),
    ("hmm   stride 3, worker", "hmm", {"vision_stride": 3, "vision_workers": 1}),
    ("hmm   vision off", "hmm", {"vision": False}),
    ("paper full, serial", "paper", {"vision_workers": 0}),
    ("paper coarse, worker", "paper", {"vision_mode": "coarse", "vision_workers": 1}),
    ("paper vision off", "paper", {"vision": False}),
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, default=REPO / "sample_logs" / "S1_T1.mcap")
    ap.add_argument("--train", type=Path, default=REPO / "sample_logs")
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    train = sorted(a.train.glob("S*_T*.mcap"))
    if not train:
        print(f"no fault-free sample logs in {a.train}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as td:
        big = Path(td) / "log640.mcap"
        n_frames = build_640(a.log, big)
        tr = load_track(big)
        dur = (tr.t_ns[-1] - tr.t_ns[0]) / 1e9
        n = len(tr)
        print(f"log: {a.log.name} re-rendered 640x480: {n} samples/arm at {tr.rate_hz:.0f} Hz, {n_frames} frames, "
              f"{dur:.2f} s, {big.stat().st_size / 1e6:.1f} MB; {os.cpu_count()} cores, "
              f"load average {os.getloadavg()[0]:.2f}")
        t0 = time.perf_counter()
        model = learn(train)
        print(f"learn (hmm, {len(train)} logs, leave-one-out calibration, video reference): "
              f"{time.perf_counter() - t0:.1f} s")
        paper = dataclasses.replace(model, segmenter=PaperSegmenter().fit(
            [load_track(p) for p in train], [load_track(p).labels for p in train]))
        models = {"hmm": model, "paper": paper}
        out = Path(td) / "out.mcap"
        calls = [lambda seg=seg, kw=kw: annotate_log(big, out, models[seg], overwrite=True, **kw) for _, seg, kw in RUNS]
        times: list[list[float]] = [[] for _ in RUNS]
        # round robin (every configuration once per round) so that drifting machine load
        # affects all rows alike; the first round's worker call forks the worker process
        for _ in range(a.repeat):
            for i, call in enumerate(calls):
                t0 = time.perf_counter()
                call()
                times[i].append(time.perf_counter() - t0)
        print(f"annotate_log, {a.repeat} rounds over all rows: median wall (best; first round)")
        rows: dict[str, float] = {}
        for (label, _, _), call, ts in zip(RUNS, calls, times, strict=True):
            med, best, first = float(np.median(ts)), min(ts), ts[0]
            fa = call().vision.get("frames_analysed")
            rows[label] = med
            print(f"  {label:30s} {med * 1e3:6.1f} ms ({best * 1e3:5.1f}; {first * 1e3:5.1f})  "
                  f"{2 * n / med:>9,.0f} samples/s  "
                  + (f"{n_frames / med:>6,.0f} frames/s ({fa} analysed)  " if fa else " " * 29)
                  + f"{dur / med:4.0f}x real time  {rows[RUNS[0][0]] / med:4.2f}x baseline")
        # the target is judged on the exact modes (every frame, or coarse to fine: same failures);
        # "stride 3" skips frames and is shown for comparison only
        best_label = min((r for r in rows if "off" not in r and "stride" not in r and r.startswith("hmm")),
                         key=rows.get)
        r_full = rows["paper full, serial"] / rows[RUNS[0][0]]
        r_fast = rows["paper coarse, worker"] / rows["hmm   coarse, worker"]
        print(f"hmm / paper: {r_full:.2f}x (full, serial), {r_fast:.2f}x (coarse, worker), same run")
        x = dur / rows[best_label]
        print(f"fastest exact mode with video: {best_label.strip()} {x:.0f}x real time; target >= 200x: "
              f"{'met' if x >= 200 else 'NOT met'}; load average now {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

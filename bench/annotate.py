"""Benchmark: the whole `annotate` step (read, segment offline + causal, violations, vision, write).

    python bench/annotate.py [--log sample_logs/S1_T1.mcap] [--repeat 3]

Builds a 640x480 / 30 fps version of a 1 kHz sample log (the sample set stores 192x144 frames:
each frame is decoded, upscaled with cv2.resize and re-encoded as JPEG quality 90, the rest of
the log is copied), learns a model from the fault-free sample logs, and times
``annotate_log`` with the default segmenter (``hmm``) and with the study's baseline (``paper``)
in the same run. Prints samples/s, frames/s, real-time factor (log duration / wall time) and the
ratio hmm / paper. Target: >= 200x real time on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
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


def time_it(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, default=REPO / "sample_logs" / "S1_T1.mcap")
    ap.add_argument("--train", type=Path, default=REPO / "sample_logs")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--vision-stride", type=int, default=1)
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
              f"{dur:.2f} s, {big.stat().st_size / 1e6:.1f} MB")
        t0 = time.perf_counter()
        model = learn(train)
        print(f"learn (hmm, {len(train)} logs, leave-one-out calibration, video reference): "
              f"{time.perf_counter() - t0:.1f} s")
        paper = dataclasses.replace(model, segmenter=PaperSegmenter().fit(
            [load_track(p) for p in train], [load_track(p).labels for p in train]))
        rows = {}
        for name, m in (("hmm", model), ("paper", paper)):
            for vision in (True, False):
                out = Path(td) / f"out_{name}_{vision}.mcap"
                w = time_it(lambda m=m, vision=vision, out=out: annotate_log(
                    big, out, m, vision=vision, overwrite=True, vision_stride=a.vision_stride), a.repeat)
                rows[(name, vision)] = w
                print(f"annotate {name:5s} vision={'on ' if vision else 'off'}: {w:.3f} s  "
                      f"{2 * n / w:,.0f} samples/s (both arms)  "
                      + (f"{n_frames / w:,.0f} frames/s  " if vision else "")
                      + f"{dur / w:.0f}x real time")
        r = rows[("paper", True)] / rows[("hmm", True)]
        print(f"ratio: hmm annotate is {r:.2f}x the speed of paper annotate (vision on, same run); "
              f"target >= 200x real time: {'met' if dur / rows[('hmm', True)] >= 200 else 'NOT met'} "
              f"({dur / rows[('hmm', True)]:.0f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

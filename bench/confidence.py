"""Benchmark: what the segment confidence costs annotate's decoding.

    python bench/confidence.py [--logs sample_logs/S*_T*.mcap] [--repeat 5]

Fits the monitor's segmenter (no grasper, no jaw joints) on the fault-free sample logs and times,
per log in the same run, the decoding annotate used before (``predict_both``: Viterbi + forward
filter, the baseline) and the one it uses now (``decode_with_confidence``: the same plus the
smoothed and filtered posteriors, from one feature pass). Prints the median wall time of each
(best of ``--repeat``) and the ratio to the baseline. Then the whole ``annotate_log`` (no
vision) on the first log, as it is and with the posterior-free decoding patched in (the
baseline), same run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import ctxlog.analysis.annotate as annotate_mod  # noqa: E402
from ctxlog.analysis import learn  # noqa: E402
from ctxlog.analysis.confidence import decode_with_confidence  # noqa: E402
from ctxlog.analysis.features import grasper_joints, load_track  # noqa: E402
from ctxlog.analysis.segment import HSMMSegmenter  # noqa: E402


def best(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", nargs="+", type=Path, default=sorted((REPO / "sample_logs").glob("S*_T*.mcap")))
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    tracks = [load_track(p) for p in a.logs]
    tracks = [t for t in tracks if t.labels is not None]
    excl = ["grasper"] + [f"joint:{j}" for j in grasper_joints(tracks)]
    seg = HSMMSegmenter(exclude=excl).fit(tracks, [t.labels for t in tracks])
    base, new = [], []
    for t in tracks:
        b = best(lambda t=t: seg.predict_both(t), a.repeat)
        n = best(lambda t=t: decode_with_confidence(seg, t), a.repeat)
        base.append(b)
        new.append(n)
        print(f"{Path(t.path).stem:24s} predict_both {b * 1e3:7.1f} ms  with confidence {n * 1e3:7.1f} ms  "
              f"ratio {n / b:.2f}")
    print(f"median: baseline {np.median(base) * 1e3:.1f} ms, with confidence {np.median(new) * 1e3:.1f} ms, "
          f"ratio {np.median(np.array(new) / np.array(base)):.2f} (x baseline)")
    model = learn([t.path for t in tracks], vision=False, margins=(3.0,))
    log = Path(tracks[0].path)

    def plain(seg, track):  # type: ignore[no-untyped-def]
        off, cau = seg.predict_both(track)
        return {"offline": off, "causal": cau}, None

    with tempfile.TemporaryDirectory() as td:
        def run() -> None:
            annotate_mod.annotate_log(log, Path(td) / "out.mcap", model, vision=False, overwrite=True)

        now = best(run, a.repeat)
        annotate_mod.decode_with_confidence = plain  # the baseline: annotate as before the confidence
        try:
            before = best(run, a.repeat)
        finally:
            annotate_mod.decode_with_confidence = decode_with_confidence
    print(f"annotate_log {log.stem} (no vision): baseline {before * 1e3:.0f} ms, with confidence "
          f"{now * 1e3:.0f} ms, ratio {now / before:.2f} (x baseline)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

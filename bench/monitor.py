"""Benchmark: the live monitor, per sample and on a file that a recorder is still writing.

    python bench/monitor.py [--log sample_logs/F1_grasper_open.mcap] [--speed 1] [--chunk-kib 64]

1. Per-sample cost: ``Monitor.update`` called once per 1 kHz two-arm sample of the log (the
   rows built beforehand, as a ROS callback would build them), with the distribution of the
   call's wall time (median, p99, max, mean, in us; target: <= 50 us, a 20x margin inside the
   1 ms control period). Baseline, in the same run: the batch causal decoding of ``annotate``
   (``predict_causal`` + ``detect_violations`` on the whole log) per sample; printed as the
   ratio monitor / batch (the price of knowing each sample's result at once).
2. Follow latency: a simulated recorder (a subprocess, ``ctxlog.live.recorder``) writes the log
   into a growing MCAP at its own rate (``--speed``) with chunk flushes of ``--chunk-kib``;
   ``follow`` (here) reads each chunk once it is on disk and runs the monitor. Printed: the
   chunk interval (the other part of an alert's latency), the delay from each chunk's write to
   its samples' processing and from the detecting sample's chunk to each alert (median, p95,
   max, ms; target: < 20 ms). Baseline, in the same run: the same recorder followed by a
   reader that only reads and decodes (no monitor); ratio = delay with / without the monitor.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ctxlog.analysis import learn  # noqa: E402
from ctxlog.analysis.annotate import ViolationSettings  # noqa: E402
from ctxlog.analysis.features import load_track  # noqa: E402
from ctxlog.analysis.violations import detect_violations  # noqa: E402
from ctxlog.live import Monitor  # noqa: E402
from ctxlog.live.follow import follow  # noqa: E402

KIN = ["/kinematics/left", "/kinematics/right"]
RECORDER = """
import json, sys
from ctxlog.live.recorder import replay_growing
rep = replay_growing(sys.argv[1], sys.argv[2], speed=float(sys.argv[3]), chunk_size=int(sys.argv[4]),
                     topics={topics!r})
json.dump([[f.wall_ns, f.size, f.log_ns] for f in rep.flushes], open(sys.argv[5], "w"))
"""


def per_sample(model, log: Path) -> None:  # type: ignore[no-untyped-def]
    tr = load_track(log)
    rows = [{a: k.select(slice(i, i + 1)) for a, k in tr.arms.items()} for i in range(len(tr))]
    cfg = ViolationSettings.of(model, 0.0)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        ids = model.segmenter.predict_causal(tr)
        detect_violations(tr, ids, model.constraints, **cfg.kwargs("causal"))
        best = min(best, time.perf_counter() - t0)
    base_us = best / len(tr) * 1e6
    runs = []
    for _ in range(3):
        mon = Monitor(model, margin=0.0)
        ts = np.empty(len(rows))
        for i, r in enumerate(rows):
            t0 = time.perf_counter_ns()
            mon.update(r)
            ts[i] = time.perf_counter_ns() - t0
        mon.finish()
        runs.append(ts / 1e3)
    ts = min(runs, key=np.median)
    print(f"per sample: {log.name}, {len(tr)} two-arm samples at {tr.rate_hz:.0f} Hz, "
          f"{len(mon.violations)} causal violations")
    print(f"  Monitor.update: median {np.median(ts):.1f} us, p99 {np.percentile(ts, 99):.1f} us, "
          f"max {ts.max():.0f} us, mean {ts.mean():.1f} us (target <= 50 us per sample)")
    print(f"  baseline, batch causal decoding: {base_us:.2f} us per sample; ratio monitor mean / batch "
          f"{ts.mean() / base_us:.1f}x, median / batch {np.median(ts) / base_us:.1f}x")
    step = max(1, round(tr.rate_hz / model.segmenter.frame_rate_hz))
    fr = ts[::step]
    print(f"  frame samples (every {step}th: features + forward filter): median {np.median(fr):.0f} us; "
          f"others median {np.median(np.delete(ts, np.s_[::step])):.1f} us")


def follow_latency(model, log: Path, speed: float, chunk: int, with_monitor: bool) -> dict:  # type: ignore[no-untyped-def]
    with tempfile.TemporaryDirectory() as tmp:
        grow, flushes = Path(tmp) / "grow.mcap", Path(tmp) / "flushes.json"
        rec = subprocess.Popen([sys.executable, "-c", RECORDER.format(topics=KIN), str(log), str(grow), str(speed),
                                str(chunk), str(flushes)], cwd=REPO)
        while not grow.exists():
            time.sleep(0.001)
        done: list[tuple[int, int]] = []  # (wall ns, last sample time processed)
        alerts: list[tuple[int, int, str]] = []

        class Null(Monitor):  # reads and decodes, decides nothing
            def update(self, arms):  # type: ignore[no-untyped-def, override]
                return []

            def finish(self):  # type: ignore[no-untyped-def, override]
                return []

        make = (lambda: Monitor(model, margin=0.0)) if with_monitor else (lambda: Null(model, margin=0.0))
        follow(grow, make, poll_s=0.001, idle_timeout_s=3.0, rotate_wait_s=0.0,
               on_samples=lambda r, arms: done.append((time.time_ns(), int(next(iter(arms.values())).t_ns[-1]))),
               on_alerts=lambda r, al: alerts.extend((time.time_ns(), a.detected_ns, a.kind) for a in al))
        rec.wait()
        fl = np.array(json.loads(flushes.read_text()), np.int64)
    fw, flog = fl[:, 0], fl[:, 2]

    def delay(wall: int, t_log: int) -> float:  # ms from the write that put sample t_log on disk
        j = int(np.searchsorted(flog, t_log))
        return (wall - fw[min(j, len(fw) - 1)]) / 1e6

    d_chunks = np.array([delay(w, t) for w, t in done])
    d_alerts = np.array([delay(w, t) for w, t, _ in alerts])
    return {"chunks": len(fl), "interval_ms": float(np.median(np.diff(fw))) / 1e6 if len(fw) > 1 else 0.0,
            "d_chunks": d_chunks, "d_alerts": d_alerts, "n_alerts": len(alerts)}


def stats(x: np.ndarray) -> str:
    if not len(x):
        return "n/a"
    return f"median {np.median(x):.2f} ms, p95 {np.percentile(x, 95):.2f} ms, max {x.max():.2f} ms (n={len(x)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, default=REPO / "sample_logs" / "F1_grasper_open.mcap")
    ap.add_argument("--speed", type=float, default=1.0, help="recorder speed (1 = the log's own 1 kHz)")
    ap.add_argument("--chunk-kib", type=int, default=64, help="recorder chunk size (KiB)")
    ap.add_argument("--skip-follow", action="store_true")
    a = ap.parse_args()
    model = learn(sorted((REPO / "sample_logs").glob("S*_T*.mcap")))
    per_sample(model, a.log)
    if a.skip_follow:
        return
    base = follow_latency(model, a.log, a.speed, a.chunk_kib * 1024, with_monitor=False)
    mon = follow_latency(model, a.log, a.speed, a.chunk_kib * 1024, with_monitor=True)
    print(f"follow: {a.log.name} written at {a.speed:g}x its 1 kHz rate, {a.chunk_kib} KiB chunks "
          f"({mon['chunks']} writes, chunk interval median {mon['interval_ms']:.0f} ms)")
    print(f"  chunk on disk -> samples processed by the monitor: {stats(mon['d_chunks'])}")
    print(f"  chunk on disk -> alert printed ({mon['n_alerts']} alerts): {stats(mon['d_alerts'])} (target < 20 ms)")
    print(f"  baseline, read + decode only: {stats(base['d_chunks'])}; ratio monitor / baseline (median) "
          f"{np.median(mon['d_chunks']) / max(np.median(base['d_chunks']), 1e-9):.2f}x")


if __name__ == "__main__":
    main()

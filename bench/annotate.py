"""Benchmark: the whole `annotate` step (read, segment offline + causal, violations, vision, write)
against this machine's floor for the same work, measured in the same run.

    python bench/annotate.py [--log sample_logs/S1_T1.mcap] [--repeat 7] [--paper] [--code DIR]

Builds a 640x480 / 30 fps version of a 1 kHz sample log (the sample set stores 192x144 frames:
each frame is decoded, upscaled with cv2.resize and re-encoded as JPEG quality 90, the rest of
the log is copied), learns a model from the fault-free sample logs, and times ``annotate_log``
with the default segmenter (``hmm``) (and with the study's baseline, ``paper``, given ``--paper``): video analysed
after the kinematics in the same thread (the baseline row), on a thread beside them (the
default), at full rate, coarse to fine, every third frame, or not at all.

The floor of a row is the work no analysis of it can skip, spread over 2 threads (so 2 cores):
reading and decoding once, at the reduced scale the analysis uses, every frame the row's mode
analyses (``cv2.imdecode``, which releases the GIL), plus reading the kinematics
(``load_track``); for the rows without video, ``load_track`` alone. Every round times the floors
and every row once (round robin: drifting machine load hits all alike). Prints per row the
median wall time (best; first round), the real-time factor (log duration / wall), the ratio to
the baseline row and the fraction of the floor reached (floor / wall: 1.0 would be the floor).
Target: full-rate annotate with video >= 0.5 of its 2-core floor.

``--against DIR`` times another checkout's ctxlog (e.g. ``git archive <commit> | tar -x -C DIR``)
in the same rounds, call by call (alternating which goes first), in a child process: a before /
after comparison under the same load. ``--code DIR`` runs this bench on another checkout alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
_ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
_ap.add_argument("--log", type=Path, default=REPO / "sample_logs" / "S1_T1.mcap")
_ap.add_argument("--train", type=Path, default=REPO / "sample_logs")
_ap.add_argument("--repeat", type=int, default=7)
_ap.add_argument("--code", type=Path, default=REPO, help="the ctxlog checkout to time (default: this one)")
_ap.add_argument("--paper", action="store_true", help="also time the study's `paper` segmenter (slow)")
_ap.add_argument("--against", type=Path, help="another ctxlog checkout, timed row by row in the same rounds "
                 "(in a child process: each call of this one is followed or preceded by the same call there)")
_ap.add_argument("--serve", type=Path, help=argparse.SUPPRESS)  # the --against child: time calls on this log
ARGS = _ap.parse_args()
sys.path.insert(0, str(ARGS.code.resolve()))

from ctxlog.analysis import annotate_log, learn  # noqa: E402
from ctxlog.analysis.features import load_track  # noqa: E402
from ctxlog.analysis.segment import PaperSegmenter, make_segmenter  # noqa: E402
from ctxlog.analysis.vision import analyse_video, auto_reduce  # noqa: E402
from ctxlog.log import LogReader, LogWriter, Topic, rewrite  # noqa: E402

CAM = Topic.camera("endoscope")
REDUCED = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
           8: cv2.IMREAD_REDUCED_COLOR_8}


def build_640(src: Path, dst: Path, camera: str = CAM) -> int:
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


def floor_call(path: Path, frames: np.ndarray | None, flag: int, threads: int) -> Callable[[], None]:
    """The floor's work: ``load_track`` plus reading and decoding ``frames`` (None: no video) once
    with the imdecode ``flag``, on ``threads`` threads (the kinematics read is submitted first,
    the decodes go to whichever thread is free)."""
    idx = [] if frames is None else [int(i) for i in frames]

    def decode(data: bytes) -> None:
        cv2.imdecode(np.frombuffer(data, np.uint8), flag)

    def run() -> None:
        if threads == 1:
            load_track(path)
            with LogReader(path) as r:
                for f in r.frames_at(CAM, idx) if idx else []:
                    decode(f.data)
            return
        with ThreadPoolExecutor(threads) as ex:
            kin = ex.submit(load_track, path)
            if idx:
                with LogReader(path) as r:
                    data = [f.data for f in r.frames_at(CAM, idx)]
                list(ex.map(decode, data))
            kin.result()

    return run


# (label, segmenter, annotate_log keyword arguments, floor key); the first row is the baseline
RUNS = (
    ("hmm   full, serial (baseline)", "hmm", {"vision_workers": 0}, "full"),
    ("hmm   full, beside (default)", "hmm", {"vision_workers": 1}, "full"),
    ("hmm   coarse, serial", "hmm", {"vision_mode": "coarse", "vision_workers": 0}, "coarse"),
    ("hmm   coarse, beside", "hmm", {"vision_mode": "coarse", "vision_workers": 1}, "coarse"),
    ("hmm   stride 3, beside", "hmm", {"vision_stride": 3, "vision_workers": 1}, "stride3"),
    ("hmm   vision off", "hmm", {"vision": False}, "none"),
    # the same model with the Gaussian emissions instead of the boosted ones (learn's default):
    # what the trees cost an annotate, in the same rounds
    ("gauss full, beside", "gauss", {"vision_workers": 1}, "full"),
    ("gauss vision off", "gauss", {"vision": False}, "none"),
)
PAPER_RUNS = (
    ("paper full, serial", "paper", {"vision_workers": 0}, "full"),
    ("paper coarse, beside", "paper", {"vision_mode": "coarse", "vision_workers": 1}, "coarse"),
)


def _models(train: list[Path], paper: bool) -> dict[str, Any]:
    model = learn(train)
    models = {"hmm": model}
    tracks = [load_track(p) for p in train]
    gauss = make_segmenter("hmm", **{**model.segmenter.get_params(), "emission": "gaussian", "emission_weight": 0.4})
    models["gauss"] = dataclasses.replace(model, segmenter=gauss.fit(tracks, [t.labels for t in tracks]))
    if paper:
        models["paper"] = dataclasses.replace(model, segmenter=PaperSegmenter().fit(
            [load_track(p) for p in train], [load_track(p).labels for p in train]))
    return models


def serve(big: Path, train: list[Path], paper: bool) -> int:
    """The ``--against`` child: one JSON line per call (row index) in, its wall seconds out."""
    models = _models(train, paper)
    runs = RUNS + (PAPER_RUNS if paper else ())
    out = big.with_name("out_against.mcap")
    print("ready", flush=True)
    for line in sys.stdin:
        _, seg, kw, _ = runs[json.loads(line)]
        t0 = time.perf_counter()
        annotate_log(big, out, models[seg], overwrite=True, **kw)
        print(time.perf_counter() - t0, flush=True)
    return 0


def main() -> int:
    a = ARGS
    runs = RUNS + (PAPER_RUNS if a.paper else ())
    train = sorted(a.train.glob("S*_T*.mcap"))
    if not train:
        print(f"no fault-free sample logs in {a.train}", file=sys.stderr)
        return 2
    if a.serve is not None:
        return serve(a.serve, train, a.paper)
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), "?") if Path("/proc/cpuinfo").exists() else "?"
    with tempfile.TemporaryDirectory() as td:
        big = Path(td) / "log640.mcap"
        n_frames = build_640(a.log, big)
        tr = load_track(big)
        dur = (tr.t_ns[-1] - tr.t_ns[0]) / 1e9
        n = len(tr)
        print(f"code: {a.code.resolve()}")
        print(f"log: {a.log.name} re-rendered 640x480: {n} samples/arm at {tr.rate_hz:.0f} Hz, {n_frames} frames, "
              f"{dur:.2f} s, {big.stat().st_size / 1e6:.1f} MB; {os.cpu_count()} cores ({cpu}), "
              f"load average {os.getloadavg()[0]:.2f}")
        child = None
        if a.against is not None:  # learns its own model meanwhile (its code may store another format)
            child = subprocess.Popen([sys.executable, __file__, "--code", str(a.against), "--serve", str(big),
                                      "--train", str(a.train), *(["--paper"] if a.paper else [])],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        t0 = time.perf_counter()
        models = _models(train, a.paper)
        model = models["hmm"]
        print(f"learn (hmm, {len(train)} logs, leave-one-out calibration, video reference): "
              f"{time.perf_counter() - t0:.1f} s")
        if child is not None and child.stdout is not None and child.stdout.readline().strip() != "ready":
            print(f"--against {a.against}: the child process did not start", file=sys.stderr)
            return 2

        def against(i: int) -> float:
            assert child is not None and child.stdin is not None and child.stdout is not None
            child.stdin.write(f"{i}\n")
            child.stdin.flush()
            return float(child.stdout.readline())
        # the frames each mode analyses, at the scale it decodes them
        with LogReader(big) as r:
            first = r.frames_at(CAM, [0])[0].data
        red = auto_reduce(cv2.imdecode(np.frombuffer(first, np.uint8), cv2.IMREAD_GRAYSCALE).shape[1])
        flag = REDUCED[red]
        vm = model.vision or {}
        coarse = analyse_video(str(big), CAM, mode="coarse",
                               ssim_thresholds=(float(vm.get("ssim_z", 12.0)), float(vm.get("ssim_min_drop", 0.05))))
        sel = {"full": np.arange(n_frames), "coarse": coarse.frame_index, "stride3": np.arange(0, n_frames, 3),
               "none": None}
        floors = {(k, th): floor_call(big, f, flag, th) for k, f in sel.items() for th in (1, 2)}
        out = Path(td) / "out.mcap"
        calls = [lambda seg=seg, kw=kw: annotate_log(big, out, models[seg], overwrite=True, **kw)
                 for _, seg, kw, _ in runs]
        times: list[list[float]] = [[] for _ in runs]
        other: list[list[float]] = [[] for _ in runs]
        ftimes: dict[tuple[str, int], list[float]] = {k: [] for k in floors}
        for rnd in range(a.repeat):
            for k, call in floors.items():
                t0 = time.perf_counter()
                call()
                ftimes[k].append(time.perf_counter() - t0)
            for i, call in enumerate(calls):
                if child is not None and rnd % 2 and runs[i][1] != "gauss":  # rows an older checkout lacks
                    other[i].append(against(i))
                t0 = time.perf_counter()
                call()
                times[i].append(time.perf_counter() - t0)
                if child is not None and not rnd % 2 and runs[i][1] != "gauss":
                    other[i].append(against(i))
        if child is not None and child.stdin is not None:
            child.stdin.close()
            child.wait()
        fmed = {k: float(np.median(v)) for k, v in ftimes.items()}
        print(f"floors, median of {a.repeat} rounds (load_track + reading and decoding each mode's frames once "
              f"at 1/{red} scale; 2 threads, 1 thread in brackets):")
        for k in sel:
            nf = 0 if sel[k] is None else len(sel[k])
            print(f"  {k:8s} {nf:4d} frames  {fmed[k, 2] * 1e3:6.1f} ms ({fmed[k, 1] * 1e3:6.1f})")
        print(f"annotate_log, {a.repeat} rounds over all rows: median wall (best; first round)")
        rows: dict[str, float] = {}
        rows_against: dict[str, float] = {}
        for (label, _, _, fk), call, ts, ts_against in zip(runs, calls, times, other, strict=True):
            med, best, first_t = float(np.median(ts)), min(ts), ts[0]
            fa = call().vision.get("frames_analysed")
            rows[label] = med
            line = (f"  {label:30s} {med * 1e3:6.1f} ms ({best * 1e3:5.1f}; {first_t * 1e3:5.1f})  "
                    + (f"{fa:4d} frames  " if fa else " " * 13)
                    + f"{dur / med:4.0f}x real time  {rows[RUNS[0][0]] / med:4.2f}x baseline  "
                    f"{fmed[fk, 2] / med:4.2f} of the 2-core floor")
            if ts_against:
                rows_against[label] = m2 = float(np.median(ts_against))
                line += f"  | against: {m2 * 1e3:6.1f} ms, {fmed[fk, 2] / m2:4.2f} of the floor, this / against {med / m2:4.2f}"
            print(line)
        full_beside = rows["hmm   full, beside (default)"]
        r_floor = fmed["full", 2] / full_beside
        print(f"beside / serial (full rate): {rows[RUNS[0][0]] / full_beside:.2f}x; "
              f"coarse: {rows['hmm   coarse, serial'] / rows['hmm   coarse, beside']:.2f}x"
              + (f"; hmm / paper {rows['paper full, serial'] / rows[RUNS[0][0]]:.2f}x (full, serial), "
                 f"{rows['paper coarse, beside'] / rows['hmm   coarse, beside']:.2f}x (coarse, beside)" if a.paper else ""))
        if rows_against:
            fb = rows_against["hmm   full, beside (default)"]
            print(f"against {a.against}: full rate beside {fmed['full', 2] / fb:.2f} of the floor, "
                  f"beside / serial {rows_against[RUNS[0][0]] / fb:.2f}x; this code's time / against's: "
                  f"{full_beside / fb:.2f} (full, beside), "
                  f"{rows['hmm   coarse, beside'] / rows_against['hmm   coarse, beside']:.2f} (coarse, beside)")
        print(f"full-rate annotate with video: {r_floor:.2f} of the 2-core floor "
              f"({fmed['full', 2] * 1e3:.0f} ms / {full_beside * 1e3:.0f} ms); target >= 0.5: "
              f"{'met' if r_floor >= 0.5 else 'NOT met'}; load average now {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

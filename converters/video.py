"""Video file + per-frame capture times -> ``/camera/<name>`` JPEG frames, streamed one by one.

Frame times come from a CSV (``frame,t_ns`` with a header, as the simulator and Raven setups
write them; a single ``t_ns`` column also works) or from a start time (ns since the Unix epoch)
and a frame rate (fps): frame k (0-based) at ``start_ns + round(k * 1e9 / fps)``.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from ctxlog.log import LogWriter, Topic

from .common import Repairs, listed, listed_s
from .errors import BadInputError


def read_frame_times(path: str | os.PathLike[str]) -> np.ndarray:
    """int64 ns capture time of each frame, in frame order (column ``t_ns`` or the last column)."""
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"{path}: frame-times file not found")
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
    if not rows:
        raise BadInputError(f"{path}: empty frame-times file (expected a header `frame,t_ns`)")
    header = [c.strip().lower() for c in rows[0]]
    start = 1 if not _isint(rows[0][-1]) else 0
    col = header.index("t_ns") if start and "t_ns" in header else len(rows[0]) - 1
    fcol = header.index("frame") if start and "frame" in header else None
    out = np.empty(len(rows) - start, np.int64)
    frames = []
    for k, r in enumerate(rows[start:]):
        line = k + start + 1
        if len(r) <= col:
            raise BadInputError(f"{path}: line {line}: {len(r)} columns, expected {len(rows[0])} "
                                f"({','.join(rows[0])})")
        try:
            out[k] = int(r[col].strip())
        except (ValueError, OverflowError):
            raise BadInputError(f"{path}: line {line}: {r[col]!r} is not an integer time in ns "
                                f"(0 .. 2**63-1)") from None
        if out[k] < 0:
            raise BadInputError(f"{path}: line {line}: frame time {out[k]} ns is negative; expected ns "
                                f"since the Unix epoch (>= 0)")
        if fcol is not None:
            frames.append(r[fcol].strip())
    return out


def _isint(s: str) -> bool:
    try:
        int(s.strip())
    except ValueError:
        return False
    return True


def frame_count(path: str | os.PathLike[str]) -> int:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    finally:
        cap.release()


def add_video(w: LogWriter, video: str | os.PathLike[str], *, camera: str = "endoscope",
              frame_times: str | os.PathLike[str] | np.ndarray | None = None,
              start_ns: int | None = None, fps: float | None = None, jpeg_quality: int = 90,
              repairs: Repairs | None = None) -> tuple[int, np.ndarray]:
    """Stream every frame of ``video`` into ``/camera/<camera>`` at its capture time.

    Returns (frames written, their times). A video shorter than its time list, or times that
    repeat or go backwards, are repairs (``repairs.strict`` makes them errors).
    """
    import cv2

    video = Path(video)
    repairs = repairs if repairs is not None else Repairs()
    if not video.is_file():
        raise BadInputError(f"{video}: video file not found")
    if not 1 <= int(jpeg_quality) <= 100:
        raise BadInputError(f"JPEG quality must be 1..100, got {jpeg_quality}")
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise BadInputError(f"{video}: OpenCV cannot open this video (expected .mp4/.avi)")
    try:
        declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if frame_times is not None:
            times = (np.asarray(frame_times, np.int64) if isinstance(frame_times, np.ndarray)
                     else read_frame_times(frame_times))
            where = str(frame_times) if not isinstance(frame_times, np.ndarray) else str(video)
        elif start_ns is not None:
            if int(start_ns) < 0:
                raise BadInputError(f"--video-start-ns {start_ns}: negative; expected ns since the Unix epoch")
            if fps is not None and not (np.isfinite(fps) and fps > 0):
                raise BadInputError(f"--video-fps {fps}: expected a frame rate > 0 frames/s")
            rate = fps or cap.get(cv2.CAP_PROP_FPS) or 0.0
            if not (np.isfinite(rate) and rate > 0):
                raise BadInputError(f"{video}: no frame rate: pass --video-fps")
            n = max(declared, 1) + 10_000  # upper bound; the loop stops at the last frame
            times = int(start_ns) + np.round(np.arange(n) * (1e9 / rate)).astype(np.int64)
            where = str(video)
        else:
            raise BadInputError(f"{video}: needs frame times (--frame-times CSV) or a start time "
                                f"and rate (--video-start-ns, --video-fps)")
        skip = np.zeros(len(times), bool)
        if len(times) > 1:
            last = np.maximum.accumulate(times)
            skip[1:] = times[1:] <= last[:-1]  # not after every earlier frame: dropped
        if skip.any():
            bad = np.flatnonzero(skip)
            repairs.add("dropped_bad_frame_times", where,
                        f"{len(bad)} frame times repeat or go back before an earlier frame (frames "
                        f"{listed((bad + 1).tolist())}, expected increasing ns); those frames are dropped")
        params = [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)]
        topic = Topic.camera(camera)
        meta = {"source": video.name, "jpeg_quality": str(jpeg_quality)}
        written: list[int] = []
        k = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            if k >= len(times):
                extra = 1
                while cap.grab():
                    extra += 1
                if frame_times is not None:
                    repairs.add("dropped_untimed_frames", str(video),
                                f"video has {k + extra} frames but {where} lists {len(times)} times; "
                                f"the last {extra} frames have no capture time and are dropped")
                break
            if not skip[k]:
                okj, jpg = cv2.imencode(".jpg", img, params)
                if not okj:
                    raise BadInputError(f"{video}: frame {k + 1}: JPEG encoding failed")
                w.add_frame(topic, int(times[k]), jpg.tobytes(), frame_id=camera, metadata=meta)
                written.append(int(times[k]))
            k += 1
        if k == 0:
            raise BadInputError(f"{video}: no frame could be decoded (empty or corrupt video)")
        if frame_times is not None and k < len(times):
            repairs.add("short_video", str(video),
                        f"video has {k} frames but {where} lists {len(times)} times (expected one per "
                        f"frame); frames end at {listed_s([int(times[k - 1])], int(times[0]))} after the first listed time")
    finally:
        cap.release()
    return len(written), np.asarray(written, np.int64)

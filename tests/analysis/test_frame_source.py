"""Video frames are read span by span: the right bytes per index, memory bounded on long videos."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import cv2
import numpy as np

from ctxlog.analysis.vision import FrameSource, analyse_video
from ctxlog.log import LogReader, LogWriter

T0 = 1_767_225_600_000_000_000
CAM = "/camera/endoscope"


def _video(path: Path, n: int, dup_at: int | None = None) -> list[bytes]:
    """``n`` noisy 160x120 JPEG frames at 30 fps with a red block moving right; frame ``dup_at``
    gets the previous frame's time stamp."""
    rng = np.random.default_rng(1)
    t = T0 + (np.arange(n) * 1e9 / 30).astype(np.int64)
    if dup_at is not None:
        t[dup_at] = t[dup_at - 1]
    out = []
    with LogWriter(path) as w:
        for i in range(n):
            img = rng.integers(60, 120, (120, 160, 3), dtype=np.uint8)
            x = 10 + (i % 120)
            cv2.rectangle(img, (x, 50), (x + 12, 62), (20, 20, 220), -1)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
            assert ok
            out.append(buf.tobytes())
            w.add_frame(CAM, int(t[i]), out[-1], frame_id="endoscope")
    return out


def test_frames_by_index_are_the_written_ones(tmp_path: Path):
    p = tmp_path / "v.mcap"
    data = _video(p, 90, dup_at=41)
    with LogReader(p) as r:
        src = FrameSource(r, CAM)
        assert len(src) == 90
        got = src.read([0, 3, 40, 41, 42, 89])
        assert {i: got[i] == data[i] for i in got} == dict.fromkeys([0, 3, 40, 41, 42, 89], True)
        assert src.read([41]) == {41: data[41]}  # the second of two frames with the same stamp
        assert src.read([]) == {}


def _peak(path: Path) -> tuple[int, object]:
    tracemalloc.start()
    va = analyse_video(str(path), CAM, threads=1)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak, va


def test_memory_does_not_grow_with_the_video(tmp_path: Path):
    """Twice the frames, about the same peak: only a block of decoded frames is held (the JPEG
    bytes of the whole video used to be, ~2.7 GB for 30 min of 640x480)."""
    sizes = {}
    for n in (1000, 3000):
        p = tmp_path / f"v{n}.mcap"
        sizes[n] = sum(len(d) for d in _video(p, n))
        sizes[n, "peak"], va = _peak(p)
        assert va.frames_total == n and len(va.t_ns) == n  # type: ignore[attr-defined]
        assert va.block[:, 2].mean() > 0.9  # type: ignore[attr-defined]  # the block is tracked
    grew = sizes[3000, "peak"] - sizes[1000, "peak"]
    assert grew < 0.25 * (sizes[3000] - sizes[1000]), \
        f"peak grew {grew / 1e6:.1f} MB for {(sizes[3000] - sizes[1000]) / 1e6:.1f} MB more JPEG"

"""Video frames: read by index from the log, decoded at reduced size, tracked and kept per frame.

Frames are numbered in time order (their index in the camera channel). :class:`FrameSource`
reads the JPEG bytes of the frames asked for only, so memory holds one block of frames whatever
the video's length; :class:`DecodedFrames` decodes them (libjpeg scaled decoding, on a thread
pool when given: OpenCV releases the GIL) into the per-frame SSIM moments of the grey image and
the red block's centroid, and :class:`VideoAnalysis` is what an analysis returns.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import CancelledError, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from ...errors import InputError
from ...log import LogReader
from .ssim import Moments, moments, ssim_of_moments

# libjpeg scaled decoding: reduction factor -> cv2 imdecode flag name
REDUCE_FLAGS = {1: "IMREAD_COLOR", 2: "IMREAD_REDUCED_COLOR_2", 4: "IMREAD_REDUCED_COLOR_4",
                8: "IMREAD_REDUCED_COLOR_8"}

Block = tuple[float, float, float]  # cx, cy (0..1 of the image width / height), visible (0/1)


@dataclass
class VideoAnalysis:
    """Per analysed frame: times (ns), SSIM with the previous analysed frame, block track."""

    camera: str
    t_ns: np.ndarray
    ssim: np.ndarray
    block: np.ndarray  # float[m, 3]: cx, cy (0..1), visible (0/1); cx, cy held when not visible
    frames_total: int
    frame_index: np.ndarray | None = None  # int[m]: index of each analysed frame in the video
    ssim_baseline: np.ndarray | None = None  # coarse mode: the dissimilarities the robust z is based on
    mode: str = "full"

    @property
    def consecutive(self) -> np.ndarray:
        """bool[m]: the SSIM at this frame is with the video's previous frame (not across a gap)."""
        if self.frame_index is None:
            return np.r_[False, np.ones(max(len(self.t_ns) - 1, 0), bool)]
        return np.r_[False, np.diff(self.frame_index) == 1]


def decode_frame(data: bytes, flag: int) -> tuple[np.ndarray, Block]:
    """Decode one JPEG with the imdecode ``flag`` (reduced size); returns (grey float32 image,
    (cx, cy, visible) of the red block: HSV hue 0-10 or 170-180, S >= 110, V >= 60, largest
    contour's centroid in normalized image coordinates; NaN, NaN, 0 when none is seen)."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        return np.zeros((1, 1), np.float32), (np.nan, np.nan, 0.0)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = cv2.bitwise_or(cv2.inRange(hsv, (0, 110, 60), (10, 255, 255)),
                          cv2.inRange(hsv, (170, 110, 60), (180, 255, 255)))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    h, w = mask.shape
    if contours:
        c = max(contours, key=cv2.contourArea)
        m = cv2.moments(c)
        if m["m00"] > 0:
            return grey, (m["m10"] / m["m00"] / w, m["m01"] / m["m00"] / h, 1.0)
        x, y, bw, bh = cv2.boundingRect(c)
        return grey, ((x + bw / 2) / w, (y + bh / 2) / h, 1.0)
    return grey, (np.nan, np.nan, 0.0)


_SOF = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF))


def jpeg_width(data: bytes) -> int | None:
    """Image width (px) from a JPEG's frame header (SOFn), without decoding; None if not found."""
    if data[:2] != b"\xff\xd8":
        return None
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD9:  # no length field
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2:pos + 4], "big")
        if marker in _SOF:
            return int.from_bytes(data[pos + 7:pos + 9], "big") if pos + 9 <= len(data) else None
        if marker == 0xDA:  # start of scan before any frame header
            return None
        pos += 2 + length
    return None


def auto_reduce(width_px: int, min_width_px: int = 80) -> int:
    """Largest libjpeg reduction (1, 2, 4, 8) keeping the analysed image >= ``min_width_px`` wide."""
    for r in (8, 4, 2):
        if width_px // r >= min_width_px:
            return r
    return 1


def decode_flag(source: FrameSource, reduce: int | None) -> int:
    """The imdecode flag of an analysis: ``reduce`` (1, 2, 4, 8), or None for :func:`auto_reduce`
    of the first frame's width (from its JPEG header; decoded when the header has none)."""
    import cv2

    if reduce is None:
        data = source.read([0])[0] if len(source) else b""
        width = jpeg_width(data)
        if width is None and data:  # not a baseline / progressive JPEG header: decode it
            first = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
            width = first.shape[1] if first is not None else None
        reduce = auto_reduce(width) if width is not None else 4
    return int(getattr(cv2, REDUCE_FLAGS.get(reduce, "IMREAD_REDUCED_COLOR_4")))


class FrameSource:
    """The JPEG bytes of one camera channel by frame index (frames numbered in time order), read
    as needed, so that only the frames being analysed are in memory (a 30-min 640x480 video
    holds ~2.7 GB of JPEG): by the message index (:meth:`LogReader.frames_at`), or, in a file
    whose indexes do not cover the channel, one time-window read per span of frames."""

    def __init__(self, reader: LogReader, camera: str) -> None:
        self.r, self.camera = reader, camera
        index = reader.message_index(camera)
        self._indexed = index is not None
        self._all: list[bytes] | None = None
        if index is not None:  # random access by the message index (the usual case)
            self.t = index[0]
            return
        self.t = np.asarray(reader.message_times(camera), np.int64)
        if len(self.t) > 1 and np.any(np.diff(self.t) < 0):  # not in time order: index as read
            frames = list(reader.frames(camera))
            self.t = np.array([f.t_ns for f in frames], np.int64)
            self._all = [f.data for f in frames]

    def __len__(self) -> int:
        return len(self.t)

    def read(self, idx: list[int]) -> dict[int, bytes]:
        """Bytes of the frames ``idx`` (by the message index; else one read of the span they cover)."""
        if not idx:
            return {}
        if self._indexed:
            return {i: f.data for i, f in zip(idx, self.r.frames_at(self.camera, idx), strict=True)}
        if self._all is not None:
            return {i: self._all[i] for i in idx}
        want = set(idx)
        lo, hi = min(idx), max(idx)
        first = int(np.searchsorted(self.t, self.t[lo], "left"))  # equal stamps: the first of them
        out: dict[int, bytes] = {}
        for k, f in enumerate(self.r.frames(self.camera, int(self.t[lo]), int(self.t[hi]) + 1)):
            i = first + k
            if i in want:
                out[i] = f.data
            if i >= hi:
                break
        missing = want - out.keys()
        if missing:
            raise InputError(f"{self.r.path}: {self.camera}: frames {sorted(missing)[:5]} listed by the "
                             "message index could not be read")
        return out


# Frames (or SSIM pairs) per task handed to the decoding pool: every hand-off holds the GIL while
# it makes a future and signals its lock and condition (py-spy: ~19 % of the video threads' GIL
# time with one frame per task), so a block of them per task makes the hand-offs 16x fewer; at
# least 4 tasks per call keep both threads busy
TASK = 16

T = TypeVar("T")
R = TypeVar("R")


def pool_map(pool: ThreadPoolExecutor | None, fn: Callable[[T], R], items: list[T]) -> list[R]:
    """``[fn(x) for x in items]``, on ``pool``'s threads when given, :data:`TASK` items per task
    (fewer for short lists: at least 4 tasks); the results in order, the same as in one thread."""
    if pool is None or len(items) <= 1:
        return [fn(x) for x in items]
    step = max(1, min(TASK, len(items) // 4))
    parts = pool.map(lambda part: [fn(x) for x in part], [items[i:i + step] for i in range(0, len(items), step)])
    return [r for part in parts for r in part]


class DecodedFrames:
    """Decoded frames of one camera, computed on demand (on ``pool``'s threads when given): per
    frame index the SSIM moments of the grey image (dropped by the callers once not needed) and
    the block seen in it. ``stop``: once set, the next :meth:`decode` raises
    :class:`concurrent.futures.CancelledError` (an abandoned analysis ends within one batch)."""

    def __init__(self, source: FrameSource, flag: int, pool: ThreadPoolExecutor | None = None,
                 stop: threading.Event | None = None) -> None:
        self.source, self.flag, self.pool, self.stop = source, flag, pool, stop
        self.grey: dict[int, Moments] = {}
        self.block: dict[int, Block] = {}

    def _one(self, data: bytes) -> tuple[Moments, Block]:
        g, b = decode_frame(data, self.flag)
        return moments(g), b

    def decode(self, idx: list[int]) -> None:
        """Decode the frames ``idx`` not held yet."""
        if self.stop is not None and self.stop.is_set():
            raise CancelledError(f"{self.source.r.path}: {self.source.camera}: video analysis cancelled")
        todo = [int(i) for i in idx if int(i) not in self.grey]
        blobs = self.source.read(todo)  # only these frames' bytes are held, and only until decoded
        data = [blobs[i] for i in todo]
        del blobs
        res = pool_map(self.pool, self._one, data)
        for i, (g, b) in zip(todo, res, strict=True):
            self.grey[i], self.block[i] = g, b

    def ssim_pairs(self, pairs: list[tuple[int, int]]) -> list[float]:
        """SSIM of each pair of decoded frames (by frame index; 0.0 when their shapes differ)."""
        def one(ab: tuple[int, int]) -> float:
            return ssim_of_moments(self.grey[ab[0]], self.grey[ab[1]])

        return pool_map(self.pool, one, pairs)


__all__ = ["REDUCE_FLAGS", "TASK", "DecodedFrames", "FrameSource", "VideoAnalysis", "auto_reduce", "decode_flag",
           "decode_frame", "jpeg_width", "pool_map"]

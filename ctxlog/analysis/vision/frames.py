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
from typing import NamedTuple, TypeVar

import numpy as np

from ...errors import InputError
from ...log import LogReader
from .ssim import Moments, moments, pad, ssim_stack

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


def decode_frame(data: bytes, flag: int) -> np.ndarray | None:
    """Decode one JPEG with the imdecode ``flag`` (reduced size): BGR uint8[h, w, 3], or None
    when it cannot be decoded."""
    import cv2

    return cv2.imdecode(np.frombuffer(data, np.uint8), flag)  # the colour flags give 3 channels, also for a grey JPEG


def grey_and_blocks(bgr: np.ndarray) -> tuple[np.ndarray, list[Block]]:
    """Per image of a stack of BGR images uint8[n, h, w, 3]: the grey image (uint8[n, h, w])
    and (cx, cy, visible) of the red block: HSV hue 0-10 or 170-180, S >= 110, V >= 60, largest
    contour's centroid in normalized image coordinates; NaN, NaN, 0 when none is seen. The
    colour conversions and thresholds run once on the stack laid out as one tall image (they
    are per pixel); the contours per image."""
    import cv2

    n, h, w, _ = bgr.shape
    tall = bgr.reshape(n * h, w, 3)
    grey = cv2.cvtColor(tall, cv2.COLOR_BGR2GRAY).reshape(n, h, w)
    hsv = cv2.cvtColor(tall, cv2.COLOR_BGR2HSV)
    mask = cv2.bitwise_or(cv2.inRange(hsv, (0, 110, 60), (10, 255, 255)),
                          cv2.inRange(hsv, (170, 110, 60), (180, 255, 255))).reshape(n, h, w)
    blocks: list[Block] = []
    seen_any = np.asarray(mask.reshape(n, -1).max(axis=1) > 0).tolist()
    for k, seen in enumerate(seen_any):
        contours = cv2.findContours(mask[k], cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0] if seen else ()
        if not contours:
            blocks.append((np.nan, np.nan, 0.0))
            continue
        c = max(contours, key=cv2.contourArea)
        m = cv2.moments(c)
        if m["m00"] > 0:
            blocks.append((m["m10"] / m["m00"] / w, m["m01"] / m["m00"] / h, 1.0))
        else:
            x, y, bw, bh = cv2.boundingRect(c)
            blocks.append(((x + bw / 2) / w, (y + bh / 2) / h, 1.0))
    return grey, blocks


class Held(NamedTuple):
    """A decoded frame's SSIM record: position ``j`` in the :data:`~.ssim.Moments` stack of the
    images it was decoded with (once at least half of a stack's frames are dropped, the ones still
    held are copied into stacks of their own: :meth:`DecodedFrames.drop`)."""

    stack: Moments
    j: int


def frame_records(images: list[np.ndarray | None]) -> list[tuple[Held, Block]]:
    """Per decoded image (None: not decodable, a 1x1 black image that sees no block): its SSIM
    record and the block seen in it. Images of equal size are handled as one stack
    (:func:`grey_and_blocks`, :func:`~.ssim.moments`)."""
    out: list[tuple[Held, Block] | None] = [None] * len(images)
    groups: dict[tuple[int, ...], list[int]] = {}
    for k, img in enumerate(images):
        groups.setdefault(img.shape if img is not None else (), []).append(k)
    for shape, ks in groups.items():
        if shape:
            grey, blocks = grey_and_blocks(np.stack([images[k] for k in ks]))  # type: ignore[misc]
        else:
            grey, blocks = np.zeros((len(ks), 1, 1), np.uint8), [(np.nan, np.nan, 0.0)] * len(ks)
        padded = pad(grey)
        stack = (padded, *moments(padded))
        for j, k in enumerate(ks):
            out[k] = (Held(stack, j), blocks[j])
    return out  # type: ignore[return-value]


def _take(a: np.ndarray, idx: list[int]) -> np.ndarray:
    """``a[idx]``: a view when ``idx`` is a run of consecutive positions (the usual case)."""
    if idx == list(range(idx[0], idx[0] + len(idx))):
        return a[idx[0]:idx[0] + len(idx)]
    return a[idx]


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
# it makes a future and signals its lock and condition, and each task handles its images as one
# stack (a few OpenCV / numpy calls per task, not per image), so a block of them per task; at
# least 4 tasks per call keep both threads busy
TASK = 16

T = TypeVar("T")
R = TypeVar("R")


def map_blocks(pool: ThreadPoolExecutor | None, fn: Callable[[list[T]], list[R]], items: list[T]) -> list[R]:
    """``fn(items)`` computed in blocks of :data:`TASK` items (fewer for short lists: at least 4
    blocks), on ``pool``'s threads when given; ``fn`` maps a list to a list of the same length.
    The results in order, the same as in one thread."""
    if not items:
        return []
    step = max(1, min(TASK, len(items) // 4))
    parts = [items[i:i + step] for i in range(0, len(items), step)]
    done = pool.map(fn, parts) if pool is not None and len(parts) > 1 else map(fn, parts)
    return [r for part in done for r in part]


class DecodedFrames:
    """Decoded frames of one camera, computed on demand (on ``pool``'s threads when given): per
    frame index the SSIM record of the grey image (:class:`Held`; the callers :meth:`drop` it once not needed) and
    the block seen in it. ``stop``: once set, the next :meth:`decode` raises
    :class:`concurrent.futures.CancelledError` (an abandoned analysis ends within one batch)."""

    def __init__(self, source: FrameSource, flag: int, pool: ThreadPoolExecutor | None = None,
                 stop: threading.Event | None = None) -> None:
        self.source, self.flag, self.pool, self.stop = source, flag, pool, stop
        self.grey: dict[int, Held] = {}
        self.block: dict[int, Block] = {}
        self._members: dict[int, set[int]] = {}  # id of a stack -> the frames still held in it
        self._dropped: set[int] = set()  # stacks that lost frames since the last decoding

    def _records(self, data: list[bytes]) -> list[tuple[Held, Block]]:
        return frame_records([decode_frame(d, self.flag) for d in data])

    def decode(self, idx: list[int]) -> None:
        """Decode the frames ``idx`` not held yet."""
        if self.stop is not None and self.stop.is_set():
            raise CancelledError(f"{self.source.r.path}: {self.source.camera}: video analysis cancelled")
        self._settle()
        todo = [int(i) for i in idx if int(i) not in self.grey]
        blobs = self.source.read(todo)  # only these frames' bytes are held, and only until decoded
        data = [blobs[i] for i in todo]
        del blobs
        res = map_blocks(self.pool, self._records, data)
        for i, (g, b) in zip(todo, res, strict=True):
            self._hold(i, g)
            self.block[i] = b

    def _hold(self, i: int, held: Held) -> None:
        self.grey[i] = held
        self._members.setdefault(id(held.stack), set()).add(i)

    def drop(self, i: int) -> None:
        """Let go of frame ``i``'s SSIM record (its block stays known)."""
        h = self.grey.pop(i, None)
        if h is not None:
            self._members[id(h.stack)].discard(i)
            self._dropped.add(id(h.stack))

    def _settle(self) -> None:
        """Frames still held in stacks at least half of whose frames were dropped are copied out
        into stacks of their own, so that a frame kept for later (coarse to fine) does not keep
        the rest of its block in memory; run before each decoding, so a batch's drops are done."""
        for key in self._dropped:
            rest = self._members[key]
            if rest and 2 * len(rest) > len(self.grey[next(iter(rest))].stack[0]):
                continue
            del self._members[key]
            for k in rest:
                hk = self.grey[k]
                self._hold(k, Held(tuple(x[hk.j:hk.j + 1].copy() for x in hk.stack), 0))  # type: ignore[arg-type]
        self._dropped.clear()

    def _ssim(self, pairs: list[tuple[int, int]]) -> list[float]:
        out = [0.0] * len(pairs)  # 0.0 when the two images differ in size
        # pairs grouped by the two stacks their frames sit in: one SSIM call per group
        groups: dict[tuple[int, int], tuple[Moments, Moments, list[int], list[int], list[int]]] = {}
        for k, (a, b) in enumerate(pairs):
            ha, hb = self.grey[a], self.grey[b]
            if ha.stack[0].shape[1:] == hb.stack[0].shape[1:]:
                g = groups.setdefault((id(ha.stack), id(hb.stack)), (ha.stack, hb.stack, [], [], []))
                g[2].append(ha.j)
                g[3].append(hb.j)
                g[4].append(k)
        for sa, sb, ja, jb, ks in groups.values():
            va = ssim_stack(tuple(_take(x, ja) for x in sa), tuple(_take(x, jb) for x in sb))  # type: ignore[arg-type]
            for k, v in zip(ks, va.tolist(), strict=True):
                out[k] = v
        return out

    def ssim_pairs(self, pairs: list[tuple[int, int]]) -> list[float]:
        """SSIM of each pair of decoded frames (by frame index; 0.0 when their shapes differ)."""
        return map_blocks(self.pool, self._ssim, pairs)


__all__ = ["REDUCE_FLAGS", "TASK", "DecodedFrames", "FrameSource", "Held", "VideoAnalysis", "auto_reduce", "decode_flag",
           "decode_frame", "frame_records", "grey_and_blocks", "jpeg_width", "map_blocks"]

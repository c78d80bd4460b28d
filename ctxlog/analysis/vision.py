"""Failure detection from video alone.

Two detectors, both on frames decoded at reduced size (libjpeg scaled decoding,
``cv2.IMREAD_REDUCED_COLOR_2/4/8`` chosen so the image is ~80 px wide) in a small thread pool
(OpenCV releases the GIL):

``ssim``
    Structural similarity between each analysed frame and the previous one, Gaussian-weighted as
    in Wang et al. 2004 (11x11 window, sigma 1.5, C1 = (0.01 L)^2, C2 = (0.03 L)^2, computed with
    ``cv2.GaussianBlur`` on float32 grey images). A failure is a sharp drop: the dissimilarity
    ``1 - SSIM`` has a robust z-score (median / MAD over the log itself) above ``ssim_z``.

``dtw``
    The red block is found by an HSV colour threshold and its largest contour; its centroid
    track (normalized image coordinates, plus a "visible" channel) is aligned by dynamic time
    warping to a fault-free reference track of the same task (``--reference`` log, or the
    reference stored in the model at learn time). The per-frame deviation along the warping path
    is compared with the largest deviation seen between fault-free demonstrations
    (``dtw_threshold``, learned); the excursion holding the largest deviation locates the
    failure (its onset is the failure time).

Frame times are capture times on the kinematics clock (ns), so failures map directly onto the
kinematic timeline. Confidences are in [0, 1].
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import numpy as np

from ..errors import InputError
from ..log import LogReader
from .worker import (
    can_fork_worker,
    end_split,
    reset_worker_pool,
    run_in_worker,
    start_split,
    worker_claims,
)

T = TypeVar("T")

# Coarse-to-fine SSIM: a gap between two coarse frames is analysed at full rate where the coarse
# pair's 1 - SSIM exceeds this fraction of the smallest value the detector flags. On the 14 sample
# videos (192x144 and the 640x480 re-render) one step's 1 - SSIM inside a gap reached at most
# 1.39 x the coarse pair's (median 0.97), so 0.6 leaves a factor 1.2 on top of that.
REFINE_RATIO = 0.6
VISION_MODES = ("full", "coarse")  # every (stride-th) frame; coarse to fine (analyse_video)

# How long the caller waits for the worker's part before presuming it stuck: this many times the
# caller's own share, and at least WORKER_WAIT_MIN_S
WORKER_WAIT_FACTOR = 20.0
WORKER_WAIT_MIN_S = 30.0

# First-pass positions the vision worker claims at a time (a few ms of work: the caller's take-over
# waits for at most one such block)
CLAIM_BLOCK = 4

REDUCE_FLAGS = {1: "IMREAD_COLOR", 2: "IMREAD_REDUCED_COLOR_2", 4: "IMREAD_REDUCED_COLOR_4",
                8: "IMREAD_REDUCED_COLOR_8"}


@dataclass
class Failure:
    """A failure seen in video: ``time_ns`` is its onset; ``peak_ns`` its strongest frame."""

    type: str
    method: str  # "ssim" | "dtw"
    time_ns: int
    end_ns: int
    peak_ns: int
    confidence: float
    score: float
    camera: str

    def metadata(self) -> dict[str, str]:
        return {"type": self.type, "method": self.method, "confidence": f"{self.confidence:.3f}",
                "score": f"{self.score:.4g}", "camera": self.camera, "peak_ns": str(self.peak_ns)}

    def message(self) -> str:
        return (f"{self.type} detected by {self.method} on {self.camera} "
                f"(score {self.score:.3g}, confidence {self.confidence:.2f})")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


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


# --------------------------------------------------------------------------------------------
# Frame processing


def _gauss(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(img, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)


def _moments(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(image, local mean, its square, local variance) of one image: the per-image half of SSIM,
    computed once per frame when a frame takes part in two pairs."""
    mu = _gauss(a)
    mu2 = mu * mu
    return a, mu, mu2, _gauss(a * a) - mu2


def _ssim_moments(ma: tuple[np.ndarray, ...], mb: tuple[np.ndarray, ...], data_range: float = 255.0) -> float:
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    a, mu_a, mu2_a, va = ma
    b, mu_b, mu2_b, vb = mb
    cov = _gauss(a * b) - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu2_a + mu2_b + c1) * (va + vb + c2)
    return float(np.mean(num / den))


def ssim(a: np.ndarray, b: np.ndarray, data_range: float = 255.0) -> float:
    """Mean Gaussian-weighted SSIM of two float32 grey images (Wang et al. 2004)."""
    return _ssim_moments(_moments(a), _moments(b), data_range)


def _process(data: bytes, flag: int) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Decode reduced, return (grey float32, (cx, cy, visible)) of the red block."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        return np.zeros((1, 1), np.float32), (np.nan, np.nan, 0.0)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, (0, 110, 60), (10, 255, 255)) | cv2.inRange(hsv, (170, 110, 60), (180, 255, 255))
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


def _jpeg_width(data: bytes) -> int | None:
    """Image width from a JPEG's frame header (SOFn), without decoding; None if not found."""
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


def track_frames(t_ns: np.ndarray, rate_hz: float = 10.0) -> np.ndarray:
    """Indices of the frames :func:`resample_track` reads at ``rate_hz`` (the first frame at or
    after each grid time), plus the first and the last frame: the coarse pass of ``mode="coarse"``."""
    n = len(t_ns)
    if n == 0:
        return np.zeros(0, np.int64)
    tt = np.arange(t_ns[0], t_ns[-1] + 1, int(1e9 / rate_hz))
    j = np.clip(np.searchsorted(t_ns, tt), 0, n - 1)
    return np.unique(np.r_[0, j, n - 1]).astype(np.int64)


class _FrameSource:
    """The JPEG bytes of one camera channel by frame index (frames numbered in time order), read
    as needed, so that only the frames being analysed are in memory (a 30-min 640x480 video
    holds ~2.7 GB of JPEG): by the message index (:meth:`LogReader.frames_at`), or, in a file
    whose indexes do not cover the channel, one time-window read per span of frames."""

    def __init__(self, reader: LogReader, camera: str) -> None:
        self.r, self.camera = reader, camera
        index = reader.message_index(camera)
        self._indexed = index is not None
        if index is not None:  # random access by the message index (the usual case)
            self.t = index[0]
            return
        self.t = np.asarray(reader.message_times(camera), np.int64)
        self._all: list[bytes] | None = None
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


class _Frames:
    """Decoded frames of one camera, computed on demand (on ``pool``'s threads when given): per
    frame index the SSIM moments of the grey image (dropped by the callers once not needed) and
    the block seen in it."""

    def __init__(self, source: _FrameSource, flag: int, pool: ThreadPoolExecutor | None) -> None:
        self.source, self.flag, self.pool = source, flag, pool
        self.grey: dict[int, tuple[np.ndarray, ...]] = {}  # _moments of the grey image
        self.block: dict[int, tuple[float, float, float]] = {}

    def _one(self, data: bytes) -> tuple[tuple[np.ndarray, ...], tuple[float, float, float]]:
        g, b = _process(data, self.flag)
        return _moments(g), b

    def decode(self, idx: list[int]) -> None:
        todo = [int(i) for i in idx if int(i) not in self.grey]
        blobs = self.source.read(todo)  # only these frames' bytes are held, and only until decoded
        data = [blobs[i] for i in todo]
        del blobs
        res = list(self.pool.map(self._one, data)) if self.pool is not None and len(todo) > 1 \
            else [self._one(d) for d in data]
        for i, (g, b) in zip(todo, res, strict=True):
            self.grey[i], self.block[i] = g, b

    def ssim_pairs(self, pairs: list[tuple[int, int]]) -> list[float]:
        def one(ab: tuple[int, int]) -> float:
            a, b = self.grey[ab[0]], self.grey[ab[1]]
            return _ssim_moments(a, b) if a[0].shape == b[0].shape else 0.0

        return list(self.pool.map(one, pairs)) if self.pool is not None and len(pairs) > 1 else [one(p) for p in pairs]


class _CoarsePass:
    """The first pass over the frames ``c`` (frame indices; every analysed frame in full mode,
    the block-track frames in coarse mode), run on contiguous ranges of positions: the SSIM of
    each pair ``c[p - 1], c[p]`` (``s[p - 1]``) and the block in each ``c[p]``.

    A part may start anywhere (``start``): its first pair reaches back to ``c[start - 1]``, which
    it decodes itself, so parts processed by different processes join without a gap. Decoded
    images are dropped once both their pairs are known, unless ``refine`` and the gap before or
    after them may be analysed at full rate later (:meth:`may_refine`, a superset of the final
    rule in :func:`_refine`; a part that does not start at 0 assumes the block unseen before it).
    The results never depend on what is kept: a frame missing later is decoded again.
    """

    def __init__(self, fr: _Frames, c: np.ndarray, floor: float, *, start: int = 0, refine: bool = True,
                 thresholds: tuple[float, float] | None = None) -> None:
        self.fr, self.c, self.floor, self.start, self.refine = fr, c, floor, start, refine
        self.thresholds = thresholds
        self._rule: tuple[int, float] = (0, floor)  # (pairs it was estimated from, speculative SSIM rule)
        self.s = np.full(max(len(c) - 1, 0), np.nan)
        self.next = start  # positions [start, next) are done
        self.seen: int | None = None  # the first position >= start showing the block
        self.undecided = start  # positions [undecided, next) still held, their keep decision pending
        self.fine: dict[int, np.ndarray] = {}  # gaps analysed at full rate during the pass

    def certain(self, k: int) -> bool:
        """The gap after position k is analysed at full rate whatever the rest of the video: the
        block is hidden at its end, or (in a part from the start) not seen up to k (the SSIM rule
        needs the whole video's statistics and waits for :func:`_refine`)."""
        c = self.c
        if not (self.refine and k + 1 < len(c) and c[k + 1] - c[k] > 1):
            return False
        return not self._visible(k + 1) or (self.start == 0 and (self.seen is None or self.seen > k))

    def _visible(self, q: int) -> bool:
        return self.fr.block[int(self.c[q])][2] > 0

    def may_refine(self, k: int) -> bool:
        """The gap after position k may be analysed at full rate (needs ``s[k]``)."""
        c = self.c
        if not (self.refine and k >= 0 and k + 1 < len(c) and c[k + 1] - c[k] > 1):
            return False
        unseen = self.seen is None or self.seen > k
        return bool(1.0 - self.s[k] > self.floor or not self._visible(k + 1) or unseen)

    def speculate(self, k: int) -> bool:
        """Analyse the gap after position k at full rate now, on a guess: its coarse ``1 - SSIM``
        exceeds 0.8 times the SSIM rule of :func:`_refine` estimated from this part's pairs so far
        (the floor while fewer than 16 are known). A wrong guess costs time only: :func:`_refine`
        decides on the whole video, uses what was done and does what is missing."""
        c = self.c
        if not (self.refine and self.thresholds is not None and k + 1 < len(c) and c[k + 1] - c[k] > 1):
            return False
        d = 1.0 - self.s[k]
        if not d > self.floor:
            return False
        n_known = self.next - max(self.start, 1)  # pairs known in this part
        if n_known >= 16 and n_known >= 1.25 * self._rule[0]:  # re-estimated as the part grows
            dc = 1.0 - self.s[max(self.start, 1) - 1:self.next - 1]
            med = float(np.median(dc))
            mad = max(float(np.median(np.abs(dc - med))) * 1.4826, 1e-4)
            self._rule = (n_known, REFINE_RATIO * max(self.thresholds[1], med + self.thresholds[0] * mad))
        return bool(n_known < 16 or d > 0.8 * self._rule[1])

    def run(self, a: int, b: int) -> None:
        """Positions ``[a, b)``, right after the ones done (``a == next``)."""
        if a != self.next or b <= a:
            raise ValueError(f"positions [{a}, {b}) do not continue [{self.start}, {self.next})")
        c, fr = self.c, self.fr
        lo = max(a - 1, 0)
        fr.decode(c[lo:b].tolist())  # c[a - 1] is held from the previous run, or decoded here
        first = max(a, 1)
        self.s[first - 1:b - 1] = fr.ssim_pairs([(int(c[p - 1]), int(c[p])) for p in range(first, b)])
        if self.seen is None:
            vis = [q for q in range(a, b) if self._visible(q)]
            self.seen = vis[0] if vis else None
        self.next = b
        if self.refine:  # the gaps known (or guessed) to need full rate, while their ends are decoded
            self.fine.update(_fine_gaps(fr, c, [k for k in range(max(a - 1, 0), b - 1)
                                                if self.certain(k) or self.speculate(k)]))
        if a > 0 and a == self.start and not (self.refine and self.may_refine(a - 1)):
            fr.grey.pop(int(c[a - 1]), None)  # a part's reach-back frame: the previous part decides on it
        last = b if b == len(c) else b - 1  # the last position's decision waits for its next pair
        for j in range(self.undecided, last):
            if not (self.may_refine(j - 1) or self.may_refine(j)):
                fr.grey.pop(int(c[j]), None)
        self.undecided = last

    def run_all(self, block: int = 256) -> None:
        """Every remaining position, ``block`` at a time (memory stays bounded on long videos)."""
        while self.next < len(self.c):
            self.run(self.next, min(self.next + block, len(self.c)))


def analyse_video(path: str, camera: str, *, reduce: int | None = None, stride: int = 1, threads: int = 2,
                  mode: str = "full", rate_hz: float = 10.0,
                  ssim_thresholds: tuple[float, float] | None = None) -> VideoAnalysis:
    """SSIM series and block track of one camera channel.

    ``mode="full"``: every ``stride``-th frame. ``mode="coarse"`` (coarse to fine): first the
    frames the 10 Hz block track reads (:func:`track_frames`, so the DTW detector sees exactly
    the full-rate track), with SSIM between consecutive coarse frames; then every frame of a gap
    between two coarse frames is analysed too where (i) the later coarse frame does not show the
    block (so the held centroid is the one the full-rate track holds) or precedes the first
    coarse frame that shows it, or (ii) given ``ssim_thresholds = (z_threshold, min_drop)`` of
    :func:`ssim_failures`, the coarse dissimilarity ``1 - SSIM`` exceeds ``REFINE_RATIO`` times
    the smallest dissimilarity that detector would flag (a possible sudden scene change, located
    at full rate). ``frame_index``
    records which frames were analysed; ``ssim_baseline`` keeps the coarse dissimilarities, the
    baseline of the SSIM detector's robust z in this mode.

    ``reduce`` None picks the libjpeg reduction that keeps the analysed image about 80 px wide
    (640x480 -> 1/8, 192x144 -> 1/2), so thresholds learned on one resolution carry over.
    """
    return VideoJob(path, camera, reduce=reduce, stride=stride, mode=mode, rate_hz=rate_hz,
                    ssim_thresholds=ssim_thresholds, worker=False).result(threads=threads)


def _plan(src: _FrameSource, mode: str, stride: int, rate_hz: float, thresholds: tuple[float, float] | None,
          reduce: int | None) -> tuple[np.ndarray, float, int]:
    """(first-pass frames, refinement floor, imdecode flag) of one analysis."""
    import cv2

    total = len(src)
    if reduce is None:
        data = src.read([0])[0] if total else b""
        width = _jpeg_width(data)
        if width is None and data:  # not a baseline / progressive JPEG header: decode it
            first = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
            width = first.shape[1] if first is not None else None
        reduce = auto_reduce(width) if width is not None else 4
    flag = getattr(cv2, REDUCE_FLAGS.get(reduce, "IMREAD_REDUCED_COLOR_4"))
    # the gap after coarse frame k is analysed at full rate when the block is hidden at c[k + 1] or
    # not seen yet, or when the coarse 1 - SSIM could hide a step the SSIM detector flags (>= floor)
    floor = REFINE_RATIO * thresholds[1] if mode == "coarse" and thresholds is not None else np.inf
    return _first_pass_frames(src.t, mode, stride, rate_hz), floor, flag


def _first_pass_frames(t_ns: np.ndarray, mode: str, stride: int, rate_hz: float) -> np.ndarray:
    """Indices of the frames the first pass analyses: every ``stride``-th (full) or the block
    track's (coarse, :func:`track_frames`)."""
    if mode == "full":
        return np.arange(0, len(t_ns), max(1, stride), dtype=np.int64)
    return track_frames(t_ns, rate_hz)


@dataclass
class _Part:
    """What the worker's share of a first pass hands back: positions ``[0, stop)`` done, their
    pair SSIMs ``s[: stop - 1]``, the blocks of the frames it decoded and the gaps it analysed
    at full rate. No images: a gap left to :func:`_refine` decodes its ends again."""

    stop: int
    s: np.ndarray
    block: dict[int, tuple[float, float, float]]
    fine: dict[int, np.ndarray]


def _blocks(a: int, b: int, block: int = 256) -> Iterator[tuple[int, int]]:
    return ((s, min(s + block, b)) for s in range(a, b, block))


def _head(fr: _Frames, c: np.ndarray, floor: float, mode: str, thresholds: tuple[float, float] | None,
          ranges: Iterable[tuple[int, int]]) -> _Part:
    """The first pass over the leading positions ``ranges`` (contiguous from 0)."""
    cp = _CoarsePass(fr, c, floor, refine=mode == "coarse", thresholds=thresholds)
    for a, b in ranges:
        cp.run(a, b)
    return _Part(cp.next, cp.s[: max(cp.next - 1, 0)], dict(fr.block), cp.fine)


def _first_pass_job(path: str, camera: str, mode: str, stride: int, rate_hz: float,
                    thresholds: tuple[float, float] | None, reduce: int | None, *, job: int,
                    block: int = CLAIM_BLOCK) -> _Part:
    """In the vision worker: the first pass's positions claimed from the front of ``job``
    (:class:`ctxlog.analysis.worker.Claims`), ``block`` at a time, until the caller's share."""
    claims = worker_claims()
    if claims is None:
        raise RuntimeError("the first-pass job runs in the vision worker only")
    with LogReader(path) as r:
        src = _FrameSource(r, camera)
        c, floor, flag = _plan(src, mode, stride, rate_hz, thresholds, reduce)
        return _head(_Frames(src, flag, None), c, floor, mode, thresholds, iter(lambda: claims.claim(job, block), None))


def _analyse_parts(src: _FrameSource, camera: str, plan: tuple[np.ndarray, float, int], mode: str,
                   thresholds: tuple[float, float] | None, start: int, head: Callable[[], _Part | None],
                   pool: ThreadPoolExecutor | None, steal: Callable[[], int] | None = None) -> VideoAnalysis:
    """The analysis from position ``start`` on, done here, joined with the positions before it
    (``head()``: the worker's part, or None to do them here too), then the refinement (with
    ``pool``). ``steal`` (with a worker): once this process's share is done, take half of what
    the worker has still not reached (the new first position; unchanged: nothing taken), and go
    on until nothing is left to take (so a worker slowed by the machine's load is helped out)."""
    c, floor, flag = plan
    fr = _Frames(src, flag, None if steal is not None else pool)  # one thread beside the worker
    refine = mode == "coarse"
    s = np.full(max(len(c) - 1, 0), np.nan)
    fine: dict[int, np.ndarray] = {}
    stop = len(c)
    while True:
        cp = _CoarsePass(fr, c, floor, start=start, refine=refine, thresholds=thresholds)
        for ab in _blocks(start, stop):
            cp.run(*ab)
        s[max(start, 1) - 1:stop - 1] = cp.s[max(start, 1) - 1:stop - 1]
        fine.update(cp.fine)
        nxt = steal() if steal is not None and start > 0 else start
        if nxt >= start:
            break
        start, stop = nxt, start
    if start > 0:
        part = head()
        if part is None:  # the worker died: its share is done here
            fr.pool = pool
            part = _head(fr, c, floor, mode, thresholds, _blocks(0, start))
        if part.stop != start:
            raise RuntimeError(f"{src.r.path}: {camera}: the vision worker stopped at position {part.stop}, "
                               f"this process began at {start}")
        s[: max(start - 1, 0)] = part.s
        fr.block.update(part.block)
        fine.update(part.fine)
    fr.pool = pool  # the worker is done: both cores for the refinement
    if mode == "full":
        idx, ss, baseline = c, (np.r_[1.0, s] if len(c) else np.zeros(0)), None
    else:
        idx, ss, baseline = _refine(fr, c, s, thresholds, done=fine)
    block = np.array([fr.block[int(i)] for i in idx], float).reshape(-1, 3)
    return VideoAnalysis(camera, src.t[idx], ss, _fill(block), len(src), idx, baseline, mode)


class VideoJob:
    """One camera's analysis (:func:`analyse_video`), optionally shared with the vision worker.

    With ``worker=True`` the worker starts on the first pass at once, from the front; the
    caller goes on with its own work and calls :meth:`result`, which takes half of what the
    worker has not reached yet from the back (:meth:`ctxlog.analysis.worker.Claims.take_tail`),
    joins the two parts and runs the refinement here. The analysis equals the serial one
    whatever the split: each SSIM and block comes from the same decoded frames."""

    def __init__(self, path: str, camera: str, *, reduce: int | None = None, stride: int = 1, mode: str = "full",
                 rate_hz: float = 10.0, ssim_thresholds: tuple[float, float] | None = None,
                 worker: bool = True) -> None:
        if mode not in VISION_MODES:
            raise ValueError(f"vision mode must be 'full' or 'coarse', got {mode!r}")
        self.path, self.camera, self.mode = path, camera, mode
        self.args = (mode, stride, rate_hz, ssim_thresholds, reduce)
        self.split = None
        if worker:
            with LogReader(path) as r:
                n = len(_first_pass_frames(_FrameSource(r, camera).t, mode, stride, rate_hz))
            self.split = start_split(_first_pass_job, n, path, camera, *self.args)
        self.worker_positions: int | None = None  # first-pass positions the worker did (None: no worker)

    def cancel(self) -> None:
        """Abandon the job (the caller failed before asking for the result): the worker stops
        after its block in flight and the split slot is free again."""
        split, self.split = self.split, None
        if split is not None:
            split.claims.stop(split.job)
            end_split()

    def result(self, threads: int = 2) -> VideoAnalysis:
        """The analysis (waits for the worker's part)."""
        from concurrent.futures import TimeoutError as FutureTimeout
        from concurrent.futures.process import BrokenProcessPool

        split, self.split = self.split, None
        start = 0
        try:
            with LogReader(self.path) as r:  # open while the frames are read
                src = _FrameSource(r, self.camera)
                plan = _plan(src, *self.args)
                t_own = time.perf_counter()

                def take() -> int:
                    assert split is not None
                    # the worker's block in flight and the hand-over (~1 ms) count as its work
                    return split.claims.take_tail(split.job, min_items=4, worker_lead=CLAIM_BLOCK + 2)

                if split is not None:
                    start = take()
                    if start < 0:  # the claim lock is stuck: the worker died holding it
                        reset_worker_pool(split.pool, terminate=True)
                        start = 0

                def head() -> _Part | None:
                    assert split is not None
                    # a worker that stops answering (deadlocked, stopped) must not hang the caller:
                    # it gets ample time for its share, then it is replaced and the share done here
                    waited = max(WORKER_WAIT_MIN_S, WORKER_WAIT_FACTOR * (time.perf_counter() - t_own))
                    try:
                        part = split.future.result(timeout=waited)
                    except BrokenProcessPool:  # the worker died: its share is done here
                        reset_worker_pool(split.pool)
                        return None
                    except FutureTimeout:
                        split.claims.stop(split.job)
                        reset_worker_pool(split.pool, terminate=True)
                        return None
                    self.worker_positions = part.stop
                    return part

                def steal() -> int:
                    got = take()
                    return got if got >= 0 else len(plan[0])  # a stuck lock: take nothing more

                pool = ThreadPoolExecutor(max_workers=threads) if threads > 1 else None
                try:
                    return _analyse_parts(src, self.camera, plan, self.mode, self.args[3], start, head, pool,
                                          steal if split is not None and start > 0 else None)
                finally:
                    if pool is not None:
                        pool.shutdown()
        finally:
            if split is not None:
                split.claims.stop(split.job)  # nothing more for the worker (harmless once it is done)
                fut = split.future
                if start == 0:  # the worker's part (nothing) is not needed
                    fut.cancel()
                if fut.done() and not fut.cancelled() and isinstance(fut.exception(), BrokenProcessPool):
                    reset_worker_pool(split.pool)  # a dead worker noticed without waiting for it
                end_split()


def _fine_gaps(fr: _Frames, c: np.ndarray, gaps: list[int], block: int = 256) -> dict[int, np.ndarray]:
    """SSIM chains at full rate through the gaps ``c[k] .. c[k + 1]`` (k in ``gaps``), their frames
    decoded and paired in batches of about ``block`` frames; the gaps' inner images are dropped
    (the coarse frames stay: a neighbouring gap may need them)."""
    out: dict[int, np.ndarray] = {}
    q = 0
    while q < len(gaps):
        batch: list[int] = []
        n = 0
        while q < len(gaps) and (not batch or n < block):
            batch.append(gaps[q])
            n += int(c[gaps[q] + 1] - c[gaps[q]])
            q += 1
        frames = [list(range(int(c[k]), int(c[k + 1]) + 1)) for k in batch]
        fr.decode([i for g in frames for i in g])
        vals = fr.ssim_pairs([p for g in frames for p in itertools.pairwise(g)])
        pos = 0
        for k, g in zip(batch, frames, strict=True):
            out[k] = np.asarray(vals[pos:pos + len(g) - 1], float)
            pos += len(g) - 1
            for i in g[1:-1]:
                fr.grey.pop(i, None)
    return out


def _refine(fr: _Frames, c: np.ndarray, coarse: np.ndarray, thresholds: tuple[float, float] | None,
            block: int = 256, done: dict[int, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The coarse-to-fine second pass: the gaps to analyse at full rate, given the coarse
    SSIMs of the whole video; returns (analysed frames, SSIM series, coarse dissimilarities).
    ``done``: gaps the first pass already analysed at full rate (their chains)."""
    if len(c) == 0:
        return c, np.zeros(0), np.zeros(0)
    dc = 1.0 - coarse
    vis = np.array([fr.block[int(i)][2] > 0 for i in c])
    need = ~vis[1:]  # the later frame hides the block: the full-rate track holds a frame in the gap
    if vis.any():
        need[: int(np.argmax(vis))] = True  # up to the first coarse frame showing it: the first sighting
    else:
        need[:] = True
    if thresholds is not None and len(dc):
        # the detector flags d > min_drop with (d - median) / (1.4826 MAD) > z over the coarse baseline
        med = float(np.median(dc))
        mad = max(float(np.median(np.abs(dc - med))) * 1.4826, 1e-4)
        need |= dc > REFINE_RATIO * max(thresholds[1], med + thresholds[0] * mad)
    need &= np.diff(c) > 1
    gaps = np.flatnonzero(need).tolist()
    done = done or {}
    fine = {k: done[k] for k in gaps if k in done}
    fine.update(_fine_gaps(fr, c, [k for k in gaps if k not in done], block))
    extra = [i for k in gaps for i in range(int(c[k]) + 1, int(c[k + 1]))]
    idx = np.unique(np.r_[c, np.asarray(extra, np.int64)]).astype(np.int64)
    ss = [1.0]
    for k in range(len(c) - 1):
        ss += fine[k].tolist() if k in fine else [float(coarse[k])]
    return idx, np.asarray(ss, float), dc


def analyse_video_async(path: str, camera: str, **kw: object) -> Future[VideoAnalysis]:
    """:func:`analyse_video` in a worker process (one decoding thread there): see
    :func:`run_in_worker`."""
    kw.setdefault("threads", 1)
    return run_in_worker(analyse_video, path, camera, **kw)


def _fill(block: np.ndarray) -> np.ndarray:
    """Hold the last seen centroid where the block is not visible (first seen before that)."""
    out = block.copy()
    for c in (0, 1):
        v = out[:, c]
        ok = np.isfinite(v)
        if not ok.any():
            out[:, c] = 0.5
            continue
        idx = np.where(ok, np.arange(len(v)), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.flatnonzero(ok)[0])
        idx[:first] = first
        out[:, c] = v[idx]
    return out


# --------------------------------------------------------------------------------------------
# Detectors


def robust_z(x: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """(x - median) / (1.4826 MAD), median and MAD of ``ref`` (default: of ``x`` itself)."""
    r = x if ref is None or len(ref) == 0 else ref
    med = np.median(r)
    mad = np.median(np.abs(r - med)) * 1.4826
    return (x - med) / max(mad, 1e-4)


def ssim_peak(va: VideoAnalysis) -> tuple[float, float]:
    """(largest robust z, largest 1 - SSIM) of a video: the fault-free reference values."""
    if len(va.ssim) < 10:
        return 0.0, 0.0
    d = 1.0 - va.ssim[1:]
    return float(robust_z(d).max()), float(d.max())


def ssim_failures(va: VideoAnalysis, *, z_threshold: float = 12.0, min_drop: float = 0.05,
                  merge_s: float = 1.0) -> list[Failure]:
    """Sharp SSIM drops against the log's own baseline: robust z of ``1 - SSIM`` above
    ``z_threshold`` and ``1 - SSIM`` above ``min_drop`` (both learned from fault-free videos
    by ``ctxlog learn``: 1.1 x the largest values seen there).

    Coarse-to-fine analyses (``va.mode == "coarse"``): the median / MAD are those of the coarse
    pairs' dissimilarities (``va.ssim_baseline``, frames ~0.1 s apart), and only SSIMs between
    consecutive video frames (the refined gaps) can flag a failure."""
    if len(va.ssim) < 10:
        return []
    d = 1.0 - va.ssim
    coarse = va.mode == "coarse"
    z = robust_z(d, va.ssim_baseline if coarse else None)
    hit = (z > z_threshold) & (d > min_drop)
    if coarse:
        hit &= va.consecutive
    hit[0] = False
    out: list[Failure] = []
    idx = np.flatnonzero(hit)
    if len(idx) == 0:
        return out
    groups = np.split(idx, np.flatnonzero(np.diff(va.t_ns[idx]) > merge_s * 1e9) + 1)
    for g in groups:
        k = g[np.argmax(z[g])]
        conf = float(1 - np.exp(-5 * (z[k] - z_threshold) / z_threshold - 0.7))
        out.append(Failure("sudden-scene-change", "ssim", int(va.t_ns[g[0] - 1] if g[0] > 0 else va.t_ns[g[0]]),
                           int(va.t_ns[g[-1]]), int(va.t_ns[k]), float(np.clip(conf, 0, 1)), float(z[k]),
                           va.camera))
    return out


def resample_track(va: VideoAnalysis, rate_hz: float = 10.0) -> np.ndarray:
    """Block track at ``rate_hz`` (nearest frame), columns cx, cy, visible."""
    if len(va.t_ns) == 0:
        return np.zeros((0, 3))
    tt = np.arange(va.t_ns[0], va.t_ns[-1] + 1, int(1e9 / rate_hz))
    j = np.clip(np.searchsorted(va.t_ns, tt), 0, len(va.t_ns) - 1)
    return va.block[j]


def dtw_path(a: np.ndarray, b: np.ndarray, block: int = 1024) -> np.ndarray:
    """DTW warping path between tracks a [n, d] and b [m, d] (Euclidean), as int[k, 2].

    The accumulated cost D[i, j] (i = 0..n, j = 0..m, D[0, 0] = 0, the rest of row and column 0
    infinite) is stored by anti-diagonal: row s holds the cells i + j = s by i - max(0, s - m),
    so each step of the recursion is a few numpy slices (the local costs of a diagonal are a
    strided view of the cost matrix); memory is that of the dense matrices, the cost matrix
    computed ``block`` rows at a time. Ties in the backtrack go to the diagonal, then to a step
    in ``a``: the textbook path.
    """
    n, m = len(a), len(b)
    if n == 0 or m == 0:
        return np.zeros((0, 2), np.int64)
    C = np.empty((n, m))
    for r in range(0, n, block):
        C[r:r + block] = np.sqrt(((a[r:r + block, None, :] - b[None, :, :]) ** 2).sum(axis=2))
    F = C[:, ::-1]  # anti-diagonals of C are diagonals of F
    S, W = n + m + 1, min(n, m) + 1
    fl = np.maximum(np.arange(S) - m, 0).tolist()  # the i of each diagonal's first stored cell
    Ds = np.full((S, W), np.inf)
    Ds[0, 0] = 0.0
    for s in range(2, S):
        lo, hi = max(1, s - m), min(n, s - 1)  # the inner cells (i, s - i), i = lo..hi
        f0, f1, f2 = fl[s], fl[s - 1], fl[s - 2]
        # D[i - 1, j] and D[i, j - 1] lie on diagonal s - 1, D[i - 1, j - 1] on s - 2;
        # C[i - 1, j - 1] for i = lo..hi is F's diagonal at offset m + 1 - s
        up = Ds[s - 1, lo - 1 - f1:hi - f1]
        left = Ds[s - 1, lo - f1:hi - f1 + 1]
        diag = Ds[s - 2, lo - 1 - f2:hi - f2]
        Ds[s, lo - f0:hi - f0 + 1] = F.diagonal(m + 1 - s) + np.minimum(np.minimum(up, left), diag)
    path = []
    i, j = n, m
    item = Ds.item
    while i > 0 and j > 0:
        path.append((i - 1, j - 1))
        sd, su = i + j - 2, i + j - 1
        d0 = item(sd, i - 1 - fl[sd])  # D[i - 1, j - 1]
        d1 = item(su, i - 1 - fl[su])  # D[i - 1, j]
        d2 = item(su, i - fl[su])  # D[i, j - 1]
        if d0 != d0 or d1 != d1 or d2 != d2:  # NaN costs: numpy's argmin rule
            c = int(np.argmin((d0, d1, d2)))
        else:
            c = 0 if d0 <= d1 and d0 <= d2 else 1 if d1 <= d2 else 2
        if c == 0:
            i, j = i - 1, j - 1
        elif c == 1:
            i -= 1
        else:
            j -= 1
    return np.array(path[::-1], np.int64)


def dtw_deviation(track: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per point of ``track``: the smallest distance to the reference points DTW matched it to."""
    if len(track) == 0 or len(reference) == 0:
        return np.zeros(len(track))
    p = dtw_path(track, reference)
    d = np.sqrt(((track[p[:, 0]] - reference[p[:, 1]]) ** 2).sum(axis=1))
    dev = np.full(len(track), np.inf)
    np.minimum.at(dev, p[:, 0], d)
    return dev


def dtw_failures(va: VideoAnalysis, reference: np.ndarray, threshold: float, *, rate_hz: float = 10.0,
                 ) -> tuple[list[Failure], np.ndarray]:
    """Block-trajectory deviation from the reference; returns (failures, deviation per point)."""
    tr = resample_track(va, rate_hz)
    dev = dtw_deviation(tr, np.asarray(reference, float))
    if len(dev) == 0 or threshold <= 0:
        return [], dev
    k = int(np.argmax(dev))
    if dev[k] <= threshold:
        return [], dev
    a = k
    while a > 0 and dev[a - 1] > 0.5 * threshold:
        a -= 1
    e = k
    while e + 1 < len(dev) and dev[e + 1] > 0.5 * threshold:
        e += 1
    t0 = int(va.t_ns[0])
    step = int(1e9 / rate_hz)
    ratio = float(dev[k] / threshold)
    conf = float(np.clip(1 - np.exp(-(ratio - 1) * 1.5 - 0.5), 0, 1))
    return [Failure("block-trajectory-deviation", "dtw", t0 + a * step, t0 + e * step, t0 + k * step,
                    conf, ratio, va.camera)], dev


def medoid_reference(tracks: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """The demonstration track closest (DTW) to the others, and the largest per-point deviation
    of any other demonstration from it (the fault-free threshold)."""
    if not tracks:
        return np.zeros((0, 3)), 0.0
    if len(tracks) == 1:
        return tracks[0], 0.0
    n = len(tracks)
    cost = np.zeros((n, n))
    devs: dict[tuple[int, int], float] = {}
    for i in range(n):
        for j in range(n):
            if i != j:
                d = dtw_deviation(tracks[j], tracks[i])
                devs[(i, j)] = float(d.max()) if len(d) else 0.0
                cost[i, j] = float(np.mean(d)) if len(d) else 0.0
    best = int(np.argmin(cost.sum(axis=1)))
    thr = max(devs[(best, j)] for j in range(n) if j != best)
    return tracks[best], thr


__all__ = [
    "VISION_MODES",
    "Failure",
    "VideoAnalysis",
    "analyse_video",
    "analyse_video_async",
    "auto_reduce",
    "can_fork_worker",
    "dtw_deviation",
    "dtw_failures",
    "dtw_path",
    "medoid_reference",
    "resample_track",
    "reset_worker_pool",
    "robust_z",
    "run_in_worker",
    "ssim",
    "ssim_failures",
    "ssim_peak",
    "track_frames",
]

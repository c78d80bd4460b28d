"""The coarse plan and the analysis of one camera channel (:func:`analyse_video`).

``mode="full"`` analyses every ``stride``-th frame: the SSIM of each frame with the previous
analysed one, and the block in each. ``mode="coarse"`` (coarse to fine) first analyses only the
frames the 10 Hz block track reads (:func:`~.track.track_frames`), then every frame of the gaps
between them where the result could differ from the full-rate one (see :func:`analyse_video`).

:class:`VideoJob` runs :func:`analyse_video` on a thread of its own beside the caller's work
(the kinematic pipeline): one ``concurrent.futures`` future. OpenCV releases the GIL while it
decodes and blurs, so the two share the cores.
"""

from __future__ import annotations

import itertools
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from ...log import LogReader
from .frames import DecodedFrames, FrameSource, VideoAnalysis, decode_flag
from .track import fill_held, track_frames

# Coarse-to-fine SSIM: a gap between two coarse frames is analysed at full rate where the coarse
# pair's 1 - SSIM exceeds this fraction of the smallest value the detector flags. On the 14 sample
# videos (192x144 and the 640x480 re-render) one step's 1 - SSIM inside a gap reached at most
# 1.39 x the coarse pair's (median 0.97), so 0.6 leaves a factor 1.2 on top of that.
REFINE_RATIO = 0.6
VISION_MODES = ("full", "coarse")  # every (stride-th) frame; coarse to fine (analyse_video)

# Frames decoded per batch: memory stays bounded on long videos, and a cancelled analysis stops
# within one batch
BATCH = 256


def first_pass_frames(t_ns: np.ndarray, mode: str, stride: int = 1, rate_hz: float = 10.0) -> np.ndarray:
    """Indices of the frames the first pass analyses: every ``stride``-th (``mode="full"``) or the
    block track's at ``rate_hz`` (``"coarse"``, :func:`~.track.track_frames`)."""
    if mode == "full":
        return np.arange(0, len(t_ns), max(1, stride), dtype=np.int64)
    return track_frames(t_ns, rate_hz)


class _FirstPass:
    """The first pass over the frames ``c`` (frame indices, in order), a batch of positions at a
    time: the SSIM of each pair ``c[p - 1], c[p]`` (``s[p - 1]``) and the block in each ``c[p]``.

    With ``refine`` (coarse to fine), the gaps after a position are analysed at full rate during
    the pass, while their ends are decoded, where that is certain (:meth:`certain`) or likely
    (:meth:`speculate`); decoded images are dropped once both their pairs are known unless the
    gap before or after them may be analysed at full rate later (:meth:`may_refine`, a superset
    of the final rule in :func:`_refine`). What is done early or kept changes only the time:
    :func:`_refine` decides on the whole video and decodes again whatever it misses.
    """

    def __init__(self, fr: DecodedFrames, c: np.ndarray, floor: float, *, refine: bool,
                 thresholds: tuple[float, float] | None) -> None:
        self.fr, self.c, self.floor, self.refine, self.thresholds = fr, c, floor, refine, thresholds
        self._rule: tuple[int, float] = (0, floor)  # (pairs it was estimated from, speculative SSIM rule)
        self.s = np.full(max(len(c) - 1, 0), np.nan)
        self.next = 0  # positions [0, next) are done
        self.seen: int | None = None  # the first position showing the block
        self.undecided = 0  # positions [undecided, next) still held, their keep decision pending
        self.fine: dict[int, np.ndarray] = {}  # gaps analysed at full rate during the pass

    def _gap(self, k: int) -> bool:
        c = self.c
        return self.refine and k >= 0 and k + 1 < len(c) and c[k + 1] - c[k] > 1

    def _visible(self, q: int) -> bool:
        return self.fr.block[int(self.c[q])][2] > 0

    def _unseen(self, k: int) -> bool:
        return self.seen is None or self.seen > k

    def certain(self, k: int) -> bool:
        """The gap after position k is analysed at full rate whatever the rest of the video: the
        block is hidden at its end, or not seen up to k (the SSIM rule needs the whole video's
        statistics and waits for :func:`_refine`)."""
        return self._gap(k) and (not self._visible(k + 1) or self._unseen(k))

    def may_refine(self, k: int) -> bool:
        """The gap after position k may be analysed at full rate (needs ``s[k]``)."""
        return self._gap(k) and bool(1.0 - self.s[k] > self.floor or not self._visible(k + 1) or self._unseen(k))

    def speculate(self, k: int) -> bool:
        """Analyse the gap after position k at full rate now, on a guess: its coarse ``1 - SSIM``
        exceeds 0.8 times the SSIM rule of :func:`_refine` estimated from the pairs so far (the
        floor while fewer than 16 are known)."""
        if self.thresholds is None or not self._gap(k):
            return False
        d = 1.0 - self.s[k]
        if not d > self.floor:
            return False
        n_known = self.next - 1  # pairs known so far
        if n_known >= 16 and n_known >= 1.25 * self._rule[0]:  # re-estimated as the pass goes on
            dc = 1.0 - self.s[:n_known]
            med = float(np.median(dc))
            mad = max(float(np.median(np.abs(dc - med))) * 1.4826, 1e-4)
            self._rule = (n_known, REFINE_RATIO * max(self.thresholds[1], med + self.thresholds[0] * mad))
        return bool(n_known < 16 or d > 0.8 * self._rule[1])

    def run(self, a: int, b: int) -> None:
        """Positions ``[a, b)``, right after the ones done (``a == next``)."""
        if a != self.next or b <= a:
            raise ValueError(f"positions [{a}, {b}) do not continue [0, {self.next})")
        c, fr = self.c, self.fr
        fr.decode(c[max(a - 1, 0):b].tolist())  # c[a - 1] is held from the previous batch
        first = max(a, 1)
        self.s[first - 1:b - 1] = fr.ssim_pairs([(int(c[p - 1]), int(c[p])) for p in range(first, b)])
        if self.seen is None:
            vis = [q for q in range(a, b) if self._visible(q)]
            self.seen = vis[0] if vis else None
        self.next = b
        if self.refine:  # the gaps known (or guessed) to need full rate, while their ends are decoded
            self.fine.update(_fine_gaps(fr, c, [k for k in range(max(a - 1, 0), b - 1)
                                                if self.certain(k) or self.speculate(k)]))
        last = b if b == len(c) else b - 1  # the last position's decision waits for its next pair
        for j in range(self.undecided, last):
            if not (self.may_refine(j - 1) or self.may_refine(j)):
                fr.drop(int(c[j]))
        self.undecided = last

    def run_all(self, batch: int | None = None) -> None:
        """Every position, ``batch`` (default :data:`BATCH`) at a time."""
        batch = batch or BATCH
        while self.next < len(self.c):
            self.run(self.next, min(self.next + batch, len(self.c)))


def _fine_gaps(fr: DecodedFrames, c: np.ndarray, gaps: list[int], block: int = 256) -> dict[int, np.ndarray]:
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
                fr.drop(i)
    return out


def _refine(fr: DecodedFrames, c: np.ndarray, coarse: np.ndarray, thresholds: tuple[float, float] | None,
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


def analyse_video(path: str, camera: str, *, reduce: int | None = None, stride: int = 1, threads: int = 2,
                  mode: str = "full", rate_hz: float = 10.0, ssim_thresholds: tuple[float, float] | None = None,
                  stop: threading.Event | None = None) -> VideoAnalysis:
    """SSIM series and block track of one camera channel.

    ``mode="full"``: every ``stride``-th frame. ``mode="coarse"`` (coarse to fine): first the
    frames the 10 Hz block track reads (:func:`~.track.track_frames`, so the DTW detector sees
    exactly the full-rate track), with SSIM between consecutive coarse frames; then every frame
    of a gap between two coarse frames is analysed too where (i) the later coarse frame does not
    show the block (so the held centroid is the one the full-rate track holds) or precedes the
    first coarse frame that shows it, or (ii) given ``ssim_thresholds = (z_threshold, min_drop)``
    of :func:`~.detectors.ssim_failures`, the coarse dissimilarity ``1 - SSIM`` exceeds
    ``REFINE_RATIO`` times the smallest dissimilarity that detector would flag (a possible
    sudden scene change, located at full rate). ``frame_index`` records which frames were
    analysed; ``ssim_baseline`` keeps the coarse dissimilarities, the baseline of the SSIM
    detector's robust z in this mode.

    ``reduce`` None picks the libjpeg reduction that keeps the analysed image about 80 px wide
    (640x480 -> 1/8, 192x144 -> 1/2), so thresholds learned on one resolution carry over.
    ``threads``: decoding threads (1: all in the calling thread); the result does not depend on
    it. ``stop``: once set, the analysis raises :class:`concurrent.futures.CancelledError` at
    its next batch of frames.
    """
    if mode not in VISION_MODES:
        raise ValueError(f"vision mode must be 'full' or 'coarse', got {mode!r}")
    pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="ctxlog-decode") if threads > 1 else None
    try:
        with LogReader(path) as r:  # open while the frames are read
            src = FrameSource(r, camera)
            fr = DecodedFrames(src, decode_flag(src, reduce), pool, stop)
            c = first_pass_frames(src.t, mode, stride, rate_hz)
            # the gap after coarse frame k is analysed at full rate when the block is hidden at c[k + 1]
            # or not seen yet, or when the coarse 1 - SSIM could hide a step the SSIM detector flags
            floor = REFINE_RATIO * ssim_thresholds[1] if mode == "coarse" and ssim_thresholds is not None else np.inf
            fp = _FirstPass(fr, c, floor, refine=mode == "coarse", thresholds=ssim_thresholds)
            fp.run_all()
            if mode == "full":
                idx, ss, baseline = c, (np.r_[1.0, fp.s] if len(c) else np.zeros(0)), None
            else:
                idx, ss, baseline = _refine(fr, c, fp.s, ssim_thresholds, done=fp.fine)
    finally:
        if pool is not None:
            pool.shutdown()
    block = np.array([fr.block[int(i)] for i in idx], float).reshape(-1, 3)
    return VideoAnalysis(camera, src.t[idx], ss, fill_held(block), len(src), idx, baseline, mode)


class VideoJob:
    """:func:`analyse_video` started at once on a thread of its own, so that the caller's work
    runs meanwhile; :attr:`future` is its ``concurrent.futures.Future``.

    :meth:`result` waits for the analysis (and raises its error, if any); :meth:`cancel`
    abandons it (the caller failed before asking for it): the analysis stops at its next batch
    of frames, and the call returns once the thread has closed the log. The result is that of
    :func:`analyse_video` with the same arguments, bit for bit."""

    def __init__(self, path: str, camera: str, **kw: object) -> None:
        mode = kw.get("mode", "full")
        if mode not in VISION_MODES:  # before any thread starts
            raise ValueError(f"vision mode must be 'full' or 'coarse', got {mode!r}")
        self._stop = threading.Event()
        self.future: Future[VideoAnalysis] = Future()

        def run() -> None:
            if not self.future.set_running_or_notify_cancel():
                return  # cancelled before it started
            try:
                self.future.set_result(analyse_video(path, camera, stop=self._stop, **kw))  # type: ignore[arg-type]
            except BaseException as err:  # handed to the caller by result()
                self.future.set_exception(err)

        self._thread = threading.Thread(target=run, name="ctxlog-video", daemon=False)
        self._thread.start()

    def result(self, timeout: float | None = None) -> VideoAnalysis:
        """The analysis (waits at most ``timeout`` s; None: as long as it takes)."""
        return self.future.result(timeout)

    def cancel(self) -> None:
        """Stop the analysis and wait until its thread has ended (and so closed the log); a
        finished job keeps its result."""
        self._stop.set()
        self.future.cancel()
        self._thread.join()


__all__ = ["BATCH", "REFINE_RATIO", "VISION_MODES", "VideoJob", "analyse_video", "first_pass_frames"]

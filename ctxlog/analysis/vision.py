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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..log import LogReader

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


# --------------------------------------------------------------------------------------------
# Frame processing


def _gauss(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(img, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)


def ssim(a: np.ndarray, b: np.ndarray, data_range: float = 255.0) -> float:
    """Mean Gaussian-weighted SSIM of two float32 grey images (Wang et al. 2004)."""
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mu_a, mu_b = _gauss(a), _gauss(b)
    aa, bb, ab = _gauss(a * a), _gauss(b * b), _gauss(a * b)
    va, vb, cov = aa - mu_a * mu_a, bb - mu_b * mu_b, ab - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a * mu_a + mu_b * mu_b + c1) * (va + vb + c2)
    return float(np.mean(num / den))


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


def auto_reduce(width_px: int, min_width_px: int = 80) -> int:
    """Largest libjpeg reduction (1, 2, 4, 8) keeping the analysed image >= ``min_width_px`` wide."""
    for r in (8, 4, 2):
        if width_px // r >= min_width_px:
            return r
    return 1


def analyse_video(path: str, camera: str, *, reduce: int | None = None, stride: int = 1, threads: int = 2,
                  ) -> VideoAnalysis:
    """SSIM series and block track of one camera channel (every ``stride``-th frame).

    ``reduce`` None picks the libjpeg reduction that keeps the analysed image about 80 px wide
    (640x480 -> 1/8, 192x144 -> 1/2), so thresholds learned on one resolution carry over.
    """
    import cv2

    with LogReader(path) as r:
        frames = [(f.t_ns, f.data) for f in r.frames(camera)]
    if reduce is None:
        first = cv2.imdecode(np.frombuffer(frames[0][1], np.uint8), cv2.IMREAD_GRAYSCALE) if frames else None
        reduce = auto_reduce(first.shape[1]) if first is not None else 4
    flag = getattr(cv2, REDUCE_FLAGS.get(reduce, "IMREAD_REDUCED_COLOR_4"))
    total = len(frames)
    frames = frames[::max(1, stride)]
    t = np.array([f[0] for f in frames], np.int64)
    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        res = list(pool.map(lambda fd: _process(fd[1], flag), frames, chunksize=16))
        greys = [g for g, _ in res]
        pairs = list(itertools.pairwise(greys))
        s = list(pool.map(lambda ab: ssim(*ab) if ab[0].shape == ab[1].shape else 0.0, pairs, chunksize=16))
    ss = np.r_[1.0, np.asarray(s, float)] if len(t) else np.zeros(0)
    block = np.array([b for _, b in res], float).reshape(-1, 3)
    block = _fill(block)
    return VideoAnalysis(camera, t, ss, block, total)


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


def robust_z(x: np.ndarray) -> np.ndarray:
    med = np.median(x)
    mad = np.median(np.abs(x - med)) * 1.4826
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
    by ``ctxlog learn``: 1.1 x the largest values seen there)."""
    if len(va.ssim) < 10:
        return []
    d = 1.0 - va.ssim
    z = robust_z(d)
    hit = (z > z_threshold) & (d > min_drop)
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


def dtw_path(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """DTW warping path between tracks a [n, d] and b [m, d] (Euclidean), as int[k, 2].

    Cost matrix vectorized; the accumulation runs along anti-diagonals with numpy.
    """
    n, m = len(a), len(b)
    C = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2))
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    for s in range(2, n + m + 1):  # anti-diagonal i + j = s (1-based)
        i = np.arange(max(1, s - m), min(n, s - 1) + 1)
        j = s - i
        D[i, j] = C[i - 1, j - 1] + np.minimum(np.minimum(D[i - 1, j], D[i, j - 1]), D[i - 1, j - 1])
    path = []
    i, j = n, m
    while i > 0 and j > 0:
        path.append((i - 1, j - 1))
        k = int(np.argmin((D[i - 1, j - 1], D[i - 1, j], D[i, j - 1])))
        if k == 0:
            i, j = i - 1, j - 1
        elif k == 1:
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
    "Failure",
    "VideoAnalysis",
    "analyse_video",
    "auto_reduce",
    "dtw_deviation",
    "dtw_failures",
    "dtw_path",
    "medoid_reference",
    "resample_track",
    "robust_z",
    "ssim",
    "ssim_failures",
    "ssim_peak",
]

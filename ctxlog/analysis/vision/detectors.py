"""The two video failure detectors, on a :class:`~.frames.VideoAnalysis`.

``ssim``
    A failure is a sharp drop of the structural similarity between consecutive analysed frames:
    the dissimilarity ``1 - SSIM`` has a robust z-score (median / MAD over the log itself, or
    over the coarse pairs in coarse-to-fine mode) above ``z_threshold`` and exceeds ``min_drop``.

``dtw``
    The block track (10 Hz) is aligned by DTW to a fault-free reference track of the same task;
    the per-point deviation along the warping path is compared with the largest deviation seen
    between fault-free demonstrations (``threshold``, learned); the excursion holding the
    largest deviation locates the failure (its onset is the failure time).

Times are ns on the kinematics clock; confidences are in [0, 1].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .frames import VideoAnalysis
from .track import dtw_deviation, resample_track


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


__all__ = ["Failure", "dtw_failures", "robust_z", "ssim_failures", "ssim_peak"]

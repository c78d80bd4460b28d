"""The red block's track and its alignment to a reference by dynamic time warping (DTW).

A track is float[n, 3]: the block's centroid (cx, cy, normalized image coordinates 0..1) and
whether it is visible (0/1), per analysed frame; :func:`resample_track` reads it on a regular
grid (``rate_hz``, the first frame at or after each grid time), which is what DTW aligns.
"""

from __future__ import annotations

import numpy as np

from .frames import VideoAnalysis


def track_frames(t_ns: np.ndarray, rate_hz: float = 10.0) -> np.ndarray:
    """Indices of the frames :func:`resample_track` reads at ``rate_hz`` (the first frame at or
    after each grid time), plus the first and the last frame: the coarse pass of ``mode="coarse"``."""
    n = len(t_ns)
    if n == 0:
        return np.zeros(0, np.int64)
    tt = np.arange(t_ns[0], t_ns[-1] + 1, int(1e9 / rate_hz))
    j = np.clip(np.searchsorted(t_ns, tt), 0, n - 1)
    return np.unique(np.r_[0, j, n - 1]).astype(np.int64)


def fill_held(block: np.ndarray) -> np.ndarray:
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


__all__ = ["dtw_deviation", "dtw_path", "fill_held", "medoid_reference", "resample_track", "track_frames"]

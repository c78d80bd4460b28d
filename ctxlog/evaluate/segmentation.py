"""Segmentation metrics on per-frame label arrays (numpy, vectorized).

Every function takes ``pred`` and ``gt``: integer label arrays of the same length, one entry per
frame (a kinematic sample or a video frame; the caller picks the clock). Frames whose ground truth
is ``ignore`` (default -1, "unlabelled") are left out of every metric.

Metrics:

* :func:`coverage_jaccard` -- the study's "Jaccard": for each ground-truth segment, the fraction
  of its frames the prediction labels correctly, ``|pred ∩ gt| / |gt|``, averaged over segments.
* :func:`iou_jaccard` -- the usual Jaccard index ``|pred ∩ gt| / |pred ∪ gt|`` per class,
  averaged over the classes that occur in either array.
* :func:`transition_jaccard` -- Transition State Clustering's score: predicted and true transition
  frames matched one-to-one within ``tol`` frames, ``matched / (|P| + |G| - matched)``.
* :func:`jitter` -- per true transition, predicted minus true boundary in frames (signed; the
  study's jitter table), matching each true transition to the nearest predicted transition into
  the same label.
* :func:`edit_score` -- Lea et al.'s segmental edit score: ``100 * (1 - lev(P, G) / max(|P|, |G|))``
  on the sequences of segment labels.
* :func:`f1_at_k` -- Lea et al.'s segmental F1@k: a predicted segment is a true positive when its
  IoU with a not-yet-matched ground-truth segment of the same label is at least ``k``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..analysis.features import UNLABELLED

IGNORE = UNLABELLED  # -1: frames outside every labelled segment, as the analysis marks them


def _check(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred).reshape(-1).astype(np.int64)
    gt = np.asarray(gt).reshape(-1).astype(np.int64)
    if pred.shape != gt.shape:
        raise ValueError(f"pred has {pred.shape[0]} frames, gt has {gt.shape[0]}")
    return pred, gt


def segments(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encode a label array: (starts, ends exclusive, labels), all int64."""
    a = np.asarray(labels).reshape(-1).astype(np.int64)
    if a.size == 0:
        z = np.zeros(0, np.int64)
        return z, z, z
    starts = np.flatnonzero(np.r_[True, a[1:] != a[:-1]])
    ends = np.r_[starts[1:], a.size]
    return starts, ends, a[starts]


def _labelled_segments(labels: np.ndarray, ignore: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s, e, lab = segments(labels)
    keep = lab != ignore
    return s[keep], e[keep], lab[keep]


def coverage_jaccard(pred: np.ndarray, gt: np.ndarray, ignore: int = IGNORE) -> float:
    """Mean over ground-truth segments of |frames labelled correctly| / |segment| (0..1)."""
    pred, gt = _check(pred, gt)
    s, e, _ = _labelled_segments(gt, ignore)
    if s.size == 0:
        return float("nan")
    correct = (pred == gt).astype(np.int64)
    csum = np.r_[0, np.cumsum(correct)]
    return float(np.mean((csum[e] - csum[s]) / (e - s)))


def iou_jaccard(pred: np.ndarray, gt: np.ndarray, ignore: int = IGNORE) -> float:
    """Mean over classes (in pred or gt, on labelled frames) of |pred=c ∧ gt=c| / |pred=c ∨ gt=c|."""
    pred, gt = _check(pred, gt)
    keep = gt != ignore
    pred, gt = pred[keep], gt[keep]
    classes = np.union1d(np.unique(gt), np.unique(pred[pred != ignore]))
    if classes.size == 0:
        return float("nan")
    p = pred[None, :] == classes[:, None]
    g = gt[None, :] == classes[:, None]
    inter = (p & g).sum(axis=1)
    union = (p | g).sum(axis=1)
    return float(np.mean(inter / union))


def transitions(labels: np.ndarray, ignore: int = IGNORE) -> np.ndarray:
    """Frame indices where a labelled segment starts after another labelled segment."""
    a = np.asarray(labels).reshape(-1).astype(np.int64)
    if a.size < 2:
        return np.zeros(0, np.int64)
    idx = np.flatnonzero(a[1:] != a[:-1]) + 1
    return idx[(a[idx] != ignore) & (a[idx - 1] != ignore)]


def match_within(p: np.ndarray, g: np.ndarray, tol: int) -> np.ndarray:
    """Greedy one-to-one matching of two index sets by increasing distance (<= tol).

    Returns an int array of (i_pred, i_gt) pairs, shape (m, 2).
    """
    p = np.asarray(p, np.int64)
    g = np.asarray(g, np.int64)
    if p.size == 0 or g.size == 0:
        return np.zeros((0, 2), np.int64)
    d = np.abs(p[:, None] - g[None, :])
    ii, jj = np.nonzero(d <= tol)
    order = np.lexsort((jj, ii, d[ii, jj]))
    used_p = np.zeros(p.size, bool)
    used_g = np.zeros(g.size, bool)
    pairs = []
    for i, j in zip(ii[order].tolist(), jj[order].tolist(), strict=True):  # <= |P|*|G| candidates
        if not used_p[i] and not used_g[j]:
            used_p[i] = used_g[j] = True
            pairs.append((i, j))
    return np.array(pairs, np.int64).reshape(-1, 2)


def transition_jaccard(pred: np.ndarray, gt: np.ndarray, tol: int, ignore: int = IGNORE) -> float:
    """|matched| / (|P| + |G| - |matched|) for transition frames matched within ``tol`` frames."""
    pred, gt = _check(pred, gt)
    pred = np.where(gt == ignore, ignore, pred)  # compare only where the truth is labelled
    p, g = transitions(pred, ignore), transitions(gt, ignore)
    if p.size == 0 and g.size == 0:
        return 1.0
    m = len(match_within(p, g, tol))
    return m / (p.size + g.size - m)


@dataclass
class Jitter:
    """Signed boundary errors: one row per true transition (frames; NaN when unmatched)."""

    gt_frame: np.ndarray
    from_label: np.ndarray
    to_label: np.ndarray
    offset: np.ndarray  # predicted minus true boundary, frames (float, NaN = no predicted transition)

    def by_transition(self) -> dict[tuple[int, int], dict[str, float]]:
        """Per (from, to): mean, min, max signed jitter and how many were matched / occurred."""
        out: dict[tuple[int, int], dict[str, float]] = {}
        keys = np.stack([self.from_label, self.to_label], axis=1) if self.offset.size else np.zeros((0, 2))
        for a, b in np.unique(keys, axis=0).astype(int).tolist() if keys.size else []:
            sel = (self.from_label == a) & (self.to_label == b)
            v = self.offset[sel]
            ok = v[~np.isnan(v)]
            out[(a, b)] = {"n": int(sel.sum()), "matched": int(ok.size),
                           "mean": float(ok.mean()) if ok.size else float("nan"),
                           "min": float(ok.min()) if ok.size else float("nan"),
                           "max": float(ok.max()) if ok.size else float("nan")}
        return out


def jitter(pred: np.ndarray, gt: np.ndarray, max_offset: int | None = None,
           ignore: int = IGNORE) -> Jitter:
    """For each true transition a->b, the nearest predicted transition into b (signed, frames).

    ``max_offset`` (frames) leaves farther predictions unmatched (NaN). Predicted transitions are
    used at most once (greedy by distance), so two true transitions never share one prediction.
    """
    pred, gt = _check(pred, gt)
    g = transitions(gt, ignore)
    p = transitions(pred, ignore)
    off = np.full(g.size, np.nan)
    if g.size and p.size:
        same = pred[p][:, None] == gt[g][None, :]
        d = np.abs(p[:, None] - g[None, :]).astype(float)
        d[~same] = np.inf
        if max_offset is not None:
            d[d > max_offset] = np.inf
        ii, jj = np.nonzero(np.isfinite(d))
        order = np.lexsort((jj, ii, d[ii, jj]))
        used_p = np.zeros(p.size, bool)
        used_g = np.zeros(g.size, bool)
        for i, j in zip(ii[order].tolist(), jj[order].tolist(), strict=True):
            if not used_p[i] and not used_g[j]:
                used_p[i] = used_g[j] = True
                off[j] = float(p[i] - g[j])
    return Jitter(g, gt[g - 1] if g.size else g, gt[g] if g.size else g, off)


def _levenshtein(a: np.ndarray, b: np.ndarray) -> int:
    """Edit distance between two short label sequences (row-vectorized DP)."""
    m, n = a.size, b.size
    if m == 0 or n == 0:
        return int(max(m, n))
    prev = np.arange(n + 1, dtype=np.int64)
    for i in range(1, m + 1):  # one numpy row per segment (segments, not frames)
        sub = prev[:-1] + (a[i - 1] != b)
        dele = prev[1:] + 1
        row = np.minimum(sub, dele)
        # insertions: cur[j] = min(row[j-1], cur[j-1] + 1) -> running min of (row[j] - j) + j
        cur0 = i
        vals = np.r_[cur0, row]
        cur = np.minimum.accumulate(vals - np.arange(n + 1)) + np.arange(n + 1)
        prev = cur
    return int(prev[-1])


def edit_score(pred: np.ndarray, gt: np.ndarray, ignore: int = IGNORE) -> float:
    """Segmental edit score in percent (100 = same order of segments)."""
    pred, gt = _check(pred, gt)
    keep = gt != ignore
    _, _, p = _labelled_segments(pred[keep], ignore)
    _, _, g = _labelled_segments(gt[keep], ignore)
    if max(p.size, g.size) == 0:
        return 100.0
    return float(100.0 * (1.0 - _levenshtein(p, g) / max(p.size, g.size)))


def f1_at_k(pred: np.ndarray, gt: np.ndarray, k: float, ignore: int = IGNORE) -> float:
    """Segmental F1 at IoU threshold ``k`` (0..1), as in Lea et al. (2017); returns 0..1."""
    pred, gt = _check(pred, gt)
    keep = gt != ignore
    ps, pe, pl = _labelled_segments(pred[keep], ignore)
    gs, ge, gl = _labelled_segments(gt[keep], ignore)
    if ps.size == 0 or gs.size == 0:
        return 1.0 if ps.size == gs.size else 0.0
    inter = np.clip(np.minimum(pe[:, None], ge[None, :]) - np.maximum(ps[:, None], gs[None, :]), 0, None)
    union = (pe - ps)[:, None] + (ge - gs)[None, :] - inter
    iou = np.where(pl[:, None] == gl[None, :], inter / union, 0.0)
    used = np.zeros(gs.size, bool)
    tp = 0
    for i in range(ps.size):  # per predicted segment, in time order (Lea et al.'s procedure)
        j = int(np.argmax(iou[i]))
        if iou[i, j] >= k and not used[j]:
            used[j] = True
            tp += 1
    fp = ps.size - tp
    fn = gs.size - int(used.sum())
    precision = tp / (tp + fp)
    recall = tp / (tp + fn)
    return 0.0 if tp == 0 else float(2 * precision * recall / (precision + recall))


@dataclass
class SegmentationScores:
    """All segmentation metrics for one log (fractions 0..1 except edit, in percent)."""

    coverage: float
    iou: float
    transition_jaccard: float
    edit: float
    f1_10: float
    f1_25: float
    f1_50: float
    n_frames: int
    jitter_frames: list[float] = field(default_factory=list)
    jitter_pairs: list[tuple[int, int]] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


def score_all(pred: np.ndarray, gt: np.ndarray, tol: int, max_jitter: int | None = None,
              ignore: int = IGNORE) -> SegmentationScores:
    """Every metric at once; ``tol`` is the transition-matching tolerance in frames."""
    j = jitter(pred, gt, max_offset=max_jitter, ignore=ignore)
    return SegmentationScores(
        coverage=coverage_jaccard(pred, gt, ignore), iou=iou_jaccard(pred, gt, ignore),
        transition_jaccard=transition_jaccard(pred, gt, tol, ignore), edit=edit_score(pred, gt, ignore),
        f1_10=f1_at_k(pred, gt, 0.10, ignore), f1_25=f1_at_k(pred, gt, 0.25, ignore),
        f1_50=f1_at_k(pred, gt, 0.50, ignore), n_frames=int(np.sum(np.asarray(gt) != ignore)),
        jitter_frames=[float(x) for x in j.offset],
        jitter_pairs=[(int(a), int(b)) for a, b in zip(j.from_label, j.to_label, strict=True)])


# ------------------------------------------------------------------------------------------
# Leave-one-subject-out evaluation of the analyzer's segmenters


@dataclass
class LosoResult:
    """Scores of one method (offline or causal decoding) over held-out logs."""

    method: str
    decoding: str  # "offline" | "causal"
    frame_rate_hz: float
    tol_frames: int
    logs: list[dict] = field(default_factory=list)  # one row per held-out log

    def mean(self) -> dict[str, float]:
        keys = ("coverage", "iou", "transition_jaccard", "edit", "f1_10", "f1_25", "f1_50")
        return {k: float(np.nanmean([r[k] for r in self.logs])) if self.logs else float("nan")
                for k in keys}

    def jitter_table(self) -> dict[str, dict[str, float]]:
        """Per transition "a->b": signed jitter stats in frames over all held-out logs."""
        acc: dict[str, list[float]] = {}
        for r in self.logs:
            for (a, b), v in zip(r["jitter_pairs"], r["jitter_frames"], strict=True):
                acc.setdefault(f"{a}->{b}", []).append(v)
        out = {}
        for k, vals in acc.items():
            a = np.asarray(vals, float)
            ok = a[~np.isnan(a)]
            out[k] = {"n": int(a.size), "matched": int(ok.size),
                      "mean": float(ok.mean()) if ok.size else float("nan"),
                      "min": float(ok.min()) if ok.size else float("nan"),
                      "max": float(ok.max()) if ok.size else float("nan")}
        return out

    def to_dict(self) -> dict:
        return {"method": self.method, "decoding": self.decoding, "frame_rate_hz": self.frame_rate_hz,
                "tol_frames": self.tol_frames, "mean": self.mean(), "jitter": self.jitter_table(),
                "logs": self.logs}


def loso_segmentation(paths: list, methods: tuple[str, ...] = ("hmm", "paper"),
                      frame_rate_hz: float = 30.0, tol_s: float = 1.0,
                      on_progress=None, workers: int | None = None) -> list[LosoResult]:  # type: ignore[no-untyped-def]
    """Fit each method on all subjects but one, score on the held-out subject's logs.

    ``hmm`` is the monitor's segmenter, with ``ctxlog learn``'s default parameters
    (:data:`ctxlog.analysis.segment.MONITOR_PARAMS`), so the figures are those of the context
    ``annotate`` uses. Labels are compared on frames at ``frame_rate_hz`` (every k-th native
    sample), so jitter is in frames of that rate; ``tol_s`` is the transition-matching tolerance.
    ``workers``: folds fitted at a time, on threads (None: one per CPU; the same figures).
    """
    from ..analysis.features import labels_of, load_track
    from ..analysis.segment import MONITOR_PARAMS, Segmenter, make_segmenter
    from ..analysis.threads import map_threads
    from ..log import Topic

    tracks = [t for t in (load_track(p, Topic.LABEL_SUBTASK) for p in paths) if t.labels is not None]
    subjects = sorted({t.subject for t in tracks})
    folds = [s for s in subjects if any(t.subject != s for t in tracks)]
    tol = max(1, round(tol_s * frame_rate_hz))
    results: list[LosoResult] = []
    for method in methods:
        res = {d: LosoResult(method, d, frame_rate_hz, tol) for d in ("offline", "causal")}

        def fit(s: str, method: str = method) -> Segmenter:
            train = [t for t in tracks if t.subject != s]
            return make_segmenter(method, **(MONITOR_PARAMS if method == "hmm" else {})).fit(train, labels_of(train))

        def done(d: int, n: int, method: str = method) -> None:
            if on_progress:
                on_progress(f"{method}: {d} of {n} folds fitted")

        segs = map_threads(fit, folds, workers, on_done=done)
        for s, seg in zip(folds, segs, strict=True):
            test = [t for t in tracks if t.subject == s]
            for t, y in zip(test, labels_of(test), strict=True):
                idx = t.frame_index(frame_rate_hz)
                gt = y[idx]
                preds = {"offline": seg.predict(t)}
                if seg.causal_supported:
                    preds["causal"] = seg.predict_causal(t)
                for d, p in preds.items():
                    sc = score_all(np.asarray(p)[idx], gt, tol)
                    res[d].logs.append({"log": str(t.path), "subject": s, **sc.to_dict()})
        results.extend(r for r in res.values() if r.logs)
    return results

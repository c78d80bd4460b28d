"""How sure a learned segmenter is of the context it gives, and when a log's context is unreliable.

The ``hmm`` segmenter (:class:`~ctxlog.analysis.segment.HSMMSegmenter`) has a posterior
probability for every label at every sample: smoothed (all frames) for the offline decoding,
filtered (past frames only) for the causal one. The **confidence of a sample** is the posterior
of the label its decoding chose there; the **confidence of a segment** is the mean of its samples'
(unit 1, in 0..1). ``ctxlog annotate`` writes it in the ``confidence`` field of each
``/ctxlog/subtask`` and ``/ctxlog/subtask_causal`` message (docs/log-format.md).

A log's context is **unreliable** when segments whose confidence is below
:data:`LOW_CONFIDENCE` cover more than :data:`MAX_LOW_FRACTION` of the log's duration on the
offline decoding (the whole-log evidence). The monitor's bounds are per subtask, so on such a log
they mean little. Both numbers come from leave-one-subject-out runs
(``python -m ctxlog.evaluate.confidence``, docs/analysis.md): on the simulated sample logs
low-confidence segments cover at most 18 % of a log with the monitor's segmenter; on JIGSAWS
knot tying the verdict flags 3 of 13 trials, the task's worst among them. The segmenter is
overconfident, though: the Needle Passing trials it gets most wrong (D003 and D004, overlap 0.24
and 0.32) it decodes at a mean posterior of 0.96-0.98, so a reliable verdict is no proof that the
context is right; an unreliable one is a warning that it is not.

The ``paper`` baseline has no posterior: it gets no confidence and no verdict.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..log import Labels
from .features import Track, runs
from .segment import Segmenter

# A segment whose mean posterior is below this is a low-confidence segment (unit 1).
LOW_CONFIDENCE = 0.9
# A log is unreliable when its low-confidence segments cover more than this fraction of its
# duration (offline decoding).
MAX_LOW_FRACTION = 0.25


@dataclass
class DecodingConfidence:
    """One decoding's labels and the confidence of each sample.

    Attributes:
        decoding: "offline" or "causal".
        ids: int64[n] decoded label id per sample.
        per_sample: float64[n] posterior probability of the decoded label at each sample (unit 1).
    """

    decoding: str
    ids: np.ndarray
    per_sample: np.ndarray

    def segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(start index, end index exclusive, label id, mean confidence) of each decoded segment."""
        st, en, v = runs(self.ids)
        if len(st) == 0:
            return st, en, v, np.zeros(0)
        c = np.add.reduceat(self.per_sample, st) / (en - st)
        return st, en, v, c

    def segment_confidence(self) -> np.ndarray:
        """float64[n]: each sample's segment confidence (the mean over its segment)."""
        st, en, _, c = self.segments()
        return np.repeat(c, en - st)

    def labels(self, t_ns: np.ndarray, names: dict[int, str], end_ns: int | None = None) -> Labels:
        """The decoded track as state changes with each segment's confidence (the closing
        message has none: NaN)."""
        lb = Labels.from_samples(t_ns, self.ids, names, end_ns=end_ns)
        _, _, _, c = self.segments()
        lb.confidence = np.r_[c, np.nan] if len(c) else np.zeros(0)
        return lb


def decode_with_confidence(seg: Segmenter, track: Track
                           ) -> tuple[dict[str, np.ndarray], dict[str, DecodingConfidence] | None]:
    """Both decodings' label ids per sample and, for a segmenter with posteriors, their confidence.

    Returns ``({"offline": ids, "causal": ids}, {"offline": DecodingConfidence, "causal": ...})``;
    the second item is None for a segmenter without posteriors (``paper``). The ids are
    exactly those of ``seg.predict_both(track)``."""
    both = getattr(seg, "predict_both_posterior", None)
    if both is None:
        off, cau = seg.predict_both(track)
        return {"offline": off, "causal": cau}, None
    off, cau, p_off, p_cau = both(track)
    # Segmenter does not declare states_; every segmenter with posteriors (HSMMSegmenter) has it
    col = np.searchsorted(seg.states_, np.concatenate([off, cau]))  # type: ignore[attr-defined]
    n = len(off)
    rows = np.arange(n)
    conf = {"offline": DecodingConfidence("offline", off, p_off[rows, col[:n]]),
            "causal": DecodingConfidence("causal", cau, p_cau[rows, col[n:]])}
    return {"offline": off, "causal": cau}, conf


def _sample_weights_s(t_ns: np.ndarray) -> np.ndarray:
    """Seconds each sample stands for (to the next sample; the last one: the median step)."""
    if len(t_ns) < 2:
        return np.ones(len(t_ns))
    d = np.diff(t_ns).astype(np.float64) / 1e9
    return np.r_[d, np.median(d)]


@dataclass
class ContextReliability:
    """Whether a log's context can be relied on (see the module docstring).

    Attributes:
        reliable: False when low-confidence segments cover more than ``max_low_fraction`` of
            the log on the ``decided_by`` decoding.
        decided_by: the decoding the verdict is taken on ("offline").
        threshold: segment confidence below which a segment is low-confidence (unit 1).
        max_low_fraction: the largest fraction of the log's duration they may cover.
        low_fraction: per decoding, the fraction of the log's duration in low-confidence segments.
        longest_low_s: per decoding, the longest stretch of consecutive low-confidence segments (s).
        mean_confidence: per decoding, the duration-weighted mean sample confidence (unit 1).
        low_spans: per decoding, (start_ns, end_ns) of each low-confidence stretch (end exclusive).
    """

    reliable: bool
    decided_by: str
    threshold: float
    max_low_fraction: float
    low_fraction: dict[str, float]
    longest_low_s: dict[str, float]
    mean_confidence: dict[str, float]
    low_spans: dict[str, list[tuple[int, int]]]

    def message(self) -> str:
        """One line for a person: the verdict and the numbers behind it."""
        p = self.decided_by
        head = "context reliable" if self.reliable else "context unreliable"
        return (f"{head}: segments with confidence < {self.threshold:g} cover "
                f"{100 * self.low_fraction[p]:.0f} % of the log on the {p} decoding (limit "
                f"{100 * self.max_low_fraction:.0f} %; longest stretch {self.longest_low_s[p]:.1f} s)"
                + ("" if self.reliable else "; the per-subtask bounds mean little here"))

    def to_dict(self) -> dict[str, Any]:
        return {"reliable": self.reliable, "decided_by": self.decided_by, "threshold": self.threshold,
                "max_low_fraction": self.max_low_fraction,
                "low_fraction": {k: round(v, 4) for k, v in self.low_fraction.items()},
                "longest_low_s": {k: round(v, 3) for k, v in self.longest_low_s.items()},
                "mean_confidence": {k: round(v, 4) for k, v in self.mean_confidence.items()},
                "low_spans": {k: [[int(a), int(b)] for a, b in v] for k, v in self.low_spans.items()},
                "message": self.message()}


def context_reliability(t_ns: np.ndarray, conf: dict[str, DecodingConfidence], *,
                        threshold: float = LOW_CONFIDENCE, max_low_fraction: float = MAX_LOW_FRACTION,
                        decided_by: str = "offline") -> ContextReliability:
    """The reliability verdict of a log from its decodings' confidences (times ``t_ns`` in ns)."""
    if decided_by not in conf:
        raise ValueError(f"context_reliability: no {decided_by!r} decoding (have {sorted(conf)})")
    t_ns = np.asarray(t_ns, np.int64)
    w = _sample_weights_s(t_ns)
    total = float(w.sum()) or 1.0
    frac, longest, mean, spans = {}, {}, {}, {}
    for p, pc in conf.items():
        low = pc.segment_confidence() < threshold
        frac[p] = float(w[low].sum() / total)
        mean[p] = float((w * pc.per_sample).sum() / total)
        st, en, v = runs(low.astype(np.int8))
        keep = v == 1
        st, en = st[keep], en[keep]
        dur = np.array([w[a:b].sum() for a, b in zip(st.tolist(), en.tolist(), strict=True)])
        longest[p] = float(dur.max()) if len(dur) else 0.0
        end_ns = np.r_[t_ns[1:], t_ns[-1] + round(w[-1] * 1e9)] if len(t_ns) else t_ns
        spans[p] = [(int(t_ns[a]), int(end_ns[b - 1])) for a, b in zip(st.tolist(), en.tolist(), strict=True)]
    return ContextReliability(frac[decided_by] <= max_low_fraction, decided_by, float(threshold),
                              float(max_low_fraction), frac, longest, mean, spans)


__all__ = ["LOW_CONFIDENCE", "MAX_LOW_FRACTION", "ContextReliability", "DecodingConfidence", "context_reliability",
           "decode_with_confidence"]

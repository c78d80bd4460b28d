"""Detection scoring: the study's confusion tables, precision / recall / F1, time to react.

A *run* is one faulty (or fault-free) log. For each run and margin the monitor either raised a
violation or not; the run either ended in a failure or not. Following the study:

* a run with an actual failure counts as **predicted failure** (true positive) only when the
  monitor's first violation came *before* the failure; a violation after it, or none, is a miss;
* a run without failure counts as predicted failure (a false alarm) when the monitor raised any
  violation at all, else as a correct no-failure (true negative).

"Actual failure" comes from one of two sources, scored separately: the simulator's ground truth
(``/truth/events``) and the vision detector (``/ctxlog/failures``), so that vision itself can be
scored against the simulator (:func:`score_vision`).

Time to react = failure time minus first violation time, in seconds, over the true positives.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass
class Outcome:
    """What happened in one run, and what the monitor said (times in ns, None = never)."""

    run_id: str
    scenario: str
    failure_ns: int | None  # first actual failure (from the chosen truth source)
    first_violation_ns: int | None  # first violation the monitor raised (for this margin)
    failure_type: str = ""
    onset_ns: int | None = None  # fault onset (None for fault-free runs)
    first_after_onset_ns: int | None = None  # first violation at or after the onset

    @property
    def latency_s(self) -> float | None:
        """Alarm latency: first violation at/after the fault onset minus the onset (s)."""
        if self.onset_ns is None or self.first_after_onset_ns is None:
            return None
        return (self.first_after_onset_ns - self.onset_ns) / 1e9

    @property
    def actual(self) -> bool:
        return self.failure_ns is not None

    @property
    def predicted(self) -> bool:
        if self.first_violation_ns is None:
            return False
        if self.failure_ns is None:
            return True
        return self.first_violation_ns < self.failure_ns

    @property
    def time_to_react_s(self) -> float | None:
        if self.actual and self.predicted:
            return (self.failure_ns - self.first_violation_ns) / 1e9  # type: ignore[operator]
        return None


@dataclass
class Confusion:
    """The study's 2x2 table: tp = failure predicted correctly, fp = false alarm,
    fn = failure missed, tn = correct no-failure."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0
    react_s: list[float] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)  # alarm latency after fault onset, TP runs

    @property
    def n(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        if np.isnan(p) or np.isnan(r) or p + r == 0:
            return float("nan") if np.isnan(p) or np.isnan(r) else 0.0
        return 2 * p * r / (p + r)

    @property
    def accuracy(self) -> float:
        return (self.tp + self.tn) / self.n if self.n else float("nan")

    @property
    def false_alarms(self) -> int:
        return self.fp

    def react_stats(self) -> dict[str, float]:
        """mean / median / min / max time to react (s) over true positives (NaN when none)."""
        a = np.asarray(self.react_s, float)
        if a.size == 0:
            return {"mean": float("nan"), "median": float("nan"), "min": float("nan"),
                    "max": float("nan")}
        return {"mean": float(a.mean()), "median": float(np.median(a)), "min": float(a.min()),
                "max": float(a.max())}

    def to_dict(self) -> dict:
        d = asdict(self)
        lat = np.asarray(self.latency_s, float)
        d.update(n=self.n, precision=self.precision, recall=self.recall, f1=self.f1,
                 accuracy=self.accuracy, react=self.react_stats(),
                 latency_median_s=float(np.median(lat)) if lat.size else float("nan"))
        return d


def confusion(outcomes: Iterable[Outcome]) -> Confusion:
    """Count the study's table over runs (vectorized over the run arrays)."""
    outs = list(outcomes)
    actual = np.array([o.actual for o in outs], bool)
    pred = np.array([o.predicted for o in outs], bool)
    c = Confusion(tp=int((actual & pred).sum()), fp=int((~actual & pred).sum()),
                  fn=int((actual & ~pred).sum()), tn=int((~actual & ~pred).sum()))
    c.react_s = [o.time_to_react_s for o in outs if o.time_to_react_s is not None]  # type: ignore[misc]
    c.latency_s = [o.latency_s for o in outs  # type: ignore[misc]
                   if o.actual and o.predicted and o.latency_s is not None]
    return c


def confusion_from_arrays(predicted: Sequence[bool], actual: Sequence[bool]) -> Confusion:
    """A table from two boolean arrays (no timing)."""
    p = np.asarray(predicted, bool)
    a = np.asarray(actual, bool)
    if p.shape != a.shape:
        raise ValueError(f"{p.size} predictions for {a.size} outcomes")
    return Confusion(tp=int((a & p).sum()), fp=int((~a & p).sum()), fn=int((a & ~p).sum()),
                     tn=int((~a & ~p).sum()))


@dataclass
class VisionScore:
    """Vision failure detection against the simulator's ground truth."""

    table: Confusion
    delay_s: list[float]  # vision detection time minus true failure time, over matched runs

    def to_dict(self) -> dict:
        a = np.asarray(self.delay_s, float)
        return {"table": self.table.to_dict(),
                "delay_s": {"mean": float(a.mean()) if a.size else float("nan"),
                            "median": float(np.median(a)) if a.size else float("nan")}}


def score_vision(truth_ns: Sequence[int | None], vision_ns: Sequence[int | None]) -> VisionScore:
    """Per run: did vision report a failure when the simulator says one happened?"""
    t = [x is not None for x in truth_ns]
    v = [x is not None for x in vision_ns]
    delays = [(b - a) / 1e9 for a, b in zip(truth_ns, vision_ns, strict=True)
              if a is not None and b is not None]
    return VisionScore(confusion_from_arrays(v, t), delays)

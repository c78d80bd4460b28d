"""Numeric ``/ctxlog/plot/...`` channels: the analysis results as ``ctxlog.Scalar`` series.

Foxglove's Plot panel (and any tool that plots message fields) needs numbers, while the
``/ctxlog/violations`` and ``/ctxlog/time_to_react`` events carry their values as strings in
``foxglove.Event`` metadata. ``ctxlog annotate`` therefore also writes, next to the events
(message path ``<topic>.value``; every series starts at the first and ends at the last
kinematic sample, so a plot spans the whole log):

- ``/ctxlog/plot/violation/<decoding>/<arm>/<parameter>``: 1 while a violation of that arm and
  parameter is active on ``decoding`` (offline / causal), else 0 (unit 1; a step drawn with two
  points per edge, 1 ns apart).
- ``/ctxlog/plot/excess/<decoding>/<arm>/<parameter>``: how far beyond its bound the violation has
  gone so far (the running maximum of |value - limit|, in the parameter's unit, m or rad), 0
  outside violations.
- ``/ctxlog/plot/bound/<arm>/<parameter>/lower`` and ``/upper``: the offline decoding's bound of the
  subtask in force (unit of the parameter; NaN where the subtask has no bound).
- ``/ctxlog/plot/time_to_react/<decoding>``: the time to react in s, held from the first violation to
  the failure, 0 elsewhere.

Each series' channel metadata names its decoding (key ``decoding``), except ``risk``.
- ``/ctxlog/plot/risk``: 1 from the failure-risk alarm on (``ctxlog annotate --risk``), else 0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..log import UNLABELLED, Analysis, Key, Labels, LogWriter
from .react import Reaction
from .risk import RiskAlarm
from .violations import Violation

PLOT_PREFIX = Analysis.PLOT_PREFIX


def _edges(spans: Iterable[tuple[int, int, float]], t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    """A piecewise-constant series: ``value`` on each [start, end] ns span, 0 elsewhere, as points
    at t0, at both edges of each span (and 1 ns outside them) and at t1. Overlapping or touching
    spans merge and keep the larger value."""
    merged: list[list[Any]] = []
    for s, e, val in sorted(spans):
        e = max(e, s)
        if merged and s <= merged[-1][1] + 1:
            merged[-1][1] = max(merged[-1][1], e)
            merged[-1][2] = max(merged[-1][2], val)
        else:
            merged.append([s, e, val])
    t: list[int] = [t0]
    v: list[float] = [0.0]
    for s, e, val in merged:
        if s <= t[-1]:  # a span from the first sample on: no 0 before it
            t.pop()
            v.pop()
        elif s - 1 > t[-1]:
            t.append(s - 1)
            v.append(0.0)
        t += [s, e]
        v += [val, val]
        if e < t1:
            t.append(e + 1)
            v.append(0.0)
    if t[-1] < t1:
        t.append(t1)
        v.append(0.0)
    return np.array(t, np.int64), np.array(v, np.float64)


def _excess(v: Violation) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns, running maximum of the excess) over one violation, in the parameter's unit."""
    steps = v.steps or [(v.start_ns, abs(v.extreme - v.limit))]
    t = np.array([s[0] for s in steps], np.int64)
    x = np.maximum.accumulate(np.array([s[1] for s in steps], np.float64))
    last = max(abs(v.extreme - v.limit), float(x[-1]))
    return np.r_[t, max(int(v.end_ns), int(t[-1]))], np.r_[x, last]


def excess_series(viols: Sequence[Violation], t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    """The excess of one decoding/arm/parameter's violations as one series over [t0, t1] ns: the
    running maximum within each violation, 0 between them (points 1 ns outside each one)."""
    tl: list[int] = [t0]
    xl: list[float] = [0.0]

    def point(ti: int, xi: float) -> None:
        if ti > tl[-1]:
            tl.append(ti)
            xl.append(xi)
        elif ti == tl[-1]:
            xl[-1] = max(xl[-1], xi)

    for v in sorted(viols, key=lambda v: v.start_ns):
        t, x = _excess(v)
        if int(t[0]) - 1 > tl[-1]:
            point(int(t[0]) - 1, 0.0)
        for ti, xi in zip(t.tolist(), x.tolist(), strict=True):
            point(int(ti), float(xi))
        if tl[-1] < t1:
            point(tl[-1] + 1, 0.0)
    point(t1, 0.0)
    return np.array(tl, np.int64), np.array(xl, np.float64)


def bound_series(labels: Labels, bounds: Mapping[int, tuple[float, float]], end_ns: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower/upper bound of the subtask in force up to ``end_ns``: 2 points per segment (its start
    and 1 ns before the next change, or ``end_ns`` for the last one; one point for a 1 ns
    segment); NaN where the subtask has no bound. Returns (t_ns, lower, upper)."""
    keep = labels.t_ns <= end_ns
    t, ids = labels.t_ns[keep], labels.ids[keep]
    if len(t) == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    last = np.r_[t[1:] - 1, int(end_ns)]
    nan = (math.nan, math.nan)
    lo = np.array([bounds.get(int(i), nan)[0] if i != UNLABELLED else math.nan for i in ids.tolist()])
    hi = np.array([bounds.get(int(i), nan)[1] if i != UNLABELLED else math.nan for i in ids.tolist()])
    tt = np.stack([t, np.maximum(t, last)], axis=1).reshape(-1)
    first = np.r_[True, tt[1:] > tt[:-1]]  # a 1 ns segment: its start only
    return tt[first], np.repeat(lo, 2)[first], np.repeat(hi, 2)[first]


def write_plot_channels(w: LogWriter, t0: int, t1: int, viols: Sequence[Violation],
                        reactions: Sequence[Reaction], alarm: RiskAlarm | None,
                        offline: Labels | None, bounds_doc: Mapping[str, Any] | None,
                        risk: bool = False) -> list[str]:
    """Write the ``/ctxlog/plot/...`` series (module docstring) for one annotation.

    Args:
        w: the annotated copy being written.
        t0, t1: first and last kinematic sample (ns); every series spans [t0, t1].
        viols: violations of both decodings.
        reactions: times to react (ctxlog.analysis.react).
        alarm: the failure-risk alarm, if a risk model ran (``risk``) and fired.
        offline: the offline subtask track the bounds step with.
        bounds_doc: ``ctxlog.bounds.json`` of the offline decoding (``parameters`` with per-subtask
            ``bounds`` [lower, upper]).
        risk: a risk model ran (writes ``/ctxlog/plot/risk`` even when it did not fire).

    Returns:
        The topics written.
    """
    topics: list[str] = []

    def put(topic: str, t: np.ndarray, v: np.ndarray, unit: str, decoding: str = "") -> None:
        w.write_scalars(topic, t, v, {"unit": unit, **({Key.DECODING: decoding} if decoding else {})})
        topics.append(topic)

    groups: dict[tuple[str, str, str], list[Violation]] = {}
    for v in viols:
        groups.setdefault((v.decoding, v.arm, v.parameter), []).append(v)
    for (dec, arm, param), vs in sorted(groups.items()):
        t, flag = _edges(((v.start_ns, v.end_ns, 1.0) for v in vs), t0, t1)
        put(f"{PLOT_PREFIX}violation/{dec}/{arm}/{param}", t, flag, "1", dec)
        t, x = excess_series(vs, t0, t1)
        put(f"{PLOT_PREFIX}excess/{dec}/{arm}/{param}", t, x, vs[0].unit, dec)
    if offline is not None and bounds_doc is not None:
        for p in bounds_doc.get("parameters", []):
            b = {int(k): (math.nan if lu[0] is None else float(lu[0]), math.nan if lu[1] is None else float(lu[1]))
                 for k, lu in (p.get("bounds") or {}).items()}
            t, lo, hi = bound_series(offline, b, t1)
            for side, vals in (("lower", lo), ("upper", hi)):
                put(f"{PLOT_PREFIX}bound/{p['arm']}/{p['parameter']}/{side}", t, vals, str(p.get("unit", "")),
                    "offline")
    by_decoding: dict[str, list[Reaction]] = {}
    for r in reactions:
        by_decoding.setdefault(r.decoding, []).append(r)
    for dec, rs in sorted(by_decoding.items()):
        t, s = _edges(((r.violation.start_ns, r.failure.time_ns, r.seconds)
                       for r in rs), t0, t1)
        put(f"{PLOT_PREFIX}time_to_react/{dec}", t, s, "s", dec)
    if risk:
        t, alarmed = _edges([(alarm.t_ns, t1, 1.0)] if alarm is not None else [], t0, t1)
        put(f"{PLOT_PREFIX}risk", t, alarmed, "1")
    return topics


__all__ = ["PLOT_PREFIX", "bound_series", "excess_series", "write_plot_channels"]

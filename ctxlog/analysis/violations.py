"""Context-specific violations: each sample checked against its subtask's envelope.

A violation is a run of consecutive samples of one (arm, parameter) outside ``[lower, upper]``
of the subtask in force (offline or causal segmentation), lasting at least ``persistence_ms``
(default 10 ms, i.e. 10 samples at 1 kHz; the study used ~1000 samples). The persistence test is
on the out-of-bounds run as a whole; a run that crosses a change of subtask is reported as one
event per subtask, each starting where the signal was out of bounds in that subtask. Runs are found by
run-length encoding of boolean masks with numpy; nothing loops over samples.

Boundary rule (models from ``ctxlog learn``, :func:`context_bounds`): a predicted boundary is
uncertain, but only by as much as the segmenter was seen to err *at that transition* on held-out
demonstrations, and a mislabelled sample can only be the *end* of the previous subtask or the
*start* of the next one. So near a predicted ``a -> b`` boundary a sample may also lie in the
envelope of the last (first) few hundred ms of ``a`` (``b``), learned per subtask
(``SubtaskConstraints.edge_tables``), within per-transition windows calibrated from the signed
held-out boundary errors (``model.transition_windows``). A transition that skips subtasks accepts
their whole envelopes; a predicted run longer than the shortest demonstration of its subtask
accepts the next subtask's start (overstay). On the causal decoding nothing that needs a later
sample is used (no window before a boundary that has not happened yet, no log end), so a live
monitor's alarm stands when it is raised. The log start (end) counts as a boundary with the
task's first (last) subtask when the segmentation starts (ends) elsewhere.

Former rule (``edges=False``, model files without ``boundary_rule`` in their calibration):
within ``tolerance_ms`` of any boundary a sample may lie anywhere in the union of the two
subtasks' whole envelopes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from ..log.names import Key
from ..log.schemas import readable_label
from .constraints import EDGE_WINDOWS_S, SubtaskConstraints, parameter_values
from .features import Track, runs

DEFAULT_PERSISTENCE_MS = 10.0
DEFAULT_TOLERANCE_MS = 300.0


@dataclass
class Violation:
    """One violation; times in ns (end = last violating sample), values in ``unit``."""

    parameter: str
    arm: str
    subtask: int
    subtask_name: str
    bound: str  # "lower" | "upper"
    limit: float
    extreme: float
    unit: str
    margin_sd: float
    decoding: str  # "offline" | "causal" (Analysis.DECODINGS)
    start_ns: int
    end_ns: int
    # How far beyond the bound the violation went, as it unfolded: (t_ns, excess in ``unit``)
    # each time the running maximum of |value - limit| grew by one step (STEP_BY_UNIT); the
    # first entry is the first violating sample. What a live monitor knew at each time, so a
    # failure-risk model (ctxlog.analysis.risk) can grade the violation causally.
    steps: list[tuple[int, float]] = field(default_factory=list, repr=False, compare=False)
    # Every subtask the violation went through, in order ("Moving up", "Moving to the receptacle"):
    # one out-of-bounds run that continues over a subtask boundary is one incident. ``subtask`` /
    # ``subtask_name`` are where it began.
    subtask_names: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def metadata(self) -> dict[str, str]:
        """Event key/values as in docs/log-format.md (all strings)."""
        return {"parameter": self.parameter, "arm": self.arm, "subtask": str(self.subtask),
                "subtask_name": self.subtask_name, "bound": self.bound, "limit": f"{self.limit:.6g}",
                "extreme": f"{self.extreme:.6g}", "unit": self.unit, "margin_sd": f"{self.margin_sd:g}",
                Key.DECODING: self.decoding, "duration_s": f"{self.duration_s:.4f}",
                "subtasks": " -> ".join(self.subtask_names or (self.subtask_name,))}

    def message(self) -> str:
        cmp = "<" if self.bound == "lower" else ">"
        during = " and then ".join(f"'{n}'" for n in (self.subtask_names or (self.subtask_name,)))
        return (f"{self.arm} {self.parameter} {self.extreme:.4g} {self.unit} {cmp} {self.bound} bound "
                f"{self.limit:.4g} during {during} ({self.decoding}, {self.duration_s * 1e3:.0f} ms, "
                f"margin {self.margin_sd:g} sd)")

    @property
    def key(self) -> str:
        """``arm parameter bound`` (e.g. ``left grasper upper``): what the violation is of."""
        return f"{self.arm} {self.parameter} {self.bound}"

    def to_dict(self, steps: bool = False) -> dict[str, Any]:
        d = asdict(self)
        if not steps:
            d.pop("steps")
        return d


# Resolution of Violation.steps per unit: a new step when the excess grew by this much.
STEP_BY_UNIT = {"m": 1e-4, "rad": 1e-3}
_STEP_DEFAULT = 1e-4


def excess_steps(t_ns: np.ndarray, excess: np.ndarray, step: float) -> list[tuple[int, float]]:
    """(t, running max) where the running maximum of ``excess`` (>= 0) first reaches each new
    multiple of ``step``, plus the first sample."""
    rm = np.maximum.accumulate(excess)
    q = np.floor(rm / step)
    keep = np.flatnonzero(np.r_[True, q[1:] > q[:-1]])
    return [(int(t_ns[i]), float(rm[i])) for i in keep]


def sample_bounds(constraints: ConstraintTables, margin_sd: float | dict[str, float], subtask_ids: np.ndarray
                  ) -> list[tuple[dict[str, Any], np.ndarray, np.ndarray]]:
    """Per feature (:meth:`SubtaskConstraints.entries`): (entry, lower[n], upper[n]) for the
    subtask of each sample (NaN where the subtask has no statistics, so nothing is flagged
    there); features without statistics in any subtask are left out."""
    B = constraints.bounds(margin_sd)  # [subtask row, feature, (lower, upper)]
    rows = constraints.rows(subtask_ids)
    r = np.where(rows >= 0, rows, 0)
    return [(e, np.where(rows >= 0, B[r, f, 0], np.nan), np.where(rows >= 0, B[r, f, 1], np.nan))
            for f, e in enumerate(constraints.entries(margin_sd)) if np.isfinite(B[:, f]).any()]


def neighbour_subtask(t_ns: np.ndarray, ids: np.ndarray, tolerance_ms: float,
                      first: int | None = None, last: int | None = None) -> np.ndarray:
    """Per sample, the subtask across the nearest boundary if it is within ``tolerance_ms``,
    else the sample's own subtask."""
    ids = np.asarray(ids, np.int64)
    n = len(ids)
    if n == 0 or tolerance_ms <= 0:
        return ids.copy()
    bi = np.flatnonzero(ids[1:] != ids[:-1]) + 1  # first sample of the new subtask
    before, after, bt = ids[bi - 1], ids[bi], t_ns[bi]
    if first is not None and ids[0] != first:
        bi, before, after, bt = np.r_[0, bi], np.r_[first, before], np.r_[ids[0], after], np.r_[t_ns[0], bt]
    if last is not None and ids[-1] != last:
        bi, before, after, bt = np.r_[bi, n], np.r_[before, ids[-1]], np.r_[after, last], np.r_[bt, t_ns[-1]]
    if len(bi) == 0:
        return ids.copy()
    j = np.clip(np.searchsorted(bt, t_ns), 0, len(bt) - 1)
    jp = np.clip(j - 1, 0, len(bt) - 1)
    near = np.where(np.abs(bt[jp] - t_ns) < np.abs(bt[j] - t_ns), jp, j)
    dist = np.abs(bt[near] - t_ns)
    idx = np.arange(n)
    other = np.where(idx < bi[near], after[near], before[near])
    return np.where(dist <= tolerance_ms * 1e6, other, ids)


class ConstraintTables(Protocol):
    """What :func:`sample_bounds` and :func:`context_bounds` read of the constraints: a fitted
    :class:`SubtaskConstraints`, or a view of one (the live monitor memoizes the tables)."""

    @property
    def subtasks_(self) -> np.ndarray: ...  # int64[S], sorted subtask ids

    def rows(self, subtask_ids: np.ndarray) -> np.ndarray: ...

    def entries(self, margin_sd: float | dict[str, float]) -> list[dict[str, Any]]: ...

    def bounds(self, margin_sd: float | dict[str, float]) -> np.ndarray: ...

    def edge_tables(self, margin_sd: float | dict[str, float], side: str, keys: np.ndarray
                    ) -> list[tuple[np.ndarray, np.ndarray]]: ...


def transition_key(a: int, b: int) -> str:
    """Key of the transition ``a -> b`` in a windows map (``"2->3"``)."""
    return f"{int(a)}->{int(b)}"


def context_bounds(t_ns: np.ndarray, subtask_ids: np.ndarray, constraints: ConstraintTables,
                   margin_sd: float | dict[str, float], *, windows: dict[str, dict[str, Any]] | None = None,
                   default_ms: float = DEFAULT_TOLERANCE_MS, first: int | None = None, last: int | None = None,
                   sequence: list[int] | None = None,
                   min_duration_s: dict[int, float] | None = None, causal: bool = False
                   ) -> list[tuple[dict[str, Any], np.ndarray, np.ndarray]]:
    """Per (arm, parameter): (entry, lower[n], upper[n]) accepted at each sample, given the
    predicted subtask ids and what the segmenter is known to get wrong (see the module docstring).

    Near a predicted boundary ``a -> b`` at time ``tb``:

    - ``windows["a->b"]["late_ms"]`` L (how late the segmenter was seen to be): a sample predicted
      ``a`` at ``d = tb - t < L`` may be truly in ``b``, at most ``L - d`` after ``b`` began, so the
      envelope of ``b``'s first ``L - d`` seconds is accepted too;
    - ``windows["a->b"]["early_ms"]`` E: a sample predicted ``b`` at ``d = t - tb < E`` may be the
      last ``E - d`` seconds of ``a``: that tail's envelope is accepted.

    ``causal=True`` (the live decoding) drops what needs the future: the late windows (a boundary
    after the sample) and the log's end; the overstay rule below covers a lagging segmenter
    instead, from the time elapsed since the current run began. Every accepted envelope then
    depends on past samples only, so an alarm stands the moment it is raised.

    A transition listed with ``"skipped"`` subtasks (the prediction jumped over them) accepts
    their whole envelopes in both windows too.

    Transitions missing from ``windows`` use ``default_ms`` on both sides (``windows=None``: every
    transition does, i.e. a fixed tolerance). The log's start (end) is a boundary from the task's
    ``first`` (into its ``last``) subtask when the segmentation starts (ends) elsewhere.

    Overstay (``sequence`` and ``min_duration_s`` given): once a predicted run of ``a`` has
    lasted ``e`` longer than the shortest demonstrated ``a``, the segmenter may be lagging: the
    next subtask's first ``e`` seconds (and, beyond its shortest duration, the one after) are
    accepted too. Uses only the time since the run began, so it is causal.

    """
    ids = np.asarray(subtask_ids, np.int64)
    n = len(ids)
    base = sample_bounds(constraints, margin_sd, ids)
    if n == 0:
        return base
    keys = np.array(sorted(int(s) for s in constraints.subtasks_), np.int64)
    pos = {int(s): j for j, s in enumerate(keys)}
    if not base:
        return base
    # every (arm, parameter) at once: rows of LO / HI, tables stacked as [entry, window, subtask]
    LO = np.stack([lo for _, lo, _ in base])
    HI = np.stack([hi for _, _, hi in base])
    W = np.asarray(EDGE_WINDOWS_S) * 1e9
    bi = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    st = np.r_[0, bi]  # predicted runs
    en = np.r_[bi, n]
    bnds = [(int(ids[k - 1]), int(ids[k]), int(k), int(st[r]), int(en[r + 1])) for r, k in enumerate(bi)]
    if first is not None and int(ids[0]) != first:
        bnds.append((int(first), int(ids[0]), 0, 0, int(en[0])))
    if last is not None and int(ids[-1]) != last and not causal:
        bnds.append((int(ids[-1]), int(last), n, int(st[-1]), n))
    heads = constraints.edge_tables(margin_sd, "head", keys)
    tails = constraints.edge_tables(margin_sd, "tail", keys)
    h_lo, h_hi = np.stack([a for a, _ in heads]), np.stack([b for _, b in heads])
    t_lo, t_hi = np.stack([a for a, _ in tails]), np.stack([b for _, b in tails])

    def widen(j: np.ndarray, tlo: np.ndarray, thi: np.ndarray) -> None:  # tlo / thi: [entry, len(j)]
        LO[:, j] = np.fmin(LO[:, j], tlo)
        HI[:, j] = np.fmax(HI[:, j], thi)

    for a, b, k, r0, r1 in bnds:
        w = (windows or {}).get(transition_key(a, b), {})  # late_ms / early_ms (ms), skipped (ids)
        tb = t_ns[k] if k < n else t_ns[-1] + 1
        # causal: a sample cannot know of a boundary that comes after it (no late window)
        for win_ms, lo_i, hi_i, (tlo, thi), s in ((0.0 if causal else w.get("late_ms", default_ms), r0, k,
                                                   (h_lo, h_hi), b),
                                                  (w.get("early_ms", default_ms), k, r1, (t_lo, t_hi), a)):
            if win_ms <= 0 or s not in pos or hi_i <= lo_i:
                continue
            d = np.abs(t_ns[lo_i:hi_i] - tb).astype(float)
            sel = d < win_ms * 1e6
            if not sel.any():
                continue
            j = np.flatnonzero(sel) + lo_i
            row = np.searchsorted(W, win_ms * 1e6 - d[sel])  # smallest window covering L - d
            widen(j, tlo[:, row, pos[s]], thi[:, row, pos[s]])
            for c in w.get("skipped", ()):  # subtasks the prediction jumped over: whole envelopes
                if int(c) in pos:
                    widen(j, tlo[:, -1, pos[int(c)]][:, None], thi[:, -1, pos[int(c)]][:, None])
    if sequence and min_duration_s:
        # overstay: a predicted run of ``a`` that has lasted e > the shortest demonstrated ``a``
        # means the next subtasks of the sequence may have begun up to e - min(a) ago (causal:
        # only the time elapsed since the run began is used)
        seq = [int(x) for x in sequence]
        for r0, r1 in zip(st, en, strict=True):
            a = int(ids[r0])
            if a not in seq:
                continue
            e = (t_ns[r0:r1] - t_ns[r0]).astype(float) - min_duration_s.get(a, np.inf) * 1e9
            for nxt in seq[seq.index(a) + 1:]:
                sel = e > 0
                if not sel.any() or nxt not in pos:
                    break
                j = np.flatnonzero(sel) + r0
                row = np.searchsorted(W, e[sel])
                widen(j, h_lo[:, row, pos[nxt]], h_hi[:, row, pos[nxt]])
                e = e - min_duration_s.get(nxt, np.inf) * 1e9
    return [(b, LO[p], HI[p]) for p, (b, _, _) in enumerate(base)]


def detect_violations(track: Track, subtask_ids: np.ndarray, constraints: SubtaskConstraints,
                      margin_sd: float | dict[str, float], *, persistence_ms: float = DEFAULT_PERSISTENCE_MS,
                      tolerance_ms: float = DEFAULT_TOLERANCE_MS, first: int | None = None,
                      last: int | None = None, decoding: str = "offline",
                      windows: dict[str, dict[str, Any]] | None = None, edges: bool = True,
                      sequence: list[int] | None = None, min_duration_s: dict[int, float] | None = None) -> list[Violation]:
    """Violations of ``track`` given its per-sample subtask ids of ``decoding`` ("offline" or
    "causal", which the violations record), sorted by start time.

    ``first`` / ``last``: the task's first and last subtask (for the boundary tolerance at
    the log's ends). ``windows`` / ``tolerance_ms`` / ``sequence`` / ``min_duration_s``: which neighbouring envelopes
    are accepted near predicted boundaries (:func:`context_bounds`). ``edges=False`` is the former
    rule (within ``tolerance_ms`` of a boundary, the neighbour's *whole* envelope), kept for old
    model files.
    """
    subtask_ids = np.asarray(subtask_ids, np.int64)
    t = track.t_ns
    dt = int(np.median(np.diff(t))) if len(t) > 1 else 0
    min_ns = persistence_ms * 1e6
    out: list[Violation] = []
    if edges:
        env = context_bounds(t, subtask_ids, constraints, margin_sd, windows=windows, default_ms=tolerance_ms,
                             first=first, last=last, sequence=sequence,
                             min_duration_s=min_duration_s, causal=decoding == "causal")
    else:
        alt = neighbour_subtask(t, subtask_ids, tolerance_ms, first, last)
        env = [(b, np.fmin(lo, lo2), np.fmax(hi, hi2)) for (b, lo, hi), (_, lo2, hi2) in
               zip(sample_bounds(constraints, margin_sd, subtask_ids), sample_bounds(constraints, margin_sd, alt),
                   strict=True)]
    shared: dict[tuple[int, str], Any] = {}  # one velocity per arm for vx / vy / vz / speed
    for b, lo, hi in env:
        v = parameter_values(track, b["arm"], b["parameter"], shared)
        if v is None:
            continue
        with np.errstate(invalid="ignore"):
            masks = (("lower", v < lo, lo, np.minimum), ("upper", v > hi, hi, np.maximum))
        step = STEP_BY_UNIT.get(b["unit"], _STEP_DEFAULT)
        for bound, mask, lim, red in masks:
            if not mask.any():
                continue
            exc = (lim - v) if bound == "lower" else (v - lim)
            # persistence is a property of the signal: a run of consecutive out-of-bounds samples
            # that lasts persistence_ms is one violation, from its first sample to its last, even
            # where the subtask in force changes inside it (a dive that starts in "Grabbing" and
            # is still out of bounds when the context switches is one incident naming both)
            ost, oen, oval = runs(mask)
            ok = oval.astype(bool)
            ost, oen = ost[ok], oen[ok]
            long = (t[oen - 1] - t[ost] + dt) >= min_ns
            st, en = ost[long], oen[long]
            if len(st) == 0:
                continue
            # the extreme of each run over its own samples (reduceat over the starts alone would run
            # on to the next run's start, through the in-bounds samples between them)
            ext = np.array([red.reduce(v[a:e]) for a, e in zip(st.tolist(), en.tolist(), strict=True)])
            for a, e, x in zip(st.tolist(), en.tolist(), ext.tolist(), strict=True):
                ids = subtask_ids[a:e]
                seq = ids[np.r_[True, ids[1:] != ids[:-1]]].tolist()
                # as a person reads them: "unlabelled", never "-1"; "G12 Reaching for needle with left hand"
                names = tuple(readable_label(constraints.subtask_name(int(i)), int(i)) for i in seq)
                s = int(seq[0])
                out.append(Violation(b["parameter"], b["arm"], s, names[0], bound, float(lim[a]), float(x),
                                     b["unit"], float(b["margin_sd"]), decoding, int(t[a]), int(t[e - 1]),
                                     excess_steps(t[a:e], exc[a:e], step), names))
    out.sort(key=lambda x: (x.start_ns, x.arm, x.parameter))
    return out


def summarize(violations: list[Violation]) -> dict[str, dict[str, int]]:
    """Counts by subtask name and by ``arm parameter``."""
    by_sub: dict[str, int] = {}
    by_par: dict[str, int] = {}
    for v in violations:
        by_sub[v.subtask_name] = by_sub.get(v.subtask_name, 0) + 1
        k = f"{v.arm} {v.parameter}"
        by_par[k] = by_par.get(k, 0) + 1
    return {"by_subtask": by_sub, "by_parameter": by_par}


__all__ = ["DEFAULT_PERSISTENCE_MS", "DEFAULT_TOLERANCE_MS", "STEP_BY_UNIT", "Violation", "context_bounds", "detect_violations", "excess_steps", "neighbour_subtask", "sample_bounds", "summarize", "transition_key"]

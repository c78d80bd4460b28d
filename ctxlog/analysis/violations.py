"""Context-specific violations: each sample checked against its subtask's envelope.

A violation is a run of consecutive samples of one (arm, parameter) outside ``[lower, upper]``
of the subtask in force (offline or causal segmentation), lasting at least ``persistence_ms``
(default 10 ms, i.e. 10 samples at 1 kHz; the study used ~1000 samples). Runs are found by
run-length encoding of boolean masks with numpy; nothing loops over samples.

Boundary tolerance: a segmentation boundary is uncertain by a few hundred ms (the study reports
jitter up to 76 frames), so within ``tolerance_ms`` of a boundary between subtasks ``a`` and
``b`` a sample may lie in the union of the two envelopes. The log start (end) counts as a
boundary with the task's first (last) subtask when the segmentation starts (ends) elsewhere.
On the causal path this means a live monitor confirms an alarm ``tolerance_ms`` after it
starts (an alarm is withdrawn if a subtask change arrives within that time); the reported start
of a violation is still the first violating sample.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .constraints import SubtaskConstraints, parameter_values
from .features import Track, runs

DEFAULT_PERSISTENCE_MS = 10.0
DEFAULT_TOLERANCE_MS = 300.0
_NONE = np.iinfo(np.int64).min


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
    path: str  # "offline" | "causal"
    start_ns: int
    end_ns: int

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def metadata(self) -> dict[str, str]:
        """Event key/values as in docs/log-format.md (all strings)."""
        return {"parameter": self.parameter, "arm": self.arm, "subtask": str(self.subtask),
                "subtask_name": self.subtask_name, "bound": self.bound, "limit": f"{self.limit:.6g}",
                "extreme": f"{self.extreme:.6g}", "unit": self.unit, "margin_sd": f"{self.margin_sd:g}",
                "path": self.path, "duration_s": f"{self.duration_s:.4f}"}

    def message(self) -> str:
        cmp = "<" if self.bound == "lower" else ">"
        return (f"{self.arm} {self.parameter} {self.extreme:.4g} {self.unit} {cmp} {self.bound} bound "
                f"{self.limit:.4g} during '{self.subtask_name}' ({self.path}, {self.duration_s * 1e3:.0f} ms, "
                f"margin {self.margin_sd:g} sd)")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def sample_bounds(constraints: SubtaskConstraints, margin_sd: float | dict[str, float], subtask_ids: np.ndarray
                  ) -> list[tuple[dict[str, Any], np.ndarray, np.ndarray]]:
    """Per (arm, parameter) entry: (entry, lower[n], upper[n]) for the subtask of each sample
    (NaN where the subtask has no statistics, so nothing is flagged there)."""
    out = []
    for b in constraints.bounds(margin_sd):
        keys = np.array(sorted(int(s) for s in b["bounds"]), np.int64)
        lo_t = np.array([b["bounds"][str(s)][0] for s in keys])
        hi_t = np.array([b["bounds"][str(s)][1] for s in keys])
        if len(keys) == 0:
            continue
        j = np.clip(np.searchsorted(keys, subtask_ids), 0, len(keys) - 1)
        known = keys[j] == subtask_ids
        out.append((b, np.where(known, lo_t[j], np.nan), np.where(known, hi_t[j], np.nan)))
    return out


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


def detect_violations(track: Track, subtask_ids: np.ndarray, constraints: SubtaskConstraints,
                      margin_sd: float | dict[str, float], *, persistence_ms: float = DEFAULT_PERSISTENCE_MS,
                      tolerance_ms: float = DEFAULT_TOLERANCE_MS, first: int | None = None,
                      last: int | None = None, path: str = "offline") -> list[Violation]:
    """Violations of ``track`` given its per-sample subtask ids, sorted by start time.

    ``first`` / ``last``: the task's first and last subtask (for the boundary tolerance at
    the log's ends).
    """
    subtask_ids = np.asarray(subtask_ids, np.int64)
    t = track.t_ns
    dt = int(np.median(np.diff(t))) if len(t) > 1 else 0
    min_ns = persistence_ms * 1e6
    out: list[Violation] = []
    alt = neighbour_subtask(t, subtask_ids, tolerance_ms, first, last)
    alt_bounds = sample_bounds(constraints, margin_sd, alt)
    for (b, lo, hi), (_, lo2, hi2) in zip(sample_bounds(constraints, margin_sd, subtask_ids), alt_bounds,
                                          strict=True):
        lo = np.fmin(lo, lo2)
        hi = np.fmax(hi, hi2)
        v = parameter_values(track, b["arm"], b["parameter"])
        if v is None:
            continue
        with np.errstate(invalid="ignore"):
            masks = (("lower", v < lo, lo, np.minimum), ("upper", v > hi, hi, np.maximum))
        for bound, mask, lim, red in masks:
            if not mask.any():
                continue
            key = np.where(mask, subtask_ids, _NONE)
            st, en, val = runs(key)
            ext = red.reduceat(v, st)
            sel = val != _NONE
            st, en, val, ext = st[sel], en[sel], val[sel], ext[sel]
            dur = t[en - 1] - t[st] + dt
            keep = dur >= min_ns
            for a, e, s, x in zip(st[keep], en[keep], val[keep], ext[keep], strict=True):
                out.append(Violation(b["parameter"], b["arm"], int(s), constraints.names_.get(int(s), str(s)),
                                     bound, float(lim[a]), float(x), b["unit"], float(b["margin_sd"]), path,
                                     int(t[a]), int(t[e - 1])))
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


__all__ = ["DEFAULT_PERSISTENCE_MS", "DEFAULT_TOLERANCE_MS", "Violation", "detect_violations", "neighbour_subtask", "sample_bounds", "summarize"]

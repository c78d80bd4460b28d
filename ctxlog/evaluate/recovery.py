"""Recovery of the causal context after a perturbation: how long until it re-synchronises.

    python -m ctxlog.evaluate.recovery LOGS... [--offsets 0.1,0.5,0.9] [--json] [--markdown]

For every subject, the segmenters are fitted on the other subjects' fault-free logs (leave one
subject out) and run causally (forward filter, past samples only) on each held-out log twice:
as recorded and with one fault injected in memory (:func:`ctxlog.faults.faulty_kinematics`:
the same perturbation ``ctxlog inject`` writes, joints and orientation recomputed by the
simulator's inverse kinematics). Faults start at ``--offsets`` fractions of every ground-truth
subtask span. Per run:

- ``diverged``: the faulty log's causal context differs from the fault-free one somewhere;
- ``disturbed_s``: how long it differs in all (s);
- ``lead_s``: from the fault's start to the first difference (s; NaN without one); never < 0
  on the causal decoding, which cannot see the fault coming;
- ``resync_s``: from the end of the fault to the end of the last difference (s; 0 when the
  context agrees again by the time the fault ends). The causal filter is deterministic, so any
  later difference is the fault's doing;
- ``resynced``: False when the context still differs at the end of the log (then ``resync_s``
  is a lower bound: the time left in the log);
- ``observed_s``: how much log there is after the fault (s). A fault that lasts to the end of
  the log (0 s) has no recovery to measure: such runs are counted apart (``to_log_end``) and
  left out of the re-sync statistics.

The reference is the fault-free log's causal context, not the ground truth: the question is
how long the fault's effect lasts, apart from the segmenter's ordinary errors.

Three segmenters, all with ``ctxlog learn``'s boosted emissions and relative features: ``monitor``
(``learn``'s default: every signal, the grasper read only where the grasper-free context finds it
plausible), ``grasper-free`` (``learn --segment-exclude grasper``: without the grasper and the jaw
joints that mirror it) and ``all signals`` (``learn --no-grasper-gate``: the grasper read
everywhere), so the grasper's and the gate's shares are visible.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.features import Track, grasper_joints, labels_of, load_track, runs
from ..analysis.segment import MONITOR_PARAMS, HSMMSegmenter
from ..faults import FaultSpec, Window, faulty_kinematics

# The perturbations of the study: (label, kind, magnitude, duration s, mode). A 2 cm jump is the
# "harmless" one of issue #17; 5 cm is the sample log F3_jump's; the grasper forced open (1.2
# rad, ramp 0.3 s) and closed (0.1 rad, step) are the campaign's.
DEFAULT_FAULTS: tuple[tuple[str, str, float, float, str], ...] = (
    ("jump 2 cm 0.35 s", "jump", 0.02, 0.35, "step"),
    ("jump 5 cm 0.35 s", "jump", 0.05, 0.35, "step"),
    ("grasper open 1.2 rad 1 s", "grasper", 1.2, 1.0, "ramp"),
    ("grasper closed 0.1 rad 1 s", "grasper", 0.1, 1.0, "step"),
)
DEFAULT_OFFSETS = (0.1, 0.5, 0.9)


@dataclass
class RecoveryRun:
    """One fault on one held-out log; times in s."""

    log: str
    subject: str
    segmenter: str
    fault: str
    subtask: int
    subtask_name: str
    offset_frac: float
    start_ns: int
    end_ns: int
    diverged: bool
    disturbed_s: float
    lead_s: float
    resync_s: float
    resynced: bool
    observed_s: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def resync_time(t_ns: np.ndarray, clean: np.ndarray, faulty: np.ndarray, end_ns: int
                ) -> tuple[bool, float, float, bool, int | None]:
    """(diverged, disturbed s, re-sync s after ``end_ns``, re-synchronised by the log's end,
    time of the first difference in ns or None) of a faulty causal context against the
    fault-free one (per-sample ids, times ``t_ns``)."""
    diff = np.asarray(clean) != np.asarray(faulty)
    dt = float(np.median(np.diff(t_ns))) / 1e9 if len(t_ns) > 1 else 0.0
    if not diff.any():
        return False, 0.0, 0.0, True, None
    where = np.flatnonzero(diff)
    last = int(where[-1])
    resync = max(0.0, (float(t_ns[last]) - end_ns) / 1e9 + dt)
    return True, float(diff.sum()) * dt, resync, last < len(diff) - 1, int(t_ns[where[0]])


def _observed_s(t_ns: np.ndarray, end_ns: int) -> float:
    """Log left after a fault ending at ``end_ns`` (s, to the end of the last sample); 0 when
    the fault lasts to the end."""
    if end_ns > t_ns[-1]:
        return 0.0
    dt = float(np.median(np.diff(t_ns))) / 1e9 if len(t_ns) > 1 else 0.0
    return (int(t_ns[-1]) - end_ns) / 1e9 + dt


def _specs(track: Track, faults: Sequence[tuple[str, str, float, float, str]], offsets: Sequence[float]
           ) -> list[tuple[str, int, float, FaultSpec]]:
    st, _, v = runs(track.labels)  # type: ignore[arg-type]
    occ: dict[int, int] = {}
    out = []
    for k, sid in enumerate(v.tolist()):
        if sid < 0:
            continue
        o = occ.get(sid, 0)
        occ[sid] = o + 1
        for off in offsets:
            for fi, (label, kind, mag, dur, mode) in enumerate(faults):
                seed = 1000 * k + 10 * fi + round(100 * off)  # a jump direction of its own per run
                spec = FaultSpec(kind, mag, Window(subtask=int(sid), occurrence=o, offset_frac=float(off),
                                                   duration_s=dur), mode=mode, ramp_s=0.3, seed=seed)
                out.append((label, int(sid), float(off), spec))
    return out


def _segmenters(train: list[Track]) -> dict[str, HSMMSegmenter]:
    jaw = [f"joint:{j}" for j in grasper_joints(train)]
    y = labels_of(train)
    return {"monitor": HSMMSegmenter(**MONITOR_PARAMS).fit(train, y),  # as ctxlog learn fits it
            "grasper-free": HSMMSegmenter(**{**MONITOR_PARAMS, "exclude": ["grasper", *jaw],
                                             "grasper_gate": False}).fit(train, y),
            "all signals": HSMMSegmenter(**{**MONITOR_PARAMS, "grasper_gate": False}).fit(train, y)}


def recovery_study(paths: Sequence[str | Path], *, faults: Sequence[tuple[str, str, float, float, str]] = DEFAULT_FAULTS,
                   offsets: Sequence[float] = DEFAULT_OFFSETS,
                   on_progress: Callable[[str], None] | None = None) -> list[RecoveryRun]:
    """Every fault at every offset of every subtask span of every fault-free labelled log in
    ``paths``, leave one subject out (see the module docstring)."""
    tracks = [t for t in (load_track(p) for p in paths) if t.labels is not None]
    out: list[RecoveryRun] = []
    for s in sorted({t.subject for t in tracks}):
        segs = _segmenters([t for t in tracks if t.subject != s])
        for t in (t for t in tracks if t.subject == s):
            clean = {name: seg.predict_causal(t) for name, seg in segs.items()}
            for label, sid, off, spec in _specs(t, faults, offsets):
                kin, win = faulty_kinematics(t.path, spec)
                ft = dataclasses.replace(t, arms={**t.arms, spec.arm: kin})
                for name, seg in segs.items():
                    d, dist, rs, ok, first = resync_time(t.t_ns, clean[name], seg.predict_causal(ft), win.end_ns)
                    lead = float("nan") if first is None else (first - win.start_ns) / 1e9
                    out.append(RecoveryRun(Path(t.path).stem, s, name, label, sid, t.label_names.get(sid, str(sid)),
                                           off, win.start_ns, win.end_ns, d, dist, lead, rs, ok,
                                           _observed_s(t.t_ns, win.end_ns)))
            if on_progress:
                on_progress(f"{Path(t.path).stem}: {sum(r.log == Path(t.path).stem for r in out)} runs")
    return out


def summarize(rows: Sequence[RecoveryRun]) -> list[dict[str, Any]]:
    """Per (segmenter, fault, subtask) and per (segmenter, fault) over all subtasks: runs, share
    diverged, re-sync time median / p90 / max (s) over the runs with log left after the fault,
    those not re-synchronised by the log's end, and the runs whose fault lasts to the log's end."""
    groups: dict[tuple[str, str, str], list[RecoveryRun]] = {}
    for r in rows:
        groups.setdefault((r.segmenter, r.fault, r.subtask_name), []).append(r)
        groups.setdefault((r.segmenter, r.fault, "all subtasks"), []).append(r)
    out = []
    for (seg, fault, sub), rs in groups.items():
        seen = [r for r in rs if r.observed_s > 0]
        x = np.array([r.resync_s for r in seen]) if seen else np.full(1, np.nan)
        out.append({"segmenter": seg, "fault": fault, "subtask": sub, "runs": len(rs),
                    "diverged": sum(r.diverged for r in rs), "median_s": float(np.median(x)),
                    "p90_s": float(np.quantile(x, 0.9)), "max_s": float(x.max()),
                    "not_resynced": sum(not r.resynced for r in seen), "to_log_end": len(rs) - len(seen)})
    return out


def markdown(summary: Sequence[dict[str, Any]]) -> str:
    lines = ["| segmenter | fault | subtask | runs | diverged | re-sync median s | p90 s | max s | not re-synced "
             "| fault to log end |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        lines.append(f"| {r['segmenter']} | {r['fault']} | {r['subtask']} | {r['runs']} | {r['diverged']} | "
                     f"{r['median_s']:.2f} | {r['p90_s']:.2f} | {r['max_s']:.2f} | {r['not_resynced']} | "
                     f"{r['to_log_end']} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ctxlog.evaluate.recovery", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", type=Path, help="fault-free labelled simulated logs (.mcap)")
    ap.add_argument("--offsets", default=",".join(f"{o:g}" for o in DEFAULT_OFFSETS),
                    help="fault starts, as fractions of each subtask span")
    ap.add_argument("--json", action="store_true", help="print every run and the summary as JSON")
    ap.add_argument("--markdown", action="store_true", help="print the summary as a Markdown table")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = recovery_study(a.logs, offsets=[float(x) for x in a.offsets.split(",") if x],
                          on_progress=None if a.json else lambda m: print(m, flush=True))
    summ = summarize(rows)
    if a.json:
        print(json.dumps({"runs": [r.to_dict() for r in rows], "summary": summ}, indent=1))
        return 0
    if a.markdown:
        print(markdown(summ))
    else:
        for r in summ:
            print(f"{r['segmenter']:11s} {r['fault']:28s} {r['subtask']:26s} runs {r['runs']:3d} diverged "
                  f"{r['diverged']:3d}  re-sync median {r['median_s']:.2f} s p90 {r['p90_s']:.2f} s max "
                  f"{r['max_s']:.2f} s  not re-synced {r['not_resynced']}  to log end {r['to_log_end']}")
    print(f"{len(rows)} runs in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

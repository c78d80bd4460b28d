"""Executional-error detection scored on real labelled logs, with the published protocol.

Protocol (as the kinematics-only and multimodal detectors on JIGSAWS Suturing / Needle Passing):
kinematics sampled at 5 Hz (every 6th 30 Hz frame), windows of 10 samples (2 s) every 6 samples
(1.2 s). Only samples inside labelled gesture clips count: a window with no labelled sample is
not scored, a window is erroneous when one of its labelled samples lies in an erroneous clip,
and it is predicted erroneous when the detector flags one of its labelled samples. Metrics:
F1, precision, recall, accuracy and Matthews' correlation (MCC) over windows; per gesture clip
(a clip is predicted erroneous when any of its samples is flagged); recall per error type.

Folds: leave one subject out; everything learned (segmenter, envelope, forests, thresholds) is
fitted on the other subjects only, and the detector's threshold by an inner leave-one-subject-out
on those (nested). Rows: ctxlog's detector and the study-style min/max monitor, each causal and
offline, each with ctxlog's own segmentation and with the ground-truth gestures ("oracle"), and
the trivial predictor that calls every window erroneous.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.errors import ExecutionalErrorDetector, MinMaxErrorMonitor, matthews
from ..analysis.features import UNLABELLED, load_track, with_jaw_joints
from ..analysis.labelcheck import shared_boundaries
from ..analysis.loso import choose_normalize
from ..analysis.segment import MONITOR_PARAMS, frame_accuracy, make_segmenter, segment_overlap
from ..analysis.threads import map_threads
from ..errors import InputError
from ..log import LogReader, Topic

SAMPLE_STEP = 6  # 30 Hz frames per 5 Hz sample
WINDOW = 10  # samples per window (2 s)
STRIDE = 6  # samples between window starts (1.2 s)


def window_samples(n_frames: int, step: int = SAMPLE_STEP, size: int = WINDOW, stride: int = STRIDE
                   ) -> list[np.ndarray]:
    """Frame indices (0-based, 30 Hz) of the samples of every full window of a trial."""
    samples = np.arange(0, n_frames, step)
    return [samples[s:s + size] for s in range(0, len(samples) - size + 1, stride)]


def score_windows(truth: np.ndarray, flagged: np.ndarray, **kw: int) -> tuple[np.ndarray, np.ndarray]:
    """(truth, prediction) per scored window from per-frame error labels (1 / 0 / -1 unlabelled)
    and per-frame flags; see the module docstring for the rule."""
    truth = np.asarray(truth)
    flagged = np.asarray(flagged, bool)
    ys, ps = [], []
    for w in window_samples(len(truth), **kw):
        lab = truth[w] >= 0
        if not lab.any():
            continue
        ys.append(bool((truth[w][lab] == 1).any()))
        ps.append(bool(flagged[w][lab].any()))
    return np.array(ys, bool), np.array(ps, bool)


def metrics(y: np.ndarray, p: np.ndarray) -> dict[str, float]:
    """F1, precision, recall, accuracy, MCC (NaN where undefined) and counts."""
    y = np.asarray(y, bool)
    p = np.asarray(p, bool)
    tp, tn = int(np.sum(y & p)), int(np.sum(~y & ~p))
    fp, fn = int(np.sum(~y & p)), int(np.sum(y & ~p))
    n = tp + tn + fp + fn
    prec = tp / (tp + fp) if tp + fp else math.nan
    rec = tp / (tp + fn) if tp + fn else math.nan
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else math.nan
    return {"f1": f1, "precision": prec, "recall": rec, "accuracy": (tp + tn) / n if n else math.nan,
            "mcc": matthews(y, p), "n": n, "positives": tp + fn, "tp": tp, "fp": fp, "fn": fn, "tn": tn}


@dataclass
class Clip:
    start: int  # frame index (0-based, 30 Hz), inclusive
    end: int  # exclusive
    gesture: str
    error: int
    types: tuple[str, ...]


def read_clips(path: str | Path, t_ns: np.ndarray) -> list[Clip]:
    """The ``/labels/error_clips`` events of a log, as sample ranges of ``t_ns``."""
    with LogReader(path) as r:
        if not r.has(Topic.LABEL_ERROR_CLIPS):
            return []
        evs = r.events(Topic.LABEL_ERROR_CLIPS)
    out = []
    for e in evs:
        a = int(np.searchsorted(t_ns, e.start_ns))
        b = int(np.searchsorted(t_ns, e.end_ns, side="right"))
        types = tuple(x for x in e.metadata.get("error_types", "").split(";") if x)
        out.append(Clip(a, b, e.metadata.get("gesture", ""), int(e.metadata.get("error", "0")), types))
    return out


@dataclass
class ErrorEvaluation:
    """Everything ``ctxlog evaluate --errors`` reports (JSON-ready with :meth:`to_dict`)."""

    task: str
    rows: dict[str, dict[str, Any]] = field(default_factory=dict)  # row name -> pooled metrics
    per_subject: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    per_trial: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    per_clip: dict[str, dict[str, float]] = field(default_factory=dict)
    type_recall: dict[str, dict[str, float]] = field(default_factory=dict)
    segmentation: dict[str, dict[str, float]] = field(default_factory=dict)  # trial -> overlap etc.
    thresholds: dict[str, dict[str, float]] = field(default_factory=dict)  # subject -> mode -> threshold
    segmenter_choice: dict[str, dict[str, Any]] = field(default_factory=dict)  # subject -> nested choice
    label_copies: list[str] = field(default_factory=list)  # pairs of logs sharing their label boundaries
    windows: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = field(default_factory=dict, repr=False)
    clips: dict[str, list[tuple[Clip, bool]]] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "rows": self.rows, "per_subject": self.per_subject,
                "per_trial": self.per_trial, "per_clip": self.per_clip, "type_recall": self.type_recall,
                "segmentation": self.segmentation, "thresholds": self.thresholds,
                "segmenter_choice": self.segmenter_choice, "label_copies": self.label_copies}


ROWS = ("ctxlog detector, causal, own segmentation", "ctxlog detector, offline, own segmentation",
        "ctxlog detector, causal, oracle gestures", "ctxlog detector, offline, oracle gestures",
        "min/max monitor, causal, own segmentation", "min/max monitor, offline, own segmentation",
        "min/max monitor, causal, oracle gestures", "all windows erroneous")


def _finish(ev: ErrorEvaluation) -> ErrorEvaluation:
    for row, per in ev.windows.items():
        y = np.concatenate([v[0] for v in per.values()]) if per else np.zeros(0, bool)
        p = np.concatenate([v[1] for v in per.values()]) if per else np.zeros(0, bool)
        ev.rows[row] = metrics(y, p)
        ev.per_trial[row] = {k: metrics(*v) for k, v in per.items()}
        subs: dict[str, list[str]] = {}
        for k in per:
            subs.setdefault(k.rsplit("_", 1)[-1][:1], []).append(k)
        ev.per_subject[row] = {s: metrics(np.concatenate([per[k][0] for k in ks]),
                                          np.concatenate([per[k][1] for k in ks])) for s, ks in sorted(subs.items())}
    for row, cl in ev.clips.items():
        ev.per_clip[row] = metrics(np.array([c.error == 1 for c, _ in cl], bool), np.array([f for _, f in cl], bool))
        types = sorted({t for c, _ in cl for t in c.types})
        ev.type_recall[row] = {t: float(np.mean([f for c, f in cl if t in c.types])) for t in types}
    return ev


# the monitor's segmenter, as `ctxlog learn` fits it by default (its normalization fixed: no inner choice)
MONITOR_SEGMENTER: dict[str, Any] = {**MONITOR_PARAMS, "normalize": "none"}


def evaluate_errors(paths: Sequence[str | Path], *, segmenter_params: dict[str, Any] | None = None,
                    detector_params: dict[str, Any] | None = None, margin_sd: float = 0.0,
                    on_progress: Callable[[str], None] | None = None, task: str | None = None,
                    workers: int | None = None) -> ErrorEvaluation:
    """Leave-one-subject-out evaluation on labelled logs of one task (see the module docstring).

    Unless ``segmenter_params`` sets ``normalize``, each fold's segmenter normalization is chosen
    by :func:`choose_normalize` on that fold's training subjects (nested). ``workers``: folds
    fitted at a time, on threads (None: one per CPU; the same figures)."""
    tracks = [load_track(p) for p in paths]
    usable = [t for t in tracks if t.errors is not None and t.labels is not None]
    if len(usable) < 2:
        raise InputError(f"error evaluation needs logs with /labels/error and /labels/gesture; "
                         f"{len(usable)} of {len(tracks)} have both")
    subjects = sorted({t.subject for t in usable})
    if len(subjects) < 2:
        raise InputError(f"leave-one-subject-out needs at least 2 subjects, got {subjects}")
    seg_params = dict(segmenter_params or MONITOR_SEGMENTER)
    if "exclude" in seg_params:
        seg_params["exclude"] = with_jaw_joints(seg_params["exclude"], usable)
    ev = ErrorEvaluation(task or usable[0].meta.get("task", Path(usable[0].path).stem.rsplit("_", 1)[0]))
    # a transcription copied onto another trial scores (and trains) the detector on clips cut at
    # another recording's boundaries: said in the report, the logs are the user's to drop
    ev.label_copies = [c.message() for c in shared_boundaries(usable)]
    ev.windows = {r: {} for r in ROWS}
    ev.clips = {r: [] for r in ROWS}

    def fold(s: str) -> dict[str, Any]:
        """Fit on the other subjects, score subject ``s``'s logs (merged into ``ev`` in order)."""
        train = [t for t in usable if t.subject != s]
        test = [t for t in usable if t.subject == s]
        gtr = [t.labels for t in train]
        etr = [t.errors for t in train]
        out: dict[str, Any] = {"choice": None, "segmentation": {}, "windows": {r: {} for r in ROWS},
                               "clips": {r: [] for r in ROWS}}
        fold_params = dict(seg_params)
        if "normalize" not in seg_params:
            fold_params["normalize"], inner = choose_normalize(train, seg_params, workers=1)
            out["choice"] = {"normalize": fold_params["normalize"], "inner_causal_overlap": inner}
        seg = make_segmenter("hmm", **fold_params).fit(train, gtr)  # type: ignore[arg-type]
        det = ExecutionalErrorDetector(**(detector_params or {})).fit(train, gtr, etr)  # type: ignore[arg-type]
        mm = MinMaxErrorMonitor(margin_sd=margin_sd).fit(train, gtr, etr)  # type: ignore[arg-type]
        out["thresholds"] = dict(det.threshold_)
        for t in test:
            name = Path(t.path).stem
            off, cau = seg.predict_both(t)
            gt = t.labels
            assert gt is not None and t.errors is not None
            lab = gt != UNLABELLED
            out["segmentation"][name] = {"overlap": segment_overlap(off, gt), "causal_overlap": segment_overlap(cau, gt),
                                         "accuracy": frame_accuracy(off, gt), "causal_accuracy": frame_accuracy(cau, gt),
                                         "labelled_fraction": float(lab.mean())}
            flags = {
                ROWS[0]: det.predict(t, cau, causal=True), ROWS[1]: det.predict(t, off, causal=False),
                ROWS[2]: det.predict(t, gt, causal=True), ROWS[3]: det.predict(t, gt, causal=False),
                ROWS[4]: mm.predict(t, cau, causal=True), ROWS[5]: mm.predict(t, off, causal=False),
                ROWS[6]: mm.predict(t, gt, causal=True), ROWS[7]: np.ones(len(t), bool)}
            idx = t.frame_index(30.0)
            truth = t.errors[idx]
            clips = read_clips(t.path, t.t_ns)
            for row, f in flags.items():
                out["windows"][row][name] = score_windows(truth, f[idx])
                out["clips"][row] += [(c, bool(f[c.start:c.end].any())) for c in clips]
        return out

    def done(k: int, _total: int) -> None:
        if on_progress:
            on_progress(f"subject {subjects[k - 1]}")

    # the folds side by side on threads (each fit is deterministic: the same figures as one at a time)
    for s, got in zip(subjects, map_threads(fold, subjects, workers, on_done=done), strict=True):
        if got["choice"] is not None:
            ev.segmenter_choice[s] = got["choice"]
        ev.thresholds[s] = got["thresholds"]
        ev.segmentation.update(got["segmentation"])
        for r in ROWS:
            ev.windows[r].update(got["windows"][r])
            ev.clips[r] += got["clips"][r]
    return _finish(ev)


def pooled(evs: Sequence[ErrorEvaluation], name: str = "pooled") -> ErrorEvaluation:
    """Several tasks' evaluations as one (windows and clips concatenated)."""
    ev = ErrorEvaluation(name)
    ev.windows = {r: {k: v for e in evs for k, v in e.windows.get(r, {}).items()} for r in ROWS}
    ev.clips = {r: [c for e in evs for c in e.clips.get(r, [])] for r in ROWS}
    for e in evs:
        ev.segmentation.update(e.segmentation)
    return _finish(ev)


def markdown_table(evs: Sequence[ErrorEvaluation]) -> str:
    """The window table (one block per task) as Markdown."""
    lines = ["| task | row | window F1 | precision | recall | accuracy | MCC | windows (erroneous) | clip F1 | clip MCC |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for e in evs:
        for r in ROWS:
            m, c = e.rows[r], e.per_clip.get(r, {})
            lines.append(f"| {e.task} | {r} | {m['f1']:.3f} | {m['precision']:.3f} | {m['recall']:.3f} | "
                         f"{m['accuracy']:.3f} | {m['mcc']:.3f} | {m['n']} ({m['positives']}) | "
                         f"{c.get('f1', math.nan):.3f} | {c.get('mcc', math.nan):.3f} |")
    return "\n".join(lines)


__all__ = ["ROWS", "ErrorEvaluation", "evaluate_errors", "markdown_table", "metrics", "pooled", "report_markdown",
           "score_windows", "window_samples"]


def report_markdown(evs: Sequence[ErrorEvaluation]) -> str:
    """errors.md: the window table, per subject, per error type, segmentation per trial."""
    out = ["# Executional errors on real labelled logs (leave one subject out)", "",
           "Windows of 2 s at 5 Hz every 1.2 s; only samples inside labelled clips count. "
           "Clip columns score each gesture clip (erroneous when any of its samples is flagged).", "",
           markdown_table(evs), ""]
    main = ROWS[0]
    out += [f"## Per subject: {main}", "", "| task | subject | F1 | accuracy | MCC | windows (erroneous) |",
            "|---|---|---|---|---|---|"]
    for e in evs:
        for s, m in e.per_subject.get(main, {}).items():
            out.append(f"| {e.task} | {s} | {m['f1']:.3f} | {m['accuracy']:.3f} | {m['mcc']:.3f} | "
                       f"{m['n']} ({m['positives']}) |")
    out += ["", "## Clip recall per error type", "", "| task | row | " + " | ".join(
        sorted({t for e in evs for r in e.type_recall.values() for t in r})) + " |"]
    types = sorted({t for e in evs for r in e.type_recall.values() for t in r})
    out.append("|---|---|" + "---|" * len(types))
    for e in evs:
        for r in (ROWS[0], ROWS[1], ROWS[3], ROWS[4]):
            tr = e.type_recall.get(r, {})
            out.append(f"| {e.task} | {r} | " + " | ".join(f"{tr[t]:.2f}" if t in tr else "–" for t in types) + " |")
    out += ["", "## Segmentation per trial (labelled frames only; hmm, fitted without the trial's subject)", "",
            "| trial | overlap | causal overlap | frame accuracy | causal accuracy | labelled fraction |",
            "|---|---|---|---|---|---|"]
    seen = set()
    for e in evs:
        for k, sc in sorted(e.segmentation.items()):
            if k in seen:
                continue
            seen.add(k)
            out.append(f"| {k} | {sc['overlap']:.3f} | {sc['causal_overlap']:.3f} | {sc['accuracy']:.3f} | "
                       f"{sc['causal_accuracy']:.3f} | {sc['labelled_fraction']:.2f} |")
    for e in evs:
        for s, c in e.segmenter_choice.items():
            out.append(f"\n{e.task}, fold {s}: segmenter normalization {c['normalize']} (inner causal overlap "
                       + ", ".join(f"{k} {v:.3f}" for k, v in c["inner_causal_overlap"].items()) + ")")
    for e in evs:
        for note in e.label_copies:
            out.append(f"\n**Warning ({e.task}):** {note}")
    for e in evs:
        if e.segmentation and e.task != "pooled":
            ov = [s["overlap"] for s in e.segmentation.values()]
            co = [s["causal_overlap"] for s in e.segmentation.values()]
            out.append(f"\n{e.task}: mean overlap {np.mean(ov):.3f} (causal {np.mean(co):.3f}), "
                       f"worst {min(e.segmentation, key=lambda k: e.segmentation[k]['overlap'])} {min(ov):.3f}")
    return "\n".join(out) + "\n"

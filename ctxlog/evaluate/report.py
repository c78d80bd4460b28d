"""Campaign results -> detection tables (Markdown, CSV, JSON) and plots (PNG, matplotlib Agg).

Tables are per scenario x margin x truth source ("sim": the simulator's ``/truth/events``,
"vision": the vision detector's ``/ctxlog/failures``), with the study's four counts (failure
predicted correctly, false alarm, missed, correct no-failure), precision, recall, F1 and time to
react (mean, median, min, s). A separate table scores vision against the simulator.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from ..log import Analysis, Attachment, Key, LogReader, Topic, decoding_of, write_text_atomic
from ..sim.task import SUBTASKS
from . import analyzer
from . import risk as risk_eval
from .detection import Confusion, Outcome, VisionScore, confusion, score_vision
from .results import RunResult, margins_of, models_of, run_margins, scenarios_of


class StudyCell(TypedDict):
    """One cell of the study's detection table: counts of runs and the mean reaction time (s)."""

    tp: int
    fp: int
    fn: int
    tn: int
    react_mean_s: float


# The study's published tables (Yasar & Alemzadeh, DSN 2020), for side-by-side reporting.
STUDY: dict[tuple[str, str], StudyCell] = {
    ("sudden jump", "0"): {"tp": 10, "fp": 7, "fn": 0, "tn": 3, "react_mean_s": 1.7},
    ("block drop", "0"): {"tp": 6, "fp": 2, "fn": 0, "tn": 8, "react_mean_s": 14.4},
    ("block drop", "1"): {"tp": 6, "fp": 1, "fn": 0, "tn": 9, "react_mean_s": 11.4},
}
STUDY_SEGMENT_OVERLAP = 0.754  # debridement, the study's "Jaccard"
STUDY_JITTER_RANGE = (-69, 76)  # frames


@dataclass
class TableRow:
    scenario: str
    margin: str
    truth: str
    decoding: str  # "causal", "offline" or RISK_DECODING
    table: Confusion
    model: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "margin": self.margin, "truth": self.truth,
                Key.DECODING: self.decoding, "model": self.model, **self.table.to_dict()}


def _first_violation(m: dict[str, Any], decoding: str) -> int | None:
    v = m.get("violations", {})
    return int(v[decoding]["first_ns"]) if decoding in v else None


def _vision_first(m: dict[str, Any]) -> tuple[int | None, str]:
    f = m.get("vision_failures") or []
    if not f:
        return None, ""
    first = min(f, key=lambda x: x["t_ns"])
    return int(first["t_ns"]), str(first.get("type", ""))


def outcomes(results: Sequence[RunResult], margin: str, truth: str = "sim",
             decoding: str = "causal", model: str | None = None,
             alarms: dict[str, int | None] | None = None) -> list[Outcome]:
    """One :class:`Outcome` per successful run for ``margin``, truth source and decoding of the
    context (and model: None = the campaign's primary model). ``alarms`` (run id -> time, ns): score these alarms
    (the failure-risk model's) instead of the first violation; runs without one are skipped."""
    out = []
    for r in results:
        ms = run_margins(r, model)
        if r.error or margin not in ms:
            continue
        m = ms[margin]
        if truth == "sim":
            if not r.truth.available:
                continue
            fail, ftype = r.truth.t_ns, r.truth.type
        else:
            fail, ftype = _vision_first(m)
        onset = r.window.start_ns if r.window is not None else None
        after = None
        if alarms is not None:
            if r.run_id not in alarms:
                continue
            a = alarms[r.run_id]
            after = a if a is not None and onset is not None and a >= onset else None
            out.append(Outcome(r.run_id, r.scenario, fail, a, ftype, onset, after))
            continue
        if onset is not None and decoding in m.get("violations", {}):
            ts = [t for t in m["violations"][decoding].get("times_ns", []) if t >= onset]
            after = min(ts) if ts else None
        out.append(Outcome(r.run_id, r.scenario, fail, _first_violation(m, decoding), ftype, onset, after))
    return out


RISK_DECODING = "causal, risk-graded"  # the decoding of the risk-graded rows: causal, through the risk model


def detection_tables(results: Sequence[RunResult], truths: Sequence[str] = ("sim", "vision"),
                     decodings: Sequence[str] = ("causal",), model: str | None = None,
                     risk: dict[str, Any] | None = None) -> list[TableRow]:
    """Rows per scenario x margin x truth x decoding; ``risk`` (margin -> RiskCV of this model)
    adds rows with decoding :data:`RISK_DECODING` scoring the failure-risk model's
    cross-validated alarms."""
    rows = []
    name = model or (models_of(results) or [""])[0]
    for sc in scenarios_of(results):
        rs = [r for r in results if r.scenario == sc]
        for m in margins_of(results):
            for tr in truths:
                for p in decodings:
                    oc = outcomes(rs, m, tr, p, model)
                    if oc:
                        rows.append(TableRow(sc, m, tr, p, confusion(oc), name))
                if risk and m in risk:
                    oc = outcomes(rs, m, tr, "causal", model, alarms=risk[m].alarms)
                    if oc:
                        rows.append(TableRow(sc, m, tr, RISK_DECODING, confusion(oc), name))
    return rows


def has_steps(results: Sequence[RunResult]) -> bool:
    """Whether the campaign's summaries carry the causal violations the risk model needs."""
    return any("causal_violations" in m for r in results for m in r.margins.values())


def vision_scores(results: Sequence[RunResult]) -> dict[str, VisionScore]:
    """Vision vs simulator truth, per scenario (vision does not depend on the margin)."""
    out = {}
    for sc in [*scenarios_of(results), "all"]:
        rs = [r for r in results if (sc == "all" or r.scenario == sc) and not r.error
              and r.truth.available and r.margins]
        if not rs:
            continue
        first_m = [next(iter(r.margins.values())) for r in rs]
        out[sc] = score_vision([r.truth.t_ns for r in rs], [_vision_first(m)[0] for m in first_m])
    return out


def _f(x: float, nd: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def margin_label(m: str) -> str:
    try:
        return f"{float(m):g} sd"
    except ValueError:
        return m


def markdown_tables(rows: Sequence[TableRow], with_study: bool = True) -> str:
    head = ("| scenario | margin | truth | runs | failure predicted | false alarm | missed | "
            "correct no-failure | precision | recall | F1 | react mean / median / min (s) | "
            "alarm latency after onset, median (s) |\n"
            "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|\n")
    lines = []
    for r in rows:
        t, rs = r.table, r.table.react_stats()
        lines.append(f"| {r.scenario} | {margin_label(r.margin)} | {r.truth} | {t.n} | {t.tp} | {t.fp} | "
                     f"{t.fn} | {t.tn} | {_f(t.precision)} | {_f(t.recall)} | {_f(t.f1)} | "
                     f"{_f(rs['mean'], 2)} / {_f(rs['median'], 2)} / {_f(rs['min'], 2)} | "
                     f"{_f(float(np.median(t.latency_s)) if t.latency_s else float('nan'), 3)} |")
        st = STUDY.get((r.scenario, r.margin)) if with_study and r.truth == "vision" else None
        if st:
            c = Confusion(st["tp"], st["fp"], st["fn"], st["tn"])
            lines.append(f"| *study* | {margin_label(r.margin)} | vision | {c.n} | {c.tp} | {c.fp} | {c.fn} | "
                         f"{c.tn} | {_f(c.precision)} | {_f(c.recall)} | {_f(c.f1)} | "
                         f"{_f(st['react_mean_s'], 1)} (mean) | – |")
    return head + "\n".join(lines) + "\n"


def markdown_vision(vs: dict[str, VisionScore]) -> str:
    out = ("| scenario | runs | vision = truth failure | vision false failure | vision missed | "
           "both no failure | precision | recall | delay median (s) |\n"
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    for sc, v in vs.items():
        t = v.table
        d = np.asarray(v.delay_s, float)
        out += (f"| {sc} | {t.n} | {t.tp} | {t.fp} | {t.fn} | {t.tn} | {_f(t.precision)} | "
                f"{_f(t.recall)} | {_f(float(np.median(d)) if d.size else float('nan'))} |\n")
    return out


def csv_rows(rows: Sequence[TableRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["model", "scenario", "margin", "truth", Key.DECODING, "runs", "tp_failure_predicted", "fp_false_alarm",
                "fn_missed", "tn_correct_no_failure", "precision", "recall", "f1", "react_mean_s",
                "react_median_s", "react_min_s"])
    for r in rows:
        t, rs = r.table, r.table.react_stats()
        w.writerow([r.model, r.scenario, r.margin, r.truth, r.decoding, t.n, t.tp, t.fp, t.fn, t.tn,
                    f"{t.precision:.4f}", f"{t.recall:.4f}", f"{t.f1:.4f}", f"{rs['mean']:.3f}",
                    f"{rs['median']:.3f}", f"{rs['min']:.3f}"])
    return buf.getvalue()


# ------------------------------------------------------------------------------------------
# Plots


def _plt():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:  # type: ignore[no-untyped-def]
    part = path.with_name(path.stem + ".part.png")
    fig.savefig(part, dpi=110, bbox_inches="tight")
    os.replace(part, path)


def plot_confusions(rows: Sequence[TableRow], path: Path, truth: str = "sim") -> Path | None:
    sel = [r for r in rows if r.truth == truth and r.scenario != "none"]
    if not sel:
        return None
    plt = _plt()
    n = len(sel)
    cols = min(n, 3)
    nrow = math.ceil(n / cols)
    fig, axes = plt.subplots(nrow, cols, figsize=(3.3 * cols, 3.0 * nrow), squeeze=False)
    for ax, r in zip(axes.ravel(), sel, strict=False):
        t = r.table
        m = np.array([[t.tp, t.fn], [t.fp, t.tn]])
        ax.imshow(m, cmap="Blues", vmin=0, vmax=max(1, m.max()))
        for (i, j), v in np.ndenumerate(m):
            ax.text(j, i, str(v), ha="center", va="center", fontsize=13,
                    color="white" if v > m.max() / 2 else "black")
        ax.set_xticks([0, 1], ["pred. failure", "pred. none"])
        ax.set_yticks([0, 1], ["actual failure", "actual none"])
        ax.set_title(f"{r.scenario}, {margin_label(r.margin)}", fontsize=10)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(f"Monitor vs {'simulator' if truth == 'sim' else 'vision'} ground truth")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def plot_react(rows: Sequence[TableRow], path: Path, truth: str = "sim") -> Path | None:
    sel = [r for r in rows if r.truth == truth and r.table.react_s]
    if not sel:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    allv = np.concatenate([r.table.react_s for r in sel])
    bins = np.linspace(0, max(1.0, float(allv.max())), 25)
    for r in sel:
        ax.hist(r.table.react_s, bins=bins, alpha=0.55, label=f"{r.scenario}, {margin_label(r.margin)}")
    ax.set_xlabel("time to react: failure time - first violation (s)")
    ax.set_ylabel("runs")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def plot_trajectory(result: RunResult, path: Path, arm: str = "left") -> Path | None:
    """One faulty run: position z, grasper (and x, y) with the constraint bands of the subtask
    the causal monitor believed it was in, the fault window, violations and the failure."""

    ann = result.annotated_log
    if not ann or not Path(ann).exists():
        return None
    with LogReader(ann) as r:
        kin = r.kinematics(Topic.kinematics(arm))
        att = r.attachments()
        seg_topic = Analysis.SUBTASK_CAUSAL if r.has(Analysis.SUBTASK_CAUSAL) else Analysis.SUBTASK
        seg = r.labels(seg_topic) if r.has(seg_topic) else None
        viol = r.events(Analysis.VIOLATIONS) if r.has(Analysis.VIOLATIONS) else []
    bounds = json.loads(att[Attachment.BOUNDS]) if Attachment.BOUNDS in att else None
    plt = _plt()
    t0 = int(kin.t_ns[0])
    ts = (kin.t_ns - t0) / 1e9
    cols = kin.columns()
    params = [p for p in ("x", "y", "z", "grasper") if p in cols]
    fig, axes = plt.subplots(len(params), 1, figsize=(9, 1.9 * len(params)), sharex=True)
    sub = seg.at(kin.t_ns) if seg is not None else None
    for ax, p in zip(np.atleast_1d(axes), params, strict=True):
        scale = 1e3 if p in ("x", "y", "z") else 1.0
        ax.plot(ts, cols[p] * scale, lw=0.8, color="k")
        if bounds is not None and sub is not None:
            params_doc = (bounds.get("causal") or {}).get("parameters") or bounds.get("parameters", [])
            for b in params_doc:
                if b.get("parameter") != p or b.get("arm", arm) != arm:
                    continue
                lo = np.full(len(ts), np.nan)
                hi = np.full(len(ts), np.nan)
                for sid, (a, c) in b["bounds"].items():
                    mask = sub == int(sid)
                    lo[mask], hi[mask] = a, c
                ax.fill_between(ts, lo * scale, hi * scale, color="tab:green", alpha=0.2, step="mid",
                                label="constraint band")
        for v in viol:
            if v.metadata.get("parameter") == p and decoding_of(v.metadata, "causal") == "causal":
                ax.axvline((v.start_ns - t0) / 1e9, color="tab:orange", lw=0.6, alpha=0.7)
        w = result.window
        if w is not None:
            ax.axvspan((w.start_ns - t0) / 1e9, (w.end_ns - t0) / 1e9, color="tab:red", alpha=0.12)
        tf = result.truth.t_ns
        if tf:
            ax.axvline((tf - t0) / 1e9, color="tab:red", lw=1.5)
        ax.set_ylabel(f"{p} ({'mm' if scale == 1e3 else 'rad'})")
    ax.set_xlabel("time (s)")
    title = f"{Path(result.log).stem}: {result.scenario}"
    if result.truth.type:
        title += f" -> {result.truth.type} (red line)"
    np.atleast_1d(axes)[0].set_title(title + "; fault window shaded, violations orange", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------
# The whole report


def markdown_segmentation(seg: Sequence[Any]) -> str:
    """Mean segmentation scores per method and decoding, and the per-transition jitter."""
    out = ("| method | decoding | logs | coverage (study's Jaccard) | IoU Jaccard | transition Jaccard "
           "(±tol) | edit | F1@10 | F1@25 | F1@50 | jitter min / max (frames) |\n"
           "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|\n")
    for r in seg:
        m = r.mean()
        jt = r.jitter_table()
        mins = [v["min"] for v in jt.values() if not math.isnan(v["min"])]
        maxs = [v["max"] for v in jt.values() if not math.isnan(v["max"])]
        out += (f"| {r.method} | {r.decoding} | {len(r.logs)} | {100 * m['coverage']:.1f}% | "
                f"{100 * m['iou']:.1f}% | {100 * m['transition_jaccard']:.1f}% (±{r.tol_frames}) | "
                f"{m['edit']:.1f} | {100 * m['f1_10']:.1f} | {100 * m['f1_25']:.1f} | {100 * m['f1_50']:.1f} | "
                f"{min(mins) if mins else float('nan'):+.0f} / {max(maxs) if maxs else float('nan'):+.0f} |\n")
    out += (f"| *study* | offline | – | {100 * STUDY_SEGMENT_OVERLAP:.1f}% | – | – | – | – | – | – | "
            f"{STUDY_JITTER_RANGE[0]:+d} / {STUDY_JITTER_RANGE[1]:+d} |\n")
    return out


def markdown_jitter(r: Any, names: dict[int, str] | None = None) -> str:
    out = "| transition | n | matched | mean | min | max (frames) |\n|---|---:|---:|---:|---:|---:|\n"
    for k, v in sorted(r.jitter_table().items(), key=lambda kv: [int(x) for x in kv[0].split("->")]):
        a, b = (int(x) for x in k.split("->"))
        lab = f"{names.get(a, a)} → {names.get(b, b)}" if names else k
        out += f"| {lab} | {v['n']} | {v['matched']} | {_f(v['mean'], 1)} | {_f(v['min'], 0)} | {_f(v['max'], 0)} |\n"
    return out


def pick_trajectory(results: Sequence[RunResult]) -> RunResult | None:
    """A faulty run that ended in a failure the monitor predicted (else any failure)."""
    cands = [r for r in results if not r.error and r.fault and r.truth.failure
             and r.annotated_log and Path(r.annotated_log).exists()]
    if not cands:
        return None

    def score(r: RunResult) -> tuple[int, int, str]:
        m = next(iter(r.margins.values()))
        pred = int(_first_violation(m, "causal") is not None)
        return (-int(r.scenario == "block drop"), -pred, r.run_id)

    return sorted(cands, key=score)[0]


def write_report(out: Path, results: Sequence[RunResult], seg: Sequence[Any] = (),
                 decodings: Sequence[str] = ("causal", "offline")) -> dict[str, Any]:
    """results.md, detection.csv, segmentation.json, evaluation.json and eval_*.png into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    models = models_of(results) if results else []
    cvs: dict[str, dict[str, Any]] = {}
    finals: dict[str, dict[str, tuple[Path, Any]]] = {}  # model name -> margin -> (file, FailureRisk)
    if results and has_steps(results):
        for i, mname in enumerate(models or [""]):
            key = None if i == 0 else mname
            name = mname or "model"
            cvs[name] = {m: risk_eval.cross_validate(results, m, key) for m in margins_of(results)}
            finals[name] = {}
            for m in margins_of(results):
                fr = risk_eval.fit_final(results, m, key)
                finals[name][m] = (fr.save(out / f"risk-{name}-m{m}.json"), fr)
    rows = (detection_tables(results, decodings=decodings, risk=cvs.get(models[0] if models else "model"))
            if results else [])
    for extra in models[1:]:
        rows += detection_tables(results, decodings=decodings, model=extra, risk=cvs.get(extra))
    vis = vision_scores(results) if results else {}
    files: dict[str, str] = {}
    md = ["# ctxlog evaluation\n"]
    if seg:
        md += ["## Segmentation (leave one subject out)\n", markdown_segmentation(seg)]
        names = dict(SUBTASKS)
        best = max(seg, key=lambda r: r.mean()["coverage"])
        md += [f"\nJitter per transition ({best.method}, {best.decoding}; predicted minus true "
               f"boundary, frames at {best.frame_rate_hz:g} Hz):\n", markdown_jitter(best, names)]
        write_text_atomic(out / "segmentation.json", json.dumps([r.to_dict() for r in seg], indent=1))
        files["segmentation"] = str(out / "segmentation.json")
    if rows:
        errs = [r for r in results if r.error]
        md += [f"\n## Detection ({len(results) - len(errs)} runs" + (f", {len(errs)} failed" if errs else "")
               + ")\n"]
        for mname in models or [""]:
            sel = [r for r in rows if r.model == mname]
            md += [f"\n### Model: {mname or 'model'}\n", "Causal monitor (what a live monitor sees):\n",
                   markdown_tables([r for r in sel if r.decoding == "causal"])]
            if any(r.decoding == RISK_DECODING for r in sel):
                md += ["\nRisk-graded causal monitor: an alarm only when a failure-risk rule holds "
                       "(ctxlog.analysis.risk; rules fitted on the other subjects' runs, leave one "
                       "subject out):\n", markdown_tables([r for r in sel if r.decoding == RISK_DECODING])]
                key = None if mname == (models[0] if models else "") else mname
                dropped = sum(int(mm.get("causal_violations_dropped", 0)) for r in results
                              for mm in run_margins(r, key).values() if isinstance(mm, dict))
                if dropped:
                    md.append(f"\n**Note**: {dropped} causal violations beyond the "
                              f"{analyzer.MAX_KEPT_VIOLATIONS} kept per run and margin were left out of "
                              "the risk model's input (runs with that many new excess highs).\n")
                final = finals.get(mname or "model", {})
                if final:
                    md += ["\nRules fitted on all runs (the files for `ctxlog annotate --risk`):\n"]
                    for m, (f, fr) in final.items():
                        rules = fr.to_dict()["rules_text"]
                        md.append(f"- {margin_label(m)} (`{f.name}`): " + ("; ".join(rules) or "no rule"))
                    md.append("")
            if any(r.decoding == "offline" for r in sel):
                md += ["\nOffline segmentation (whole-log decoding):\n",
                       markdown_tables([r for r in sel if r.decoding == "offline"], with_study=False)]
        md += ["\n## Vision vs simulator ground truth\n", markdown_vision(vis)]
        write_text_atomic(out / "detection.csv", csv_rows(rows))
        files["detection_csv"] = str(out / "detection.csv")
        prim = [r for r in rows if r.decoding == "causal" and r.model == (models or [""])[0]]
        for name, fn in (("eval_confusion.png", lambda p: plot_confusions(prim, p)),
                         ("eval_react.png", lambda p: plot_react(prim, p))):
            if fn(out / name):
                files[name] = str(out / name)
        traj = pick_trajectory(results)
        if traj is not None and plot_trajectory(traj, out / "eval_trajectory.png"):
            files["eval_trajectory.png"] = str(out / "eval_trajectory.png")
    files.update({f"risk {name} {m}": str(f) for name, per in finals.items() for m, (f, _) in per.items()})
    doc = {"detection": [r.to_dict() for r in rows], "vision": {k: v.to_dict() for k, v in vis.items()},
           "risk_cv": {mn: {m: cv.to_dict() for m, cv in per.items()} for mn, per in cvs.items()},
           "segmentation": [r.to_dict() for r in seg], "files": files}
    write_text_atomic(out / "evaluation.json", json.dumps(doc, indent=1, default=str))
    write_text_atomic(out / "results.md", "\n".join(md))
    files["results.md"] = str(out / "results.md")
    return doc

"""What one audited log shows: unsafe motion, vision failures, warning time, data quality, risk.

Findings are read back from the annotated MCAP (the ``/ctxlog/...`` channels of
docs/log-format.md), so they do not depend on the analyzer's Python objects, plus the data-quality
facts of ``ctxlog.log.inspect_log`` and the converter's ``ctxlog.repairs`` record.

Risk score (documented in docs/audit.md)::

    risk = 10 * failures
         + min(20, violations)                      # offline-decoding violation events
         + sum over failures of warning(failure)     # short warning is worse
         + sum of data-quality penalties             # 1 per problem, 3 for truncation
         + 5 * predicted failures                    # failure-risk alarms (annotate --risk)

    warning(f) = 5                                  if no violation preceded the failure
               = 5 * max(0, 1 - ttr_s / 2.0)        otherwise (ttr = time to react, s)

Bands: high >= 10 (any failure lands here), medium >= 3, low > 0, none = 0.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ctxlog.log import Analysis, Key, LogReader, Meta, decoding_of, inspect_log, with_decoding
from ctxlog.log.schemas import readable_label

FAILURE_POINTS = 10.0
VIOLATION_CAP = 20.0
NO_WARNING_POINTS = 5.0
TTR_REFERENCE_S = 2.0
QUALITY_POINTS = {"truncated": 3.0}
PREDICTED_POINTS = 5.0
QUALITY_DEFAULT_POINTS = 1.0
BANDS = ((10.0, "high"), (3.0, "medium"), (1e-9, "low"))

#: data-quality problem kinds (stable codes)
QUALITY_KINDS = ("gap", "clock-before-2000", "clock-backwards", "clock-duplicated", "video-sync",
                 "repairs", "truncated", "recovered", "empty")


@dataclass
class Findings:
    """The audit's facts about one log (times in s from the log start unless named *_ns)."""

    source: str
    format: str
    start_ns: int = 0
    end_ns: int = 0
    duration_s: float = 0.0
    subtasks: list[dict[str, Any]] = field(default_factory=list)    # {id, name, count, seconds}
    violations: list[dict[str, Any]] = field(default_factory=list)  # grouped: {subtask_id, subtask, parameter, arm, bound, decoding, count, first_s, worst_excess, unit}
    failures: list[dict[str, Any]] = field(default_factory=list)    # {t_s, type, method, confidence}
    time_to_react: list[dict[str, Any]] = field(default_factory=list)  # {seconds, failure_type, parameter, decoding, t_s}
    quality: list[dict[str, Any]] = field(default_factory=list)     # {kind, topic, detail}
    predicted: list[dict[str, Any]] = field(default_factory=list)   # risk alarms: {t_s, failure, rule, subtask}
    annotation: dict[str, Any] = field(default_factory=dict)        # AnnotationSummary.to_dict(), if any
    outputs: dict[str, str] = field(default_factory=dict)           # annotated, review, findings (paths)

    # -- derived -----------------------------------------------------------------------------

    @property
    def n_violations(self) -> int:
        """Violation events on the offline decoding (the causal one repeats the same motion)."""
        off = [v for v in self.violations if decoding_of(v) != "causal"]
        return sum(int(v["count"]) for v in (off or self.violations))

    @property
    def n_failures(self) -> int:
        return len(self.failures)

    @property
    def min_ttr_s(self) -> float | None:
        vals = [float(t["seconds"]) for t in primary_ttrs(self) if t.get("seconds") is not None]
        return min(vals) if vals else None

    def risk(self) -> float:
        r = FAILURE_POINTS * self.n_failures + min(VIOLATION_CAP, float(self.n_violations))
        ttrs = primary_ttrs(self)
        for f in self.failures:
            ttr = _ttr_for(ttrs, f, self.n_failures)
            if ttr is None:
                r += NO_WARNING_POINTS
            else:
                r += NO_WARNING_POINTS * max(0.0, 1.0 - ttr / TTR_REFERENCE_S)
        for q in self.quality:
            r += QUALITY_POINTS.get(q["kind"], QUALITY_DEFAULT_POINTS)
        r += PREDICTED_POINTS * len(self.predicted)
        return round(r, 3)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(n_violations=self.n_violations, n_failures=self.n_failures,
                 min_ttr_s=self.min_ttr_s, risk=self.risk(), band=band(self.risk()))
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Findings:
        """Findings from their JSON object (``findings.json``; one written before the rename names
        the decoding of its violations and times to react ``path``: read as ``decoding``)."""
        keys = cls.__dataclass_fields__.keys()
        f = cls(**{k: v for k, v in d.items() if k in keys})
        f.violations = [with_decoding(v) for v in f.violations]
        f.time_to_react = [with_decoding(t) for t in f.time_to_react]
        return f

    def write(self, path: Path) -> Path:
        """findings.json, atomically (``.part`` then rename)."""
        part = path.with_name(path.name + ".part")
        part.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False, default=str))
        os.replace(part, path)
        return path


def band(risk: float | None) -> str:
    if risk is None:
        return "unknown"
    for lo, name in BANDS:
        if risk >= lo:
            return name
    return "none"


def _ttr_for(ttrs: list[dict[str, Any]], failure: dict[str, Any], n_failures: int = 1
             ) -> float | None:
    """Time to react of the warning that precedes a failure (same type if both name one).

    A time-to-react span ends at its failure; spans ending within 1 s of the failure's start
    match it. With a single failure, any span of its type matches.
    """
    cands = [t for t in ttrs if t.get("seconds") is not None
             and not (t.get("failure_type") and failure.get("type")
                      and t["failure_type"] != failure["type"])]
    near = [t for t in cands if t.get("t_s") is not None and failure.get("t_s") is not None
            and abs(float(t["t_s"]) - float(failure["t_s"])) <= 1.0]
    use = near or (cands if n_failures == 1 else [])
    return min(float(t["seconds"]) for t in use) if use else None


def _id_order(a: dict[str, Any]) -> tuple[float, str]:
    i = str(a["id"])
    return (float(i) if i.lstrip("-").isdigit() else float("inf"), i)


def _f(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if v == v and v not in (float("inf"), float("-inf")) else None


# -- reading the annotated log ---------------------------------------------------------------


def quality_from_info(info: Any) -> list[dict[str, Any]]:
    """Data-quality problems out of a ``ctxlog.log.LogInfo`` (gaps, clocks, sync, repairs)."""

    out: list[dict[str, Any]] = []
    for c in info.channels:
        if c.topic.startswith(Analysis.PREFIX):
            continue
        if c.before_2000:
            out.append({"kind": "clock-before-2000", "topic": c.topic,
                        "detail": f"{c.before_2000} timestamps before 2000-01-01 (clock not set?)"})
        if c.non_monotonic:
            out.append({"kind": "clock-backwards", "topic": c.topic,
                        "detail": f"{c.non_monotonic} timestamps go backwards"})
        if c.duplicated:
            out.append({"kind": "clock-duplicated", "topic": c.topic,
                        "detail": f"{c.duplicated} duplicated timestamps"})
        if c.count > 10 and c.rate_hz > 0 and c.largest_gap_s > 10.0 / c.rate_hz:
            at = (c.largest_gap_at_ns - info.start_ns) / 1e9
            out.append({"kind": "gap", "topic": c.topic,
                        "detail": f"gap of {c.largest_gap_s:.3f} s at t={at:.3f} s "
                                  f"(> 10 sample periods at {c.rate_hz:.1f} Hz)"})
    for a in info.alignment:
        inside = a["frames_inside_kinematics"] / a["frames"] if a["frames"] else 1.0
        if abs(a["start_offset_s"]) > 0.5 or abs(a["end_offset_s"]) > 0.5 or inside < 0.9:
            out.append({"kind": "video-sync", "topic": a["video"],
                        "detail": f"video vs {a['kinematics']}: starts {a['start_offset_s']:+.3f} s, "
                                  f"ends {a['end_offset_s']:+.3f} s; {a['frames_inside_kinematics']}/"
                                  f"{a['frames']} frames inside the kinematics"})
    chunks = getattr(info, "chunks", None)
    for d in (chunks.damaged if chunks is not None else []):  # chunks the analysis did not read
        out.append({"kind": "damaged", "topic": ", ".join(d.topics),
                    "detail": f"damaged chunk at byte offset {d.offset} ({d.messages} messages): {d.reason}"})
    if chunks is not None and chunks.crc_not_computed:
        out.append({"kind": "no-crc", "topic": "",
                    "detail": f"{chunks.crc_not_computed} of {chunks.chunks} chunks carry no CRC: damage "
                              f"inside them cannot be detected"})
    dmg = info.metadata.get(Meta.DAMAGE)
    if dmg:
        out.append({"kind": "damaged", "topic": "",
                    "detail": f"recovered from a damaged log: {dmg.get('chunks_lost', '?')} chunks and "
                              f"{dmg.get('messages_lost', '?')} messages lost "
                              f"({dmg.get('messages_lost_per_topic', '')})"})
    rep = info.metadata.get(Meta.REPAIRS)
    if rep:
        try:
            items = json.loads(rep.get("repairs", "[]"))
        except ValueError:
            items = []
        kinds = Counter(str(i.get("kind", "?")) for i in items if isinstance(i, dict))
        detail = rep.get("summary", "") or ", ".join(f"{k} x{n}" for k, n in kinds.items())
        out.append({"kind": "repairs", "topic": "",
                    "detail": f"converter repaired the input: {detail}"})
    if not any(c.count for c in info.channels if not c.topic.startswith(Analysis.PREFIX)):
        out.append({"kind": "empty", "topic": "", "detail": "the log holds no messages"})
    return out


def _readable(name: str, label_id: str = "") -> str:
    """A subtask or gesture name as a person reads it (see readable_label); "" stays "" (unknown)."""
    if not name and not label_id:
        return ""
    try:
        i = int(label_id) if label_id else None
    except ValueError:
        i = None
    return readable_label(name or label_id, i)


def read_findings(annotated: Path, *, source: str, fmt: str,
                  annotation: dict[str, Any] | None = None) -> Findings:
    """Findings from an annotated canonical MCAP (``/ctxlog/...`` channels + inspect_log)."""

    info = inspect_log(annotated)
    f = Findings(source=source, format=fmt, start_ns=int(info.start_ns), end_ns=int(info.end_ns),
                 duration_s=(info.end_ns - info.start_ns) / 1e9, annotation=dict(annotation or {}))
    f.quality = quality_from_info(info)
    t0 = info.start_ns
    with LogReader(annotated) as r:
        if r.has(Analysis.SUBTASK_SPANS):
            agg: dict[tuple[str, str], dict[str, Any]] = {}
            for ev in r.events(Analysis.SUBTASK_SPANS):
                m = ev.metadata
                if decoding_of(m) != "offline":
                    continue
                key = (m.get("id", ""), m.get("name", ""))
                a = agg.setdefault(key, {"id": key[0], "name": _readable(key[1], key[0]), "count": 0,
                                         "seconds": 0.0})
                a["count"] += 1
                a["seconds"] += (ev.end_ns - ev.start_ns) / 1e9
            f.subtasks = sorted(agg.values(), key=_id_order)
        elif r.has(Analysis.SUBTASK):
            lab = r.labels(Analysis.SUBTASK)
            ids = [int(i) for i in lab.ids.tolist() if int(i) >= 0]
            cnt = Counter(ids)
            f.subtasks = [{"id": str(i), "name": readable_label(lab.names.get(i, str(i)), i), "count": n,
                           "seconds": None}
                          for i, n in sorted(cnt.items())]
        if r.has(Analysis.VIOLATIONS):
            groups: dict[tuple[str, ...], dict[str, Any]] = {}
            for ev in r.events(Analysis.VIOLATIONS):
                m = ev.metadata
                # one event is one incident: a violation that runs on over a change of subtask is
                # counted once, under every subtask it spans ("G12 ... -> G13 ...")
                where = " -> ".join(_readable(x.strip()) for x in m["subtasks"].split(" -> ")) \
                    if m.get("subtasks") else _readable(m.get("subtask_name", ""), m.get("subtask", ""))
                vkey = (m.get("subtask", ""), where, m.get("parameter", "?"),
                        m.get("arm", ""), m.get("bound", ""), decoding_of(m))
                g = groups.setdefault(vkey, {
                    "subtask_id": vkey[0], "subtask": vkey[1] or vkey[0] or "?", "parameter": vkey[2],
                    "arm": vkey[3], "bound": vkey[4], Key.DECODING: vkey[5], "unit": m.get("unit", ""),
                    "count": 0, "first_s": (ev.start_ns - t0) / 1e9, "worst_excess": 0.0})
                g["count"] += 1
                g["first_s"] = min(g["first_s"], (ev.start_ns - t0) / 1e9)
                lim, ext = _f(m.get("limit")), _f(m.get("extreme"))
                if lim is not None and ext is not None:
                    g["worst_excess"] = max(g["worst_excess"], abs(ext - lim))
            f.violations = sorted(groups.values(), key=lambda g: (-g["count"], g["subtask"], g["parameter"]))
        if r.has(Analysis.FAILURES):
            for ev in r.events(Analysis.FAILURES):
                m = ev.metadata
                f.failures.append({"t_s": round((ev.start_ns - t0) / 1e9, 6),
                                   "end_s": round((ev.end_ns - t0) / 1e9, 6),
                                   "type": m.get("type", "failure"), "method": m.get("method", ""),
                                   "confidence": _f(m.get("confidence"))})
            f.failures = merge_failures(f.failures)
        if r.has(Analysis.RISK_ALARMS):
            for ev in r.events(Analysis.RISK_ALARMS):
                m = ev.metadata
                f.predicted.append({"t_s": round((ev.start_ns - t0) / 1e9, 6), "failure": m.get("failure", ""),
                                    "rule": m.get("rule", ""), "subtask": _readable(m.get("subtask_name", ""))})
        if r.has(Analysis.TIME_TO_REACT):
            for ev in r.events(Analysis.TIME_TO_REACT):
                m = ev.metadata
                sec = _f(m.get("seconds"))
                if sec is None:
                    sec = (ev.end_ns - ev.start_ns) / 1e9
                f.time_to_react.append({"seconds": sec, "failure_type": m.get("failure_type", ""),
                                        "parameter": m.get("parameter", ""),
                                        Key.DECODING: decoding_of(m),
                                        "violation_s": round((ev.start_ns - t0) / 1e9, 6),
                                        "t_s": round((ev.end_ns - t0) / 1e9, 6)})
    # one time-to-react per failure and decoding: the offline ones first when both are there
    off = [t for t in f.time_to_react if t[Key.DECODING] != "causal"]
    if off:
        f.time_to_react = off + [t for t in f.time_to_react if t[Key.DECODING] == "causal"]
    return f


def merge_failures(fails: list[dict[str, Any]], within_s: float = 1.0) -> list[dict[str, Any]]:
    """One failure per event: detections of the same type starting within ``within_s`` of each
    other (e.g. SSIM and DTW seeing the same drop) are merged; methods are joined with ``+``
    and the highest confidence is kept."""
    out: list[dict[str, Any]] = []
    for x in sorted(fails, key=lambda x: x["t_s"]):
        prev = next((o for o in reversed(out) if o["type"] == x["type"]
                     and x["t_s"] - o["t_s"] <= within_s), None)
        if prev is None:
            out.append(dict(x))
            continue
        methods = [m for m in prev["method"].split("+") if m]
        if x["method"] and x["method"] not in methods:
            prev["method"] = "+".join([*methods, x["method"]])
        cs = [c for c in (prev.get("confidence"), x.get("confidence")) if c is not None]
        prev["confidence"] = max(cs) if cs else None
        prev["end_s"] = max(prev.get("end_s", prev["t_s"]), x.get("end_s", x["t_s"]))
    return out


def primary_ttrs(f: Findings) -> list[dict[str, Any]]:
    """The time-to-react entries used for ranking (the offline decoding's if present)."""
    off = [t for t in f.time_to_react if decoding_of(t, None) != "causal"]
    return off or f.time_to_react

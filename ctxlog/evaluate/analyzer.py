"""The evaluation's one doorway to the analyzer (ctxlog.analysis) and the simulator's truth.

Everything the campaign needs from the detector goes through here: learn a model, load it,
annotate a log at one margin and reduce the annotation to the numbers a campaign keeps.
Imports of ctxlog.analysis are lazy so the metrics stay importable on their own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..log import Analysis, Key, LogReader, decoding_of, with_decoding

# Simulator ground-truth event types (ctxlog.sim.world.EVENT_TYPES) that are failures.
FAILURE_EVENTS = {
    "block_dropped_unintended": "block drop",
    "drop_failed": "failure to drop",
    "collision_table": "collision",
    "collision_obstacle": "collision",
}


def is_failure_event(ev: dict[str, Any]) -> bool:
    return str(ev.get("type", "")) in FAILURE_EVENTS or str(ev.get("failure", "")).lower() == "true"


def failure_time(ev: dict[str, Any]) -> int:
    """When a failure happened (ns): its start, except ``drop_failed`` whose event spans the drop
    phase: that failure is a fact only at the phase's end, when the block should be gone."""
    return int(ev["end_ns"] if ev.get("type") == "drop_failed" else ev["start_ns"])


def failure_type(ev: dict[str, Any] | None) -> str:
    if not ev:
        return ""
    return str(ev.get("type", ""))


def learn_to(paths: list[Path], dst: Path, vision: bool = True, **options: Any) -> Path:
    """Learn a model on fault-free ``paths`` (``ctxlog learn``; ``options`` are its keyword
    arguments, e.g. ``tolerance_ms``) and write it to ``dst`` (JSON)."""
    from ..analysis.model import learn

    learn([str(p) for p in paths], vision=vision, **options).save(dst, overwrite=True)
    return dst


def load(path: str | Path) -> Any:
    from ..analysis.model import load_model

    return load_model(path)


def parse_margin(margin: str) -> float | str:
    """"calibrated" / "auto" -> the model's calibrated default margin; else sd as a float."""
    if margin in ("calibrated", "auto"):
        return "auto"
    return float(margin)


MAX_KEPT_VIOLATIONS = 5000  # per run and margin in a campaign summary (each with its excess steps)


def annotate(src: Path, dst: Path, model: Any, margin: str, vision: bool) -> dict[str, Any]:
    """Annotate ``src`` into ``dst`` at ``margin`` (``ctxlog annotate``); what the monitor saw.

    Returns first violation times per decoding (offline / causal), the first violation after any
    time (for the caller), violation counts per parameter, vision failures and times to react.
    """
    from ..analysis.annotate import annotate_log
    from ..analysis.risk import record_setting

    s = annotate_log(src, dst, model, margin=parse_margin(margin), vision=vision, overwrite=True)
    causal = [v for v in s.violations if v.decoding == "causal"]
    kept = record_setting(causal)  # all the failure-risk model reads from them
    by_decoding: dict[str, list[Any]] = {}
    for v in s.violations:
        by_decoding.setdefault(v.decoding, []).append(v)
    viol = {}
    for p, vs in by_decoding.items():
        params: dict[str, int] = {}
        for v in vs:
            params[v.parameter] = params.get(v.parameter, 0) + 1
        first = min(vs, key=lambda v: v.start_ns)
        viol[p] = {"count": len(vs), "first_ns": int(first.start_ns), "first_parameter": first.parameter,
                   "first_subtask": first.subtask_name, "times_ns": sorted(int(v.start_ns) for v in vs)[:500],
                   "parameters": params}
    return {
        "margin_sd": s.margin_sd if isinstance(s.margin_sd, dict) else float(s.margin_sd),
        "violations": viol,
        "vision_ran": bool(s.vision.get("ran", False)),
        "vision_failures": [{"t_ns": int(f.time_ns), "type": f.type, "method": f.method,
                             "confidence": float(f.confidence)} for f in s.failures],
        "time_to_react": [r.to_dict() for r in s.reactions],
        "start_ns": int(s.start_ns), "end_ns": int(s.end_ns),
        # the live monitor's violations as they unfolded, for the failure-risk model: those that
        # raise a key's running maximum excess (the risk model's features and alarms are the
        # same on them as on all), at most MAX_KEPT_VIOLATIONS; the counts say what was left out
        "causal_violations": [v.to_dict(steps=True) for v in kept[:MAX_KEPT_VIOLATIONS]],
        "causal_violations_total": len(causal),
        "causal_violations_dropped": max(0, len(kept) - MAX_KEPT_VIOLATIONS),
    }


def violations_of(summary: dict[str, Any]) -> list[Any]:
    """The causal violations kept in an :func:`annotate` summary, as ``Violation`` objects (a
    summary read from an older result file names their decoding ``path``: read as well)."""
    from ..analysis.violations import Violation

    out = []
    for d in summary.get("causal_violations") or []:
        d = with_decoding(d)
        d["steps"] = [(int(a), float(b)) for a, b in d.get("steps", [])]
        out.append(Violation(**d))
    return out


def read_annotation(path: Path) -> dict[str, Any]:
    """Violations (per decoding: offline / causal), vision failures and time-to-react of a log
    (annotated by any ctxlog: events that name their decoding ``path`` are read as well)."""
    with LogReader(path) as r:
        viol = r.events(Analysis.VIOLATIONS) if r.has(Analysis.VIOLATIONS) else []
        fails = r.events(Analysis.FAILURES) if r.has(Analysis.FAILURES) else []
        react = r.events(Analysis.TIME_TO_REACT) if r.has(Analysis.TIME_TO_REACT) else []
    by_decoding: dict[str, list[int]] = {}
    params: dict[str, dict[str, int]] = {}
    for v in viol:
        p = decoding_of(v.metadata)
        by_decoding.setdefault(p, []).append(v.start_ns)
        params.setdefault(p, {})
        key = v.metadata.get("parameter", "?")
        params[p][key] = params[p].get(key, 0) + 1
    return {
        "violations": {p: {"count": len(ts), "first_ns": min(ts), "times_ns": sorted(ts)[:200],
                           "parameters": params[p]} for p, ts in by_decoding.items()},
        "vision_failures": [{"t_ns": f.start_ns, "type": f.metadata.get("type", ""),
                             "method": f.metadata.get("method", ""),
                             "confidence": f.metadata.get("confidence", "")} for f in fails],
        "time_to_react": [{"seconds": float(e.metadata.get("seconds", "nan")),
                           "failure_type": e.metadata.get("failure_type", ""),
                           Key.DECODING: decoding_of(e.metadata, "")} for e in react],
    }

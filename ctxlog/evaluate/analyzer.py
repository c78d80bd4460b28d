"""The evaluation's one doorway to the analyzer (ctxlog.analysis) and the simulator's truth.

Everything the campaign needs from the detector goes through here: learn a model, load it,
annotate a log at one margin and reduce the annotation to the numbers a campaign keeps.
Imports of ctxlog.analysis are lazy so the metrics stay importable on their own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..log import LogReader

# Simulator ground-truth event types (ctxlog.sim.world.EVENT_TYPES) that are failures.
FAILURE_EVENTS = {
    "block_dropped_unintended": "block drop",
    "drop_failed": "failure to drop",
    "collision_table": "collision",
    "collision_obstacle": "collision",
}
VIOLATIONS = "/ctxlog/violations"
FAILURES = "/ctxlog/failures"
REACT = "/ctxlog/time_to_react"


def is_failure_event(ev: dict[str, Any]) -> bool:
    return str(ev.get("type", "")) in FAILURE_EVENTS or str(ev.get("failure", "")).lower() == "true"


def failure_type(ev: dict[str, Any] | None) -> str:
    if not ev:
        return ""
    return str(ev.get("type", ""))


def learn_to(paths: list[Path], dst: Path) -> Path:
    """Learn a model on fault-free ``paths`` and write it to ``dst`` (JSON)."""
    from .. import analysis

    model = analysis.learn([str(p) for p in paths])
    saver = getattr(analysis, "save_model", None)
    if saver is not None:
        saver(model, dst)
    else:
        model.save(dst)
    return dst


def load(path: str | Path) -> Any:
    from .. import analysis

    return analysis.load_model(path)


def parse_margin(margin: str) -> float | str:
    try:
        return float(margin)
    except ValueError:
        return margin


def annotate(src: Path, dst: Path, model: Any, margin: str, vision: bool) -> dict[str, Any]:
    """Annotate ``src`` into ``dst`` at ``margin`` and summarize what the monitor saw."""
    from .. import analysis

    summ = analysis.annotate_log(src, dst, model, margin=parse_margin(margin), vision=vision,
                                 overwrite=True)
    out = read_annotation(dst)
    out["summary"] = _jsonable(summ)
    return out


def _jsonable(summ: Any) -> Any:
    for attr in ("to_dict", "as_dict"):
        f = getattr(summ, attr, None)
        if callable(f):
            return f()
    try:
        from dataclasses import asdict, is_dataclass

        if is_dataclass(summ):
            return asdict(summ)  # type: ignore[arg-type]
    except TypeError:
        pass
    return str(summ)


def read_annotation(path: Path) -> dict[str, Any]:
    """Violations (per path: offline / causal), vision failures and time-to-react of a log."""
    with LogReader(path) as r:
        viol = r.events(VIOLATIONS) if r.has(VIOLATIONS) else []
        fails = r.events(FAILURES) if r.has(FAILURES) else []
        react = r.events(REACT) if r.has(REACT) else []
    by_path: dict[str, list[int]] = {}
    params: dict[str, dict[str, int]] = {}
    for v in viol:
        p = v.metadata.get("path", "offline")
        by_path.setdefault(p, []).append(v.start_ns)
        params.setdefault(p, {})
        key = v.metadata.get("parameter", "?")
        params[p][key] = params[p].get(key, 0) + 1
    return {
        "violations": {p: {"count": len(ts), "first_ns": min(ts), "times_ns": sorted(ts)[:200],
                           "parameters": params[p]} for p, ts in by_path.items()},
        "vision_failures": [{"t_ns": f.start_ns, "type": f.metadata.get("type", ""),
                             "method": f.metadata.get("method", ""),
                             "confidence": f.metadata.get("confidence", "")} for f in fails],
        "time_to_react": [{"seconds": float(e.metadata.get("seconds", "nan")),
                           "failure_type": e.metadata.get("failure_type", ""),
                           "path": e.metadata.get("path", "")} for e in react],
    }

"""Write what a live monitor found as the ``/ctxlog/`` channels of an annotated copy.

The channels are those of ``ctxlog annotate`` for its causal decoding (docs/log-format.md):
``/ctxlog/subtask_causal``, ``/ctxlog/subtask_spans``, ``/ctxlog/violations`` and
``/ctxlog/violation_log`` (decoding causal), with a risk model ``/ctxlog/risk_alarms`` and
``/ctxlog/risk_log``, the ``ctxlog.bounds.json`` / ``ctxlog.model.json`` attachments and the
``ctxlog.annotation`` record (``decodings`` = ``["causal"]``, ``source`` = ``live monitor``). A
recording without footer (the recorder stopped or crashed) is first salvaged with
:func:`ctxlog.log.recover` (its complete chunks); the input is never modified.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import OutputError
from ..log import (
    ANNOTATION_RECORDS,
    Analysis,
    Attachment,
    Key,
    Labels,
    LogSource,
    LogWriter,
    Meta,
    Topic,
    recover,
    rewrite,
)
from .monitor import Monitor


def annotated_path(path: str | os.PathLike[str]) -> Path:
    """``FILE.mcap`` -> ``FILE.annotated.mcap``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.annotated{p.suffix or '.mcap'}")


def write_annotated(src: str | os.PathLike[str], dst: str | os.PathLike[str], mon: Monitor, *,
                    complete: bool, overwrite: bool = False) -> Path:
    """Copy ``src`` (salvaged first unless ``complete``) into ``dst`` with ``mon``'s results."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and not overwrite:
        raise OutputError(f"{dst}: exists (pass --force to replace it)")
    if complete:
        _rewrite(src, dst, mon, overwrite)
        return dst
    with tempfile.TemporaryDirectory(dir=dst.parent, prefix=".ctxlog-live-") as tmp:
        salvaged = Path(tmp) / "recovered.mcap"
        recover(src, salvaged)
        _rewrite(salvaged, dst, mon, overwrite)
    return dst


def _rewrite(src: Path, dst: Path, mon: Monitor, overwrite: bool) -> None:
    rewrite(src, dst, drop=lambda t: t.startswith(Topic.ANALYSIS_PREFIX), add=lambda w: add_channels(w, mon),
            overwrite=overwrite, drop_record=lambda name: name in ANNOTATION_RECORDS)


def add_channels(w: LogWriter, mon: Monitor) -> None:
    """The monitor's subtask runs, violations and alarm as ``/ctxlog/`` channels of ``w``."""
    model = mon.model
    names = mon.names
    method = mon.seg.name
    k = mon.margin_sd
    viols = sorted(mon.violations, key=lambda v: (v.start_ns, v.arm, v.parameter))
    if mon.spans:
        t = np.array([s[0] for s in mon.spans], np.int64)
        ids = np.array([s[2] for s in mon.spans], np.int64)
        w.write_labels(Analysis.SUBTASK_CAUSAL, Labels.from_samples(t, ids, names, end_ns=mon.spans[-1][1] + 1),
                       kind=model.label_kind, metadata={Key.DECODING: "causal", "method": method, "source": "live monitor"})
        w.write_events(Analysis.SUBTASK_SPANS,
                       [(a, b, {"id": c, "name": names.get(c, str(c)), Key.DECODING: "causal"}) for a, b, c in mon.spans],
                       metadata={"method": method})
    cfg = mon.cfg
    w.write_events(Analysis.VIOLATIONS, [(v.start_ns, v.end_ns, v.metadata()) for v in viols],
                   metadata={"margin_sd": json.dumps({"causal": k}) if isinstance(k, dict) else f"{k:g}",
                             "persistence_ms": f"{cfg.persistence_ms:g}",
                             "tolerance_ms": json.dumps({"causal": cfg.tolerance_ms["causal"]}),
                             "boundary_rule": cfg.rule})
    w.write_logs(Analysis.VIOLATION_LOG, [(v.start_ns, "WARNING", v.message(), LogSource.VIOLATIONS) for v in viols])
    rdoc = None if mon.risk is None else mon.risk.to_dict()
    a = mon.alarm
    if rdoc is not None and mon.risk is not None:
        w.write_events(Analysis.RISK_ALARMS, [(a.t_ns, a.t_ns, a.metadata())] if a else [],
                       metadata={"rules": json.dumps(rdoc["rules_text"]), Key.DECODING: str(mon.risk.decoding),
                                 "risk_sha256": hashlib.sha256(json.dumps(rdoc, sort_keys=True).encode()).hexdigest()})
        w.write_logs(Analysis.RISK_LOG, [(a.t_ns, "ERROR", a.message(), LogSource.RISK)] if a else [])
    bounds = model.constraints.bounds_doc(k)
    bounds[Key.DECODING] = "causal"
    model_json, sha = model.compact_json()
    w.add_attachment(Attachment.BOUNDS, "application/json", json.dumps(bounds, indent=1, allow_nan=False).encode())
    w.add_attachment(Attachment.MODEL, "application/json", model_json.encode())
    meta: dict[str, Any] = {
        "model_sha256": sha, "method": method, "margin_sd": json.dumps(k) if isinstance(k, dict) else f"{k:g}",
        "margin_mode": "auto (calibrated per parameter)" if isinstance(k, dict) else "uniform",
        "persistence_ms": f"{cfg.persistence_ms:g}", "tolerance_ms": json.dumps({"causal": cfg.tolerance_ms["causal"]}),
        "boundary_rule": cfg.rule, Key.DECODINGS: json.dumps(["causal"]), Key.CAUSAL_DECODING: "forward-filter",
        "source": "live monitor (ctxlog monitor)", "rate_hz": f"{mon.rate_hz or 0:g}",
        "vision": json.dumps({"ran": False, "reason": "live monitor: kinematics only"}),
        "violations": str(len(viols)), "failures": "0",
        "risk": json.dumps(None if rdoc is None else {"alarm": a.to_dict() if a else None, "rules": rdoc["rules_text"]}),
        "ctxlog_version": __version__}
    w.add_metadata(Meta.ANNOTATION, meta)


__all__ = ["add_channels", "annotated_path", "write_annotated"]

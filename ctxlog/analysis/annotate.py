"""Annotate a log: segmentation, violations, vision failures and time to react -> ``/ctxlog/``.

The output is a copy of the input (chunks copied as compressed bytes) minus any earlier
``/ctxlog/`` channels, plus the analysis channels of docs/log-format.md, the attachments
``ctxlog.bounds.json`` and ``ctxlog.model.json`` and the metadata record ``ctxlog.annotation``.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import InputError, ModelError
from ..log import Labels, LogWriter, Topic, rewrite
from .features import Track, load_track, runs
from .model import ContextModel, load_model
from .react import Reaction, times_to_react
from .violations import Violation, detect_violations, summarize
from .vision import Failure, analyse_video, dtw_failures, resample_track, ssim_failures


@dataclass
class AnnotationSummary:
    """What ``annotate_log`` found (times ns, durations s)."""

    input: str
    output: str
    model_sha256: str
    method: str
    margin_sd: float | dict[str, Any]
    subtasks: dict[str, list[dict[str, Any]]]
    violations: list[Violation]
    failures: list[Failure]
    reactions: list[Reaction]
    vision: dict[str, Any]
    start_ns: int = 0
    end_ns: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def violations_by(self) -> dict[str, dict[str, dict[str, int]]]:
        return {p: summarize([v for v in self.violations if v.path == p]) for p in ("offline", "causal")}

    def to_dict(self) -> dict[str, Any]:
        return {"input": self.input, "output": self.output, "model_sha256": self.model_sha256,
                "method": self.method, "margin_sd": self.margin_sd, "start_ns": self.start_ns,
                "end_ns": self.end_ns, "subtasks": self.subtasks,
                "violations": [v.to_dict() for v in self.violations],
                "violations_by": self.violations_by,
                "failures": [f.to_dict() for f in self.failures],
                "times_to_react": [r.to_dict() for r in self.reactions],
                "vision": self.vision, **self.extra}


def _spans(track: Track, ids: np.ndarray, names: dict[int, str], path: str) -> list[dict[str, Any]]:
    st, en, v = runs(ids)
    t = track.t_ns
    return [{"id": int(c), "name": names.get(int(c), str(c)), "path": path, "start_ns": int(t[a]),
             "end_ns": int(t[b - 1])} for a, b, c in zip(st, en, v, strict=True)]


def resolve_margin(model: ContextModel, margin: float | str | None, path: str = "offline"
                   ) -> float | dict[str, float]:
    """None / "auto" -> the model's calibrated (per-path, per-parameter) margins; else a uniform k."""
    if margin is None or margin == "auto":
        return model.auto_margin(path)
    try:
        k = float(margin)
    except (TypeError, ValueError):
        raise ModelError(f"margin must be a number of sd or 'auto', got {margin!r}") from None
    if not np.isfinite(k) or k < 0:
        raise ModelError(f"margin must be a finite number >= 0 sd, got {margin!r}")
    return k


def run_vision(in_path: str, track: Track, model: ContextModel, reference: str | None,
               *, stride: int = 1) -> tuple[list[Failure], dict[str, Any], Any]:
    """Vision failures of the log's first camera (SSIM always, DTW when a reference exists)."""
    if not track.cameras:
        return [], {"ran": False, "reason": "the log has no /camera/ channel"}, None
    vm = model.vision or {}
    cam = vm.get("camera") if vm.get("camera") in track.cameras else track.cameras[0]
    va = analyse_video(in_path, cam, stride=stride)
    info: dict[str, Any] = {"ran": True, "camera": cam, "frames": va.frames_total,
                            "frames_analysed": len(va.t_ns), "stride": stride}
    fails = ssim_failures(va, z_threshold=float(vm.get("ssim_z", 12.0)),
                          min_drop=float(vm.get("ssim_min_drop", 0.05)))
    ref_track, thr = None, float(vm.get("dtw_threshold") or 0.0)
    if reference is not None:
        ref_va = analyse_video(reference, cam, stride=stride)
        ref_track = resample_track(ref_va, float(vm.get("rate_hz", 10.0)))
        info["reference"] = str(reference)
    elif vm.get("reference_track"):
        ref_track = np.asarray(vm["reference_track"], float)
        info["reference"] = "model"
    if ref_track is not None and thr > 0:
        f2, dev = dtw_failures(va, ref_track, thr * float(vm.get("dtw_factor", 1.5)),
                               rate_hz=float(vm.get("rate_hz", 10.0)))
        fails += f2
        info["dtw_max_deviation"] = float(dev.max()) if len(dev) else 0.0
        info["dtw_threshold"] = thr * float(vm.get("dtw_factor", 1.5))
    else:
        info["dtw"] = "skipped: no reference track (learn with videos, or pass --reference)"
    fails.sort(key=lambda f: f.time_ns)
    return fails, info, va


def annotate_log(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                 model: ContextModel | str | os.PathLike[str], *, margin: float | str | None = None,
                 vision: bool = True, overwrite: bool = False, reference: str | os.PathLike[str] | None = None,
                 persistence_ms: float | None = None, vision_stride: int = 1) -> AnnotationSummary:
    """Analyse ``in_path`` with ``model`` and write the annotated copy to ``out_path``.

    Args:
        margin: margin in sd, or None / "auto" for the model's calibrated default.
        vision: run the video detectors (logs without video are annotated without them).
        reference: a fault-free log of the same task whose block track replaces the model's.
        persistence_ms: minimum violation duration (default: the model's).
        vision_stride: analyse every n-th video frame.
    """
    in_path, out_path = Path(in_path), Path(out_path)
    if not isinstance(model, ContextModel):
        model = load_model(model)
    if out_path.exists() and not overwrite:
        from ..errors import OutputError

        raise OutputError(f"{out_path}: exists (pass --force / overwrite=True to replace it)")
    track = load_track(in_path)
    margins = {p: resolve_margin(model, margin, p) for p in ("offline", "causal")}
    k = margins["offline"]
    pers = float(model.params.get("persistence_ms", 10.0) if persistence_ms is None else persistence_ms)
    seg = model.segmenter
    try:
        ids = {"offline": seg.predict(track), "causal": seg.predict_causal(track)}
    except ModelError as err:
        raise InputError(f"{in_path}: {err}") from err
    cal_tol = model.calibration.get("tolerance_ms")
    if isinstance(cal_tol, dict):
        tols = {p: float(cal_tol.get(p, 300.0)) for p in ("offline", "causal")}
    else:
        t_par = model.params.get("tolerance_ms")
        tols = {p: float(300.0 if t_par is None else t_par) for p in ("offline", "causal")}
    seq = model.reference.get("sequence") or [None]
    # models calibrated with per-transition windows use them with the subtasks' edge envelopes;
    # older model files keep the former rule (the neighbour's whole envelope within tolerance_ms)
    wins = model.calibration.get("transition_windows")
    edges = "boundary_rule" in model.calibration
    rule = model.calibration.get("boundary_rule", "whole neighbour envelope, fixed window")
    dur = model.calibration.get("subtask_duration_s") or {}
    d_min = {int(k): float(v["min"]) for k, v in dur.items() if isinstance(v, dict)} or None
    viols: list[Violation] = []
    for p, s in ids.items():
        viols += detect_violations(track, s, model.constraints, margins[p], persistence_ms=pers, tolerance_ms=tols[p],
                                   first=seq[0], last=seq[-1], path=p, edges=edges,
                                   windows=(wins or {}).get(p) if isinstance(wins, dict) else None,
                                   sequence=[int(x) for x in seq] if d_min and seq[0] is not None else None,
                                   min_duration_s=d_min)
    viols.sort(key=lambda v: (v.start_ns, v.path))
    if vision:
        fails, vinfo, va = run_vision(str(in_path), track, model, None if reference is None else str(reference),
                                      stride=vision_stride)
    else:
        fails, vinfo, va = [], {"ran": False, "reason": "disabled (--no-vision)"}, None
    reactions = times_to_react(fails, viols, start_ns=int(track.t_ns[0]), merge_ns=int(2e9))
    names = {-1: "unlabelled", **model.subtasks}
    spans = {p: _spans(track, s, names, p) for p, s in ids.items()}
    bounds_doc = model.constraints.bounds_doc(k)  # the offline path's bounds (the contract's keys)
    causal_doc = model.constraints.bounds_doc(margins["causal"])
    bounds_doc["path"] = "offline"
    bounds_doc["causal"] = {"margin_sd": causal_doc["margin_sd"], "parameters": causal_doc["parameters"]}
    model_json = model.dumps(indent=None)  # compact: the indented encoder is pure Python
    sha = hashlib.sha256(model_json.encode()).hexdigest()
    method = seg.name

    def add(w: LogWriter) -> None:
        end_ns = int(track.t_ns[-1]) + 1
        for p, topic in (("offline", "/ctxlog/subtask"), ("causal", "/ctxlog/subtask_causal")):
            w.write_labels(topic, Labels.from_samples(track.t_ns, ids[p], names, end_ns=end_ns),
                           kind=model.label_kind, metadata={"path": p, "method": method})
        w.write_events("/ctxlog/subtask_spans",
                       [(s["start_ns"], s["end_ns"], {"id": s["id"], "name": s["name"], "path": s["path"]})
                        for s in sorted(spans["offline"] + spans["causal"], key=lambda x: x["start_ns"])],
                       metadata={"method": method})
        w.write_events("/ctxlog/violations", [(v.start_ns, v.end_ns, v.metadata()) for v in viols],
                       metadata={"margin_sd": json.dumps(margins) if isinstance(k, dict) else f"{k:g}",
                                  "persistence_ms": f"{pers:g}",
                                  "tolerance_ms": json.dumps(tols), "boundary_rule": rule})
        w.write_logs("/ctxlog/violation_log", [(v.start_ns, "WARNING", v.message(), "ctxlog.violations")
                                               for v in viols])
        if va is not None:
            cam = va.camera.rsplit("/", 1)[-1]
            w.write_scalars(f"/ctxlog/ssim/{cam}", va.t_ns, va.ssim,
                            {"unit": "1", "camera": va.camera, "stride": str(vinfo.get("stride", 1))})
        w.write_events("/ctxlog/failures", [(f.time_ns, f.end_ns, f.metadata()) for f in fails],
                       metadata={"vision": json.dumps(vinfo.get("ran", False))})
        w.write_logs("/ctxlog/failure_log", [(f.time_ns, "ERROR", f.message(), "ctxlog.vision") for f in fails])
        w.write_events("/ctxlog/time_to_react",
                       sorted(((r.violation.start_ns, r.failure.time_ns, r.metadata()) for r in reactions),
                              key=lambda e: e[0]))
        w.add_attachment("ctxlog.bounds.json", "application/json",
                         json.dumps(bounds_doc, indent=1, allow_nan=False).encode())
        w.add_attachment("ctxlog.model.json", "application/json", model_json.encode())
        w.add_metadata("ctxlog.annotation", {
            "model_sha256": sha, "method": method, "margin_sd": json.dumps(margins) if isinstance(k, dict) else f"{k:g}",
            "margin_mode": "auto (calibrated per parameter)" if isinstance(k, dict) else "uniform",
            "default_margin_sd": f"{model.default_margin_sd:g}", "persistence_ms": f"{pers:g}",
            "tolerance_ms": json.dumps(tols), "boundary_rule": rule, "paths": json.dumps(["offline", "causal"] if seg.causal_supported else ["offline"]),
            "causal_path": "forward-filter" if seg.causal_supported else "offline result (method has no causal mode)",
            "vision": json.dumps(vinfo), "violations": str(len(viols)), "failures": str(len(fails)),
            "ctxlog_version": __version__})

    rewrite(in_path, out_path, drop=lambda t: t.startswith(Topic.ANALYSIS_PREFIX), add=add, overwrite=overwrite)
    auto = isinstance(k, dict)
    return AnnotationSummary(str(in_path), str(out_path), sha, method, margins if auto else k, spans, viols, fails, reactions, vinfo,
                             int(track.t_ns[0]), int(track.t_ns[-1]))


__all__ = ["AnnotationSummary", "annotate_log", "resolve_margin", "run_vision"]

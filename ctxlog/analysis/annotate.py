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
from ..errors import InputError, ModelError, OutputError
from ..log import (
    ANNOTATION_RECORDS,
    Analysis,
    Attachment,
    Key,
    Labels,
    LogReader,
    LogSource,
    LogWriter,
    Meta,
    rewrite,
)
from ..log.schemas import readable_label
from .confidence import (
    ContextReliability,
    DecodingConfidence,
    context_reliability,
    decode_with_confidence,
)
from .errors import context_features
from .features import Track, load_track, runs
from .model import ContextModel, load_model
from .plot_channels import write_plot_channels
from .react import Reaction, times_to_react
from .risk import FailureRisk, margin_key
from .violations import Violation, detect_violations, summarize
from .vision import (
    VISION_MODES,
    Failure,
    VideoAnalysis,
    VideoJob,
    analyse_video,
    dtw_failures,
    resample_track,
    ssim_failures,
)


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
        return {p: summarize([v for v in self.violations if v.decoding == p]) for p in Analysis.DECODINGS}

    def to_dict(self) -> dict[str, Any]:
        return {"input": self.input, "output": self.output, "model_sha256": self.model_sha256,
                "method": self.method, "margin_sd": self.margin_sd, "start_ns": self.start_ns,
                "end_ns": self.end_ns, "subtasks": self.subtasks,
                "violations": [v.to_dict() for v in self.violations],
                "violations_by": self.violations_by,
                "failures": [f.to_dict() for f in self.failures],
                "times_to_react": [r.to_dict() for r in self.reactions],
                "vision": self.vision, **self.extra}


def _spans(track: Track, ids: np.ndarray, names: dict[int, str], decoding: str) -> list[dict[str, Any]]:
    st, en, v = runs(ids)
    t = track.t_ns
    return [{"id": int(c), "name": readable_label(names.get(int(c), str(c)), int(c)), Key.DECODING: decoding,
             "start_ns": int(t[a]), "end_ns": int(t[b - 1])} for a, b, c in zip(st, en, v, strict=True)]


def predicted_errors(track: Track, model: ContextModel, ids: dict[str, np.ndarray]
                     ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], list[dict[str, Any]]]:
    """The model's executional-error detector on each decoding's context: (probability per sample,
    flag per sample, one event per gesture run with a flagged sample and its reasons)."""
    det = model.errors
    if det is None:
        return {}, {}, []
    probs, flags, events = {}, {}, []
    names = {-1: "unlabelled", **model.subtasks}
    for p, ctx in ids.items():
        causal = p == "causal"
        feats = context_features(track, ctx, det.envelope_, causal=causal)
        probs[p] = det.predict_proba(track, ctx, causal=causal, features=feats)
        flags[p] = probs[p] >= det.threshold_[p]
        st, en, v = runs(ctx)
        for a, b, c in zip(st, en, v, strict=True):
            hit = np.flatnonzero(flags[p][a:b])
            if not len(hit):
                continue
            first = a + int(hit[0])
            events.append({Key.DECODING: p, "gesture_id": int(c),
                           "gesture": readable_label(names.get(int(c), str(c)), int(c)),
                           "start_ns": int(track.t_ns[a]), "end_ns": int(track.t_ns[b - 1]),
                           "first_flag_ns": int(track.t_ns[first]),
                           "max_probability": round(float(probs[p][a:b].max()), 4),
                           "threshold": float(det.threshold_[p]),
                           "reasons": det.reasons(track, ctx, a, b, causal=causal, features=feats)})
    events.sort(key=lambda e: (e["start_ns"], e[Key.DECODING]))
    return probs, flags, events


def resolve_margin(model: ContextModel, margin: float | str | None, decoding: str = "offline"
                   ) -> float | dict[str, float]:
    """None / "auto" -> the model's calibrated margins (sd) of ``decoding``, per parameter; else a
    uniform k (sd)."""
    if margin is None or margin == "auto":
        return model.auto_margin(decoding)
    try:
        k = float(margin)
    except (TypeError, ValueError):
        raise ModelError(f"margin must be a number of sd or 'auto', got {margin!r}") from None
    if not np.isfinite(k) or k < 0:
        raise ModelError(f"margin must be a finite number >= 0 sd, got {margin!r}")
    return k


@dataclass
class ViolationSettings:
    """How ``annotate_log`` detects violations with a model: per decoding (offline / causal) the
    margin (sd), the boundary tolerance (ms) and the transition windows; the persistence (ms),
    the task's subtask sequence and shortest durations (s). The live monitor
    (:mod:`ctxlog.live`) applies the causal decoding's."""

    margins: dict[str, float | dict[str, float]]
    persistence_ms: float
    tolerance_ms: dict[str, float]
    sequence: list[Any]
    windows: Any
    edges: bool
    rule: str
    min_duration_s: dict[int, float] | None

    @classmethod
    def of(cls, model: ContextModel, margin: float | str | None, persistence_ms: float | None = None
           ) -> ViolationSettings:
        margins = {p: resolve_margin(model, margin, p) for p in Analysis.DECODINGS}
        pers = float(model.params.get("persistence_ms", 10.0) if persistence_ms is None else persistence_ms)
        cal = model.calibration  # older model files' rules are migrated by Calibration.from_json
        seq = model.reference.get("sequence") or [None]
        return cls(margins, pers, dict(cal.tolerance_ms), list(seq), cal.transition_windows, cal.edges, cal.rule,
                   cal.min_duration_s)

    def kwargs(self, decoding: str) -> dict[str, Any]:
        """Keywords of :func:`~ctxlog.analysis.violations.detect_violations` for ``decoding``."""
        seq, wins, d_min = self.sequence, self.windows, self.min_duration_s
        return {"margin_sd": self.margins[decoding], "persistence_ms": self.persistence_ms,
                "tolerance_ms": self.tolerance_ms[decoding], "first": seq[0], "last": seq[-1], "decoding": decoding,
                "edges": self.edges, "windows": (wins or {}).get(decoding) if isinstance(wins, dict) else None,
                "sequence": [int(x) for x in seq] if d_min and seq[0] is not None else None,
                "min_duration_s": d_min}


def _vision_camera(cameras: list[str], model: ContextModel) -> str | None:
    if not cameras:
        return None
    vm = model.vision or {}
    return vm.get("camera") if vm.get("camera") in cameras else cameras[0]


def _vision_kwargs(vm: dict[str, Any], stride: int, mode: str) -> dict[str, Any]:
    """:func:`analyse_video` keywords from the model's vision settings ``vm``."""
    if mode not in VISION_MODES:
        raise ModelError(f"vision mode must be one of {VISION_MODES}, got {mode!r}")
    if mode == "full":
        return {"stride": stride}
    return {"mode": "coarse", "rate_hz": float(vm.get("rate_hz", 10.0)),
            "ssim_thresholds": (float(vm.get("ssim_z", 12.0)), float(vm.get("ssim_min_drop", 0.05)))}


def run_vision(in_path: str, track: Track, model: ContextModel, reference: str | None,
               *, stride: int = 1, mode: str = "full", analysis: VideoAnalysis | None = None
               ) -> tuple[list[Failure], dict[str, Any], Any]:
    """Vision failures of the log's first camera (SSIM always, DTW when a reference exists).

    ``mode`` "full" analyses every ``stride``-th frame, "coarse" the coarse-to-fine subset
    (:func:`ctxlog.analysis.vision.analyse_video`); ``analysis`` is an already computed
    :class:`VideoAnalysis` of that camera (e.g. from a :class:`VideoJob`)."""
    cam = _vision_camera(track.cameras, model)
    if cam is None:
        return [], {"ran": False, "reason": "the log has no /camera/ channel"}, None
    vm = model.vision or {}
    va = analysis if analysis is not None else analyse_video(in_path, cam, **_vision_kwargs(vm, stride, mode))
    info: dict[str, Any] = {"ran": True, "camera": cam, "frames": va.frames_total,
                            "frames_analysed": len(va.t_ns), "stride": stride if mode == "full" else 1,
                            "mode": mode}
    if mode == "coarse":
        info["frame_selection"] = ("coarse to fine: the frames the block track reads at rate_hz, plus every "
                                   "frame of the gaps where the block is hidden or the coarse 1 - SSIM is high")
    fails = ssim_failures(va, z_threshold=float(vm.get("ssim_z", 12.0)),
                          min_drop=float(vm.get("ssim_min_drop", 0.05)))
    ref_track, thr = None, float(vm.get("dtw_threshold") or 0.0)
    if reference is not None:
        ref_va = analyse_video(reference, cam, **({"stride": stride} if mode == "full" else
                                                  {"mode": "coarse", "rate_hz": float(vm.get("rate_hz", 10.0))}))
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


@dataclass(frozen=True)
class VideoPlan:
    """Which camera ``annotate`` analyses and how (``kwargs`` of :func:`analyse_video`)."""

    camera: str
    frames: int
    kwargs: dict[str, Any]
    stride: int
    mode: str
    reference: str | None
    worker: bool  # analysed on a thread beside the kinematics (VideoJob)


@dataclass(frozen=True)
class AnnotationPlan:
    """Everything ``annotate_log`` will do, checked before any analysis runs or any byte is
    written: the inputs, the model, the violation settings per decoding, the video plan."""

    in_path: Path
    out_path: Path
    model: ContextModel
    settings: ViolationSettings
    margin: float | str | None
    risk: FailureRisk | None
    risk_where: str
    video: VideoPlan | None
    video_skipped: str  # why there is no video plan ("" when there is one)
    oracle_context: bool
    overwrite: bool


def plan_annotation(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                    model: ContextModel | str | os.PathLike[str], *, margin: float | str | None = None,
                    vision: bool = True, overwrite: bool = False,
                    reference: str | os.PathLike[str] | None = None, persistence_ms: float | None = None,
                    vision_stride: int = 1, vision_mode: str = "full", vision_workers: int | None = None,
                    risk: FailureRisk | str | os.PathLike[str] | None = None,
                    oracle_context: bool = False) -> AnnotationPlan:
    """The plan of :func:`annotate_log` (same arguments): loads the model and the risk model,
    resolves the margins, checks the output and the vision mode, and finds the camera. Reads
    only the log's summary; raises before anything is analysed or written."""
    in_path, out_path = Path(in_path), Path(out_path)
    if out_path.exists() and not overwrite:
        raise OutputError(f"{out_path}: exists (pass --force to replace it)")
    if not isinstance(model, ContextModel):
        model = load_model(model)
    risk_model = None if risk is None else risk if isinstance(risk, FailureRisk) else FailureRisk.load(risk)
    settings = ViolationSettings.of(model, margin, persistence_ms)
    video, skipped = None, "disabled (--no-vision)"
    if vision:
        vkw = _vision_kwargs(model.vision or {}, vision_stride, vision_mode)  # a bad mode fails here
        with LogReader(in_path) as r:
            cam = _vision_camera(r.camera_topics(), model)
            n_frames = len(r.message_times(cam)) if cam is not None else 0
        if cam is None:
            skipped = "the log has no /camera/ channel"
        else:
            worker = vision_workers is None or vision_workers > 0
            video, skipped = VideoPlan(cam, n_frames, vkw, vision_stride, vision_mode,
                                       None if reference is None else str(reference), worker), ""
    return AnnotationPlan(in_path, out_path, model, settings, margin, risk_model,
                          str(risk) if risk is not None and not isinstance(risk, FailureRisk) else "risk model",
                          video, skipped, oracle_context, overwrite)


@dataclass
class KinematicAnalysis:
    """The kinematic half of an annotation: context per decoding, violations, the
    executional-error detector's output and the risk model's alarm (times ns)."""

    track: Track
    method: str  # the segmenter's name, or "oracle (ground-truth labels)"
    contexts: dict[str, np.ndarray]  # decoding ("offline", "causal") -> subtask id per sample
    names: dict[int, str]
    spans: dict[str, list[dict[str, Any]]]
    violations: list[Violation]
    error_probability: dict[str, np.ndarray]
    error_flag: dict[str, np.ndarray]
    error_events: list[dict[str, Any]]
    alarm: Any  # RiskAlarm | None
    bounds_doc: dict[str, Any]
    model_json: str
    model_sha256: str
    # how sure the segmenter is, per decoding, and the verdict (ctxlog.analysis.confidence); None
    # for the oracle context and for segmenters without a posterior (paper)
    confidence: dict[str, DecodingConfidence] | None = None
    reliability: ContextReliability | None = None


@dataclass
class VisionAnalysis:
    """The video half: failures, what ran, the SSIM series, and the times to react."""

    failures: list[Failure]
    info: dict[str, Any]
    video: VideoAnalysis | None
    reactions: list[Reaction]


def _contexts(plan: AnnotationPlan, track: Track
              ) -> tuple[dict[str, np.ndarray], dict[str, DecodingConfidence] | None]:
    model = plan.model
    if plan.oracle_context:
        if track.labels is None or track.label_kind != model.label_kind:
            raise InputError(f"{plan.in_path}: --oracle-context needs the log's ground-truth "
                             f"/labels/{model.label_kind} (the model's label kind); the log has "
                             f"{'/labels/' + track.label_kind if track.label_kind else 'no label channel'}")
        return {"offline": track.labels.copy(), "causal": track.labels.copy()}, None
    try:
        return decode_with_confidence(model.segmenter, track)
    except ModelError as err:
        msg = str(err)
        if msg.startswith(f"{track.path}: "):  # the segmenter names the log already
            msg = msg[len(track.path) + 2:]
        have = "; ".join(f"{a} arm: {', '.join(k.present)}" for a, k in track.arms.items())
        raise InputError(f"{plan.in_path}: {msg}, against model {model.source or 'in memory'}; "
                         f"the log has {have}") from err


def analyse_kinematics(plan: AnnotationPlan) -> KinematicAnalysis:
    """Context, violations, executional errors and the risk alarm of ``plan``'s log."""
    model, cfg = plan.model, plan.settings
    track = load_track(plan.in_path)
    ids, conf = _contexts(plan, track)
    err_prob, err_flag, err_events = predicted_errors(track, model, ids)
    viols: list[Violation] = []
    for p, s in ids.items():
        viols += detect_violations(track, s, model.constraints, **cfg.kwargs(p))
    viols.sort(key=lambda v: (v.start_ns, v.decoding))
    model_json, sha = model.compact_json()  # compact (the indented encoder is pure Python); sha == model.sha256
    alarm = None
    if plan.risk is not None:  # checked before anything is written
        plan.risk.check_context([sha, model.read_sha256], margin_key(plan.margin), where=plan.risk_where)
        alarm = plan.risk.alarm(viols)
    names = {-1: "unlabelled", **model.subtasks}
    bounds_doc = model.constraints.bounds_doc(cfg.margins["offline"])  # the offline bounds (the contract's keys)
    causal_doc = model.constraints.bounds_doc(cfg.margins["causal"])
    bounds_doc[Key.DECODING] = "offline"
    bounds_doc["causal"] = {"margin_sd": causal_doc["margin_sd"], "parameters": causal_doc["parameters"]}
    method = "oracle (ground-truth labels)" if plan.oracle_context else model.segmenter.name
    return KinematicAnalysis(track, method, ids, names, {p: _spans(track, s, names, p) for p, s in ids.items()},
                             viols, err_prob, err_flag, err_events, alarm, bounds_doc, model_json, sha,
                             conf, None if conf is None else context_reliability(track.t_ns, conf))


def start_video(plan: AnnotationPlan) -> VideoJob | None:
    """Start the video analysis beside the kinematics when the plan says so (else None: the
    video is analysed after the kinematics, in :func:`analyse_vision`)."""
    v = plan.video
    if v is None or not v.worker:
        return None
    return VideoJob(str(plan.in_path), v.camera, **v.kwargs)  # on a thread of its own from now on


def analyse_vision(plan: AnnotationPlan, kin: KinematicAnalysis, job: VideoJob | None) -> VisionAnalysis:
    """Vision failures (from ``job`` when one runs) and the times to react to them."""
    if plan.video is None:
        fails: list[Failure] = []
        vinfo: dict[str, Any] = {"ran": False, "reason": plan.video_skipped}
        va = None
    else:
        v = plan.video
        shared = job is not None
        fails, vinfo, va = run_vision(str(plan.in_path), kin.track, plan.model, v.reference, stride=v.stride,
                                      mode=v.mode, analysis=job.result() if job is not None else None)
        vinfo["worker"] = shared
    reactions = times_to_react(fails, kin.violations, start_ns=int(kin.track.t_ns[0]), merge_ns=int(2e9))
    return VisionAnalysis(fails, vinfo, va, reactions)


def _margin_text(margins: dict[str, Any]) -> str:
    k = margins["offline"]
    return json.dumps(margins) if isinstance(k, dict) else f"{k:g}"


def write_kinematic_channels(w: LogWriter, plan: AnnotationPlan, kin: KinematicAnalysis) -> None:
    """The context, violation, error and risk channels and the bounds/model attachments."""
    model, cfg, track = plan.model, plan.settings, kin.track
    end_ns = int(track.t_ns[-1]) + 1
    for p in Analysis.DECODINGS:
        w.write_labels(Analysis.subtask(p), kin.confidence[p].labels(track.t_ns, kin.names, end_ns) if kin.confidence
                       else Labels.from_samples(track.t_ns, kin.contexts[p], kin.names, end_ns=end_ns),
                       kind=model.label_kind, metadata={Key.DECODING: p, "method": kin.method})
    w.write_events(Analysis.SUBTASK_SPANS,
                   [(s["start_ns"], s["end_ns"], {"id": s["id"], "name": s["name"], Key.DECODING: s[Key.DECODING]})
                    for s in sorted(kin.spans["offline"] + kin.spans["causal"], key=lambda x: x["start_ns"])],
                   metadata={"method": kin.method})
    w.write_events(Analysis.VIOLATIONS, [(v.start_ns, v.end_ns, v.metadata()) for v in kin.violations],
                   metadata={"margin_sd": _margin_text(cfg.margins), "persistence_ms": f"{cfg.persistence_ms:g}",
                             "tolerance_ms": json.dumps(cfg.tolerance_ms), "boundary_rule": cfg.rule})
    w.write_logs(Analysis.VIOLATION_LOG, [(v.start_ns, "WARNING", v.message(), LogSource.VIOLATIONS)
                                          for v in kin.violations])
    if plan.risk is not None:
        rdoc, alarm = plan.risk.to_dict(), kin.alarm
        w.write_events(Analysis.RISK_ALARMS, [(alarm.t_ns, alarm.t_ns, alarm.metadata())] if alarm else [],
                       metadata={"rules": json.dumps(rdoc["rules_text"]), Key.DECODING: str(plan.risk.decoding),
                                 "risk_sha256": hashlib.sha256(json.dumps(rdoc, sort_keys=True).encode()).hexdigest()})
        w.write_logs(Analysis.RISK_LOG, [(alarm.t_ns, "ERROR", alarm.message(), LogSource.RISK)] if alarm else [])
    if model.errors is not None:
        for p in kin.error_probability:
            meta = {"unit": "1", Key.DECODING: p, "context": kin.method, "threshold": f"{model.errors.threshold_[p]:g}"}
            w.write_scalars(Analysis.error_probability(p), track.t_ns, kin.error_probability[p], meta)
            w.write_scalars(Analysis.predicted_error(p), track.t_ns, kin.error_flag[p].astype(np.float64),
                            {**meta, "unit": "0/1"})
        w.write_events(Analysis.ERROR_EVENTS, [
            (e["start_ns"], e["end_ns"], {**{k: v for k, v in e.items() if k != "reasons"},
                                          "reasons": "; ".join(e["reasons"])}) for e in kin.error_events],
            metadata={"detector": "ExecutionalErrorDetector", "context": kin.method})
    w.add_attachment(Attachment.BOUNDS, "application/json",
                     json.dumps(kin.bounds_doc, indent=1, allow_nan=False).encode())
    w.add_attachment(Attachment.MODEL, "application/json", kin.model_json.encode())


def write_vision_channels(w: LogWriter, plan: AnnotationPlan, kin: KinematicAnalysis, vis: VisionAnalysis) -> None:
    """The SSIM, failure and time-to-react channels, the plot channels and ``ctxlog.annotation``."""
    model, cfg, track, va, vinfo = plan.model, plan.settings, kin.track, vis.video, vis.info
    if va is not None:
        cam = va.camera.rsplit("/", 1)[-1]
        meta = {"unit": "1", "camera": va.camera, "stride": str(vinfo.get("stride", 1))}
        if va.mode == "coarse":  # which frames carry a value, and with which frame it was computed
            meta.update({"mode": "coarse", "frames_analysed": str(len(va.t_ns)), "frames_total": str(va.frames_total),
                         "pairs": "SSIM with the previous analysed frame: the previous video frame inside "
                                  "refined gaps, the previous coarse frame (~1 / rate_hz earlier) elsewhere"})
        w.write_scalars(Analysis.ssim(cam), va.t_ns, va.ssim, meta)
    w.write_events(Analysis.FAILURES, [(f.time_ns, f.end_ns, f.metadata()) for f in vis.failures],
                   metadata={"vision": json.dumps(vinfo.get("ran", False))})
    w.write_logs(Analysis.FAILURE_LOG, [(f.time_ns, "ERROR", f.message(), LogSource.VISION) for f in vis.failures])
    w.write_events(Analysis.TIME_TO_REACT,
                   sorted(((r.violation.start_ns, r.failure.time_ns, r.metadata()) for r in vis.reactions),
                          key=lambda e: e[0]))
    # the same results as numbers (Foxglove's Plot panel): /ctxlog/plot/...
    write_plot_channels(w, int(track.t_ns[0]), int(track.t_ns[-1]), kin.violations, vis.reactions, kin.alarm,
                        Labels.from_samples(track.t_ns, kin.contexts["offline"], kin.names, end_ns=int(track.t_ns[-1]) + 1),
                        kin.bounds_doc, risk=plan.risk is not None)
    seg, auto = model.segmenter, isinstance(cfg.margins["offline"], dict)
    rdoc = None if plan.risk is None else plan.risk.to_dict()
    w.add_metadata(Meta.ANNOTATION, {
        "model_sha256": kin.model_sha256, "method": kin.method, "margin_sd": _margin_text(cfg.margins),
        "margin_mode": "auto (calibrated per parameter)" if auto else "uniform",
        "default_margin_sd": f"{model.default_margin_sd:g}", "persistence_ms": f"{cfg.persistence_ms:g}",
        "tolerance_ms": json.dumps(cfg.tolerance_ms), "boundary_rule": cfg.rule,
        Key.DECODINGS: json.dumps(list(Analysis.DECODINGS) if seg.causal_supported else ["offline"]),
        Key.CAUSAL_DECODING: "forward-filter" if seg.causal_supported else "offline result (method has no causal mode)",
        "vision": json.dumps(vinfo), "violations": str(len(kin.violations)), "failures": str(len(vis.failures)),
        "risk": json.dumps(None if rdoc is None else {"alarm": kin.alarm.to_dict() if kin.alarm else None,
                                                     "rules": rdoc["rules_text"]}),
        "context_reliability": json.dumps(kin.reliability.to_dict() if kin.reliability else None),
        "ctxlog_version": __version__})


def summarise(plan: AnnotationPlan, kin: KinematicAnalysis, vis: VisionAnalysis) -> AnnotationSummary:
    """The :class:`AnnotationSummary` of an annotation (what ``annotate --json`` prints)."""
    margins = plan.settings.margins
    k = margins["offline"]
    extra: dict[str, Any] = ({} if plan.risk is None else
                             {"risk_alarm": kin.alarm.to_dict() if kin.alarm else None})
    extra["context_reliability"] = kin.reliability.to_dict() if kin.reliability else None
    if plan.model.errors is not None:
        extra["predicted_errors"] = kin.error_events
        extra["context"] = kin.method
    return AnnotationSummary(str(plan.in_path), str(plan.out_path), kin.model_sha256, kin.method,
                             margins if isinstance(k, dict) else k, kin.spans, kin.violations, vis.failures,
                             vis.reactions, vis.info, int(kin.track.t_ns[0]), int(kin.track.t_ns[-1]), extra)


def annotate_log(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                 model: ContextModel | str | os.PathLike[str], *, margin: float | str | None = None,
                 vision: bool = True, overwrite: bool = False, reference: str | os.PathLike[str] | None = None,
                 persistence_ms: float | None = None, vision_stride: int = 1, vision_mode: str = "full",
                 vision_workers: int | None = None,
                 risk: FailureRisk | str | os.PathLike[str] | None = None,
                 oracle_context: bool = False) -> AnnotationSummary:
    """Analyse ``in_path`` with ``model`` and write the annotated copy to ``out_path``.

    Three steps: :func:`plan_annotation` (checks everything first), :func:`analyse_kinematics`
    and :func:`analyse_vision` (the results), then the channel writers
    (:func:`write_kinematic_channels`, :func:`write_vision_channels`) inside one
    :func:`~ctxlog.log.rewrite` of the input.

    Args:
        margin: margin in sd, or None / "auto" for the model's calibrated default.
        vision: run the video detectors (logs without video are annotated without them).
        reference: a fault-free log of the same task whose block track replaces the model's.
        persistence_ms: minimum violation duration (default: the model's).
        vision_stride: analyse every n-th video frame (``vision_mode="full"``).
        vision_mode: "full" (every ``vision_stride``-th frame) or "coarse" (coarse to fine: the
            frames the block track reads plus full-rate gaps where needed; same DTW track, see
            :func:`ctxlog.analysis.vision.analyse_video`).
        vision_workers: 1 or None (default) analyses the video on a thread of its own while the
            kinematics are processed (:class:`~ctxlog.analysis.vision.VideoJob`), 0 afterwards in
            the calling thread; the results are the same.
        risk: a failure-risk model (:class:`~ctxlog.analysis.risk.FailureRisk` or its JSON file,
            written by ``ctxlog evaluate``) fitted on violations of this ``model`` at this
            ``margin``: its first alarm on the causal violations (the predicted failure, the rule
            that fired) goes to ``/ctxlog/risk_alarms`` and ``/ctxlog/risk_log``.
        oracle_context: use the log's ground-truth labels (``/labels/gesture`` or
            ``/labels/subtask``) as the context of both decodings instead of the segmenter's, for
            comparison; samples outside every labelled span get no context (no bounds apply).

    With a model learned from logs with executional-error labels, the error detector's
    probability and flag per sample and its per-gesture events (with reasons) are written to
    ``/ctxlog/error_probability[_causal]``, ``/ctxlog/predicted_error[_causal]`` and
    ``/ctxlog/error_events``.
    """
    plan = plan_annotation(in_path, out_path, model, margin=margin, vision=vision, overwrite=overwrite,
                           reference=reference, persistence_ms=persistence_ms, vision_stride=vision_stride,
                           vision_mode=vision_mode, vision_workers=vision_workers, risk=risk,
                           oracle_context=oracle_context)
    job = start_video(plan)
    try:
        kin = analyse_kinematics(plan)  # the video (if started) is analysed meanwhile
        vis: list[VisionAnalysis] = []  # known once the copy-through has run

        def add(w: LogWriter) -> None:
            write_kinematic_channels(w, plan, kin)
            w.sync_in_background()  # everything but the vision channels reaches the disk meanwhile
            vis.append(analyse_vision(plan, kin, job))  # after the chunk copy: the video had that time too
            write_vision_channels(w, plan, kin, vis[0])

        rewrite(plan.in_path, plan.out_path, drop=lambda t: t.startswith(Analysis.PREFIX), add=add,
                overwrite=overwrite, drop_record=lambda name: name in ANNOTATION_RECORDS)
    finally:
        if job is not None:
            job.cancel()  # a failure before the vision result was asked for stops the video job
    return summarise(plan, kin, vis[0])


__all__ = [
    "AnnotationPlan",
    "AnnotationSummary",
    "KinematicAnalysis",
    "VideoPlan",
    "ViolationSettings",
    "VisionAnalysis",
    "analyse_kinematics",
    "analyse_vision",
    "annotate_log",
    "plan_annotation",
    "resolve_margin",
    "run_vision",
    "start_video",
    "summarise",
    "write_kinematic_channels",
    "write_vision_channels",
]

"""Post-operative review: a canonical ctxlog log (MCAP) -> a Rerun recording (.rrd) with a blueprint.

Everything is sent columnar (``send_columns``, one call per entity or per batch of video frames),
so a 10-minute 1 kHz two-arm log with 30 fps video exports in seconds. Reads channels only; it
never runs the analysis (``ctxlog annotate`` writes the ``/ctxlog/...`` channels it shows).

Entities (times on the ``time`` timeline = duration since the log's first message; video, lanes,
events and monitor series also on ``frame`` = index of the latest video frame):

- ``/camera/<name>``: EncodedImage (JPEG) per frame.
- ``/kinematics/<arm>/{x,y,z,grasper}``: Scalars in m / rad; ``/kinematics/<arm>/joints``: one
  series per joint; ``.../<param>/lower`` and ``/upper``: the bound of the subtask in force
  (StepAfter, NaN where the subtask has no bound); ``.../<param>/violations``: the extreme value
  of each violation (points).
- ``/lanes/<n>_<track>`` (top to bottom, :data:`viewers.blueprint.LANES`): StateChange per label
  change, with names a person reads (gesture "G12 Reaching for needle with left hand",
  "unlabelled"): ``1_ctxlog_offline`` = /ctxlog/subtask, ``2_ctxlog_causal``, ``3_truth_subtask`` =
  /labels/subtask, ``4_truth_gesture`` = /labels/gesture, ``5_truth_error`` = /labels/error
  (JIGSAWS executional errors); ``6_violations`` ("left z upper
  (offline)" while a violation lasts) and ``7_time_to_react`` ("time to react 1.50 s (offline)"
  from the first violation to the failure), empty (null state) elsewhere.
- ``/monitor/confidence/<path>``: the segmenter's confidence in each segment (unit 1, 0..1, from
  the ``confidence`` field of /ctxlog/subtask and /ctxlog/subtask_causal), a step per segment;
- ``/monitor/violation/<path>``: 0/1 step; ``/monitor/failure``: points at 1;
  ``/monitor/time_to_react/<i>``: 0.5 over [first violation, failure] with the seconds in its name;
  ``/monitor/ssim/<camera>``.
- ``/events/{violations,failures,risk,time_to_react,truth,fault}``: TextLog (WARN / ERROR / INFO);
  ``risk`` holds the failure-risk alarms (``ctxlog annotate --risk``) with the rule that fired.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from ctxlog.errors import InputError, OutputError
from ctxlog.log import (
    UNLABELLED,
    Analysis,
    Attachment,
    EventRecord,
    Labels,
    LogReader,
    Topic,
    decoding_of,
)
from ctxlog.log.schemas import readable_label
from ctxlog.sim.world import POSITION_KEYS, event_si, parse_position

from .blueprint import (
    CAMERA_ROOT,
    EVENTS_ROOT,
    FRAME_TIMELINE,
    KIN_ROOT,
    LANES,
    LANES_ROOT,
    MONITOR_ROOT,
    PLOT_PARAMS,
    TIMELINE,
    Layout,
    build_blueprint,
)

APPLICATION_ID = "ctxlog"
PATIENT_ARMS = ("left", "right")  # shown in the default blueprint; others (masters) are hidden
FRAME_BATCH = 512  # video frames per send_columns call (bounds memory on long logs)

_COLORS = {"x": (230, 60, 60), "y": (40, 170, 70), "z": (50, 110, 230), "grasper": (240, 150, 20)}
_BOUND_COLOR = (150, 150, 150)
_MEDIA = {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}


@dataclass
class BoundSpec:
    """One entry of ``ctxlog.bounds.json``: bounds of one parameter of one arm, per subtask id."""

    arm: str
    parameter: str
    unit: str
    bounds: dict[int, tuple[float, float]]  # subtask id -> (lower, upper), in ``unit``


@dataclass
class ReviewSummary:
    """What :func:`export_review` wrote. Times in s from the log's first message."""

    in_path: str
    out_path: str
    recording_id: str
    duration_s: float
    annotated: bool  # the log carries /ctxlog/ analysis channels
    cameras: list[str] = field(default_factory=list)
    frames: int = 0
    arms: list[str] = field(default_factory=list)
    kinematic_samples: int = 0
    subtask_track: str | None = None  # label topic the bounds step with
    segments: int = 0
    bounds_drawn: list[str] = field(default_factory=list)  # "left/x", ...
    violations: int = 0
    first_violation_s: float | None = None
    failures: int = 0
    first_failure_s: float | None = None
    time_to_react_s: list[float] = field(default_factory=list)
    risk_alarms: int = 0  # /ctxlog/risk_alarms events (predicted failures)
    first_risk_alarm_s: float | None = None
    rows: dict[str, int] = field(default_factory=dict)  # entity path -> rows sent
    warnings: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0
    size_bytes: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --------------------------------------------------------------------------------------------
# Bounds attachment


def parse_bounds(data: bytes, where: str = Attachment.BOUNDS) -> tuple[list[BoundSpec], dict[int, str]]:
    """Parse ``ctxlog.bounds.json`` (docs/log-format.md) into specs and subtask names.

    Raises:
        InputError: the JSON is malformed or an entry lacks ``arm``/``parameter``/``bounds``.
    """
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{where}: not valid JSON ({err})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("parameters"), list):
        raise InputError(f"{where}: expected an object with a 'parameters' list "
                         '({"margin_sd", "subtasks", "parameters": [...]})')
    try:
        names = {int(k): str(v) for k, v in (doc.get("subtasks") or {}).items()}
    except (ValueError, AttributeError):
        raise InputError(f"{where}: 'subtasks' must map integer ids to names") from None
    specs: list[BoundSpec] = []
    for i, p in enumerate(doc["parameters"]):
        if not isinstance(p, dict) or not {"arm", "parameter", "bounds"} <= p.keys():
            raise InputError(f"{where}: parameters[{i}] must have 'arm', 'parameter' and 'bounds'")
        bounds: dict[int, tuple[float, float]] = {}
        for sid, lu in (p["bounds"] or {}).items():
            try:
                lo, hi = (float("nan") if v is None else float(v) for v in lu)
                bounds[int(sid)] = (lo, hi)
            except (TypeError, ValueError):
                raise InputError(f"{where}: parameters[{i}] ({p['arm']} {p['parameter']}) bounds[{sid!r}] "
                                 f"must be [lower, upper] numbers, got {lu!r}") from None
        specs.append(BoundSpec(str(p["arm"]), str(p["parameter"]), str(p.get("unit", "")), bounds))
    return specs, names


def bound_steps(labels: Labels, bounds: Mapping[int, tuple[float, float]], end_ns: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Piecewise-constant lower/upper bounds following a subtask track.

    Two points per labelled segment (its start and 1 ns before the next change) so a StepAfter
    line is exactly the bound in force; NaN where the subtask has no bound (a gap).

    Returns:
        (t_ns int64[m], lower float64[m], upper float64[m]).
    """
    t = labels.t_ns
    ids = labels.ids
    if len(t) == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    ends = np.r_[t[1:], max(int(end_ns), int(t[-1]) + 1)]
    lo = np.array([bounds.get(int(i), (math.nan, math.nan))[0] if i != UNLABELLED else math.nan
                   for i in ids.tolist()])
    hi = np.array([bounds.get(int(i), (math.nan, math.nan))[1] if i != UNLABELLED else math.nan
                   for i in ids.tolist()])
    tt = np.stack([t, np.maximum(t, ends - 1)], axis=1).reshape(-1)
    return tt, np.repeat(lo, 2), np.repeat(hi, 2)


def flag_steps(events: Sequence[EventRecord], t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    """A 0/1 step series that is 1 while any event span [start, end] is active."""
    if not events:
        return np.array([t0, t1], np.int64), np.zeros(2)
    s = np.array([e.start_ns for e in events], np.int64)
    e = np.maximum(np.array([ev.end_ns for ev in events], np.int64), s) + 1
    times = np.r_[s, e]
    delta = np.r_[np.ones(len(s)), -np.ones(len(e))]
    order = np.argsort(times, kind="stable")
    times, active = times[order], np.cumsum(delta[order]) > 0
    last = np.r_[times[1:] != times[:-1], True]  # value after every edge at the same time
    times, active = times[last], active[last]
    tt = np.r_[min(t0, int(times[0])), times, max(t1, int(times[-1]))]
    vv = np.r_[0.0, active.astype(float), float(active[-1])]
    return tt, vv


def span_states(spans: Sequence[tuple[int, int, str]]) -> tuple[np.ndarray, list[str | None]]:
    """State changes of a lane that shows labelled spans [start, end] ns and a gap elsewhere.

    Overlapping spans merge into one state whose label joins theirs ("a; b"). Returns the change
    times (ns) and states (None = gap, drawn empty by the state timeline view).
    """
    merged: list[list[Any]] = []
    for s0, e0, label in sorted(spans, key=lambda x: (x[0], x[1])):
        e0 = max(e0, s0 + 1)
        if merged and s0 <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], e0)
            if label not in merged[-1][2]:
                merged[-1][2].append(label)
        else:
            merged.append([s0, e0, [label]])
    t: list[int] = []
    states: list[str | None] = []
    for s0, e0, labels in merged:
        t += [s0, e0]
        states += ["; ".join(labels), None]
    return np.array(t, np.int64), states


# --------------------------------------------------------------------------------------------
# Export


class _Sender:
    """Columnar sends on one recording, relative to the log start, with row bookkeeping."""

    def __init__(self, rec: rr.RecordingStream, t0: int, frame_t: np.ndarray | None) -> None:
        self.rec, self.t0, self.frame_t = rec, t0, frame_t
        self.rows: dict[str, int] = {}

    def indexes(self, t_ns: np.ndarray, with_frame: bool = True) -> list[rr.TimeColumn]:
        t_ns = np.asarray(t_ns, np.int64)
        idx = [rr.TimeColumn(TIMELINE, duration=(t_ns - self.t0).astype("timedelta64[ns]"))]
        if with_frame and self.frame_t is not None and len(self.frame_t):
            fr = np.clip(np.searchsorted(self.frame_t, t_ns, side="right") - 1, 0, None)
            idx.append(rr.TimeColumn(FRAME_TIMELINE, sequence=fr))
        return idx

    def send(self, entity: str, t_ns: np.ndarray, columns: Any, *, with_frame: bool = True) -> None:
        n = len(t_ns)
        if n == 0:
            return
        self.rec.send_columns(entity, indexes=self.indexes(t_ns, with_frame), columns=columns)
        self.rows[entity] = self.rows.get(entity, 0) + n

    def scalars(self, entity: str, t_ns: np.ndarray, values: np.ndarray, style: Any = None,
                with_frame: bool = True) -> None:
        if style is not None:
            self.rec.log(entity, style, static=True)
        self.send(entity, t_ns, rr.Scalars.columns(scalars=np.asarray(values, np.float64)),
                  with_frame=with_frame)

    def text(self, entity: str, entries: list[tuple[int, str, str]]) -> None:
        if not entries:
            return
        entries = sorted(entries, key=lambda e: e[0])
        self.send(entity, np.array([e[0] for e in entries], np.int64),
                  rr.TextLog.columns(text=[f"{_s(e[0], self.t0):.3f} s  {e[1]}" for e in entries],
                                     level=[e[2] for e in entries]))


def _s(t_ns: int, t0: int) -> float:
    return (int(t_ns) - t0) / 1e9


def _fmt_meta(md: Mapping[str, str], skip: Iterable[str] = ()) -> str:
    return ", ".join(f"{k}={v}" for k, v in md.items() if k not in set(skip))


def _truth_text(md: Mapping[str, str], channel_metadata: Mapping[str, str]) -> str:
    """A ``/truth/events`` event as ``key=value`` text, positions (``x,y,z``) and ``depth_m`` in m
    with their unit (older logs' mm positions and ``depth_mm`` converted by :func:`event_si`)."""
    si = event_si(md, channel_metadata)
    return ", ".join(f"{k}={v}" + (" m" if k == "depth_m" or (k in POSITION_KEYS and parse_position(v) is not None)
                                   else "") for k, v in si.items())


def export_review(in_path: str | os.PathLike[str], out_path: str | os.PathLike[str], *,
                  overwrite: bool = False, recording_id: str | None = None, video: bool = True,
                  joints: bool = True) -> ReviewSummary:
    """Write a Rerun recording of ``in_path`` (a canonical ctxlog MCAP) to ``out_path`` (.rrd).

    The file carries a default blueprint (video, per-arm x/y/z/grasper plots with the subtask's
    bounds, subtask lanes, monitor plot, event log) and opens in the Rerun viewer of rerun-sdk
    0.41. Works on plain converted logs (data only) and on logs annotated by ``ctxlog annotate``.
    Written atomically (``OUT.part`` then rename); the input is never modified.

    Args:
        in_path: canonical log (.mcap).
        out_path: destination .rrd.
        overwrite: replace an existing ``out_path``.
        recording_id: Rerun recording id (default: the input's file stem).
        video: include the camera frames.
        joints: include joint positions (hidden by default in the blueprint).

    Raises:
        InputError (LogReadError, ...): the input is not a readable log or its bounds attachment
            is malformed.
        OutputError: ``out_path`` exists (without ``overwrite``) or its directory is missing.
    """
    t_start = time.perf_counter()
    src, dst = Path(in_path), Path(out_path)
    if dst.exists() and not overwrite:
        raise OutputError(f"{dst}: exists (pass --force to replace it)")
    if not dst.parent.is_dir():
        raise OutputError(f"{dst}: directory {dst.parent} does not exist")
    if dst.resolve() == src.resolve():
        raise OutputError(f"{dst}: is the input file; choose another output")
    part = dst.with_name(dst.name + ".part")
    rid = recording_id or src.stem
    with LogReader(src) as r:
        t0, t1 = r.start_ns, r.end_ns
        summary = ReviewSummary(str(src), str(dst), rid, (t1 - t0) / 1e9,
                                annotated=any(t.startswith(Topic.ANALYSIS_PREFIX) for t in r.topics))
        layout = Layout()
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=rid)
        try:
            _export(r, rec, summary, layout, part, video=video, joints=joints)
        except BaseException:
            rec.disconnect()
            if part.exists():
                part.unlink()
            raise
    os.replace(part, dst)
    summary.size_bytes = dst.stat().st_size
    summary.elapsed_s = time.perf_counter() - t_start
    return summary


def _export(r: LogReader, rec: rr.RecordingStream, summary: ReviewSummary, layout: Layout,
            part: Path, *, video: bool, joints: bool) -> None:
    t0, t1 = r.start_ns, r.end_ns
    cameras = r.camera_topics()
    frame_times = {c: r.message_times(c) for c in cameras}
    ref = np.sort(frame_times[cameras[0]]) if cameras else None

    # Bounds and subtask tracks, known before the blueprint is fixed.
    atts = r.attachments()
    specs: list[BoundSpec] = []
    bound_names: dict[int, str] = {}
    if Attachment.BOUNDS in atts:
        specs, bound_names = parse_bounds(atts[Attachment.BOUNDS], f"{r.path}: attachment {Attachment.BOUNDS}")
    track_topic = next((t for t in (Analysis.SUBTASK, Analysis.SUBTASK_CAUSAL) if r.has(t)), None)
    lanes: list[tuple[str, str]] = [(t, name) for name, t in LANES.items()
                                    if r.has(t) and not t.startswith((Analysis.VIOLATIONS, Analysis.TIME_TO_REACT))]
    kin_topics = r.kinematics_topics()
    arms = [t.rsplit("/", 1)[-1] for t in kin_topics]
    layout.cameras = [f"{CAMERA_ROOT}/{c.rsplit('/', 1)[-1]}" for c in cameras] if video else []
    layout.duration_s = (t1 - t0) / 1e9
    layout.lanes = [name for name, t in LANES.items() if r.has(t)]
    ev_topics = [t for t in (Analysis.VIOLATIONS, Analysis.FAILURES, Analysis.TIME_TO_REACT, Analysis.RISK_ALARMS) if r.has(t)]
    ssim_topics = r.topics_with_schema("ctxlog.Scalar", Analysis.SSIM_PREFIX)
    layout.has_monitor = bool(ev_topics or ssim_topics)
    for s in specs:
        if s.unit:
            layout.units.setdefault(s.parameter, s.unit)

    # Event records (small), read once.
    violations = r.events(Analysis.VIOLATIONS) if r.has(Analysis.VIOLATIONS) else []
    failures = r.events(Analysis.FAILURES) if r.has(Analysis.FAILURES) else []
    reacts = r.events(Analysis.TIME_TO_REACT) if r.has(Analysis.TIME_TO_REACT) else []
    alarms = r.events(Analysis.RISK_ALARMS) if r.has(Analysis.RISK_ALARMS) else []
    if reacts:
        first = min(reacts, key=lambda e: e.start_ns)
        layout.time_selection_s = (_s(first.start_ns, t0), _s(first.end_ns, t0))
    elif violations:  # no failure: select (and loop over) the first violation
        first = min(violations, key=lambda e: e.start_ns)
        layout.time_selection_s = (_s(first.start_ns, t0), _s(max(first.end_ns, first.start_ns), t0))

    # Which parameters get a plot, per arm.
    kins = {}
    for topic, arm in zip(kin_topics, arms, strict=True):
        kin = r.kinematics(topic)
        kins[arm] = kin
        cols = kin.columns()
        params = [p for p in PLOT_PARAMS if p in cols]
        params += [s.parameter for s in specs if s.arm == arm and s.parameter in cols
                   and s.parameter not in params]
        layout.params[arm] = params
        if joints and kin.joint_positions is not None:
            layout.joints.append(arm)
        (layout.arms if arm in PATIENT_ARMS else layout.hidden_arms).append(arm)
    for s in specs:
        if s.arm not in kins or s.parameter not in layout.params.get(s.arm, []):
            summary.warnings.append(f"bounds for {s.arm} {s.parameter}: no such kinematic series in "
                                    f"the log; bounds not drawn")

    rec.save(str(part), default_blueprint=build_blueprint(layout))
    snd = _Sender(rec, t0, ref)

    # Video, in batches of frames.
    if video:
        for cam, ent in zip(cameras, layout.cameras, strict=True):
            summary.frames += _send_video(r, snd, cam, ent, np.sort(frame_times[cam]))
        summary.cameras = layout.cameras

    # Kinematics: one send per series (1 kHz series skip the frame index to keep files small).
    for arm, kin in kins.items():
        cols = kin.columns()
        summary.arms.append(arm)
        summary.kinematic_samples += len(kin)
        for p in layout.params[arm]:
            style = rr.SeriesLines(names=p, colors=[_COLORS.get(p, (120, 80, 200))], widths=1.5)
            snd.scalars(f"{KIN_ROOT}/{arm}/{p}", kin.t_ns, cols[p], style, with_frame=False)
        if arm in layout.joints:
            jp = kin.joint_positions
            assert jp is not None
            n_j = jp.shape[1]
            rec.log(f"{KIN_ROOT}/{arm}/joints", rr.SeriesLines(names=[f"j{i}" for i in range(n_j)]),
                    static=True)
            snd.send(f"{KIN_ROOT}/{arm}/joints", kin.t_ns,
                     rr.Scalars.columns(scalars=jp).partition([n_j] * len(kin)), with_frame=False)

    # Subtask lanes.
    track: Labels | None = None
    for topic, name in lanes:
        lb = r.labels(topic)
        names = {**bound_names, **lb.names} if topic.startswith(Topic.ANALYSIS_PREFIX) else lb.names
        states = [readable_label(names.get(i, f"subtask {i}"), i) for i in lb.ids.tolist()]
        snd.send(f"{LANES_ROOT}/{name}", lb.t_ns, rr.StateChange.columns(state=states))
        if lb.confidence is not None and len(lb.t_ns) > 1:  # the segmenter's confidence, a step per segment
            path = "causal" if topic == Analysis.SUBTASK_CAUSAL else "offline"
            ok = np.isfinite(lb.confidence[:-1])
            tt = np.stack([lb.t_ns[:-1], lb.t_ns[1:] - 1], axis=1)[ok].reshape(-1)
            style = rr.SeriesLines(names=f"confidence ({path})", widths=1.0,
                                   colors=[(60, 160, 200) if path == "offline" else (40, 100, 160)])
            snd.scalars(f"{MONITOR_ROOT}/confidence/{path}", tt, np.repeat(lb.confidence[:-1][ok], 2), style)
        if topic == track_topic:
            track = lb
            summary.subtask_track = topic
            summary.segments = len(lb.spans())

    # Bounds stepping with the subtask in force.
    if specs and track is None:
        summary.warnings.append(f"{Attachment.BOUNDS} present but no {Analysis.SUBTASK} labels: bounds not drawn")
    for s in specs:
        if track is None or s.parameter not in layout.params.get(s.arm, []):
            continue
        tt, lo, hi = bound_steps(track, s.bounds, t1)
        base = f"{KIN_ROOT}/{s.arm}/{s.parameter}"
        for side, vals in (("lower", lo), ("upper", hi)):
            style = rr.SeriesLines(names=f"{side} bound", colors=[_BOUND_COLOR], widths=1.0,
                                   interpolation_mode="StepAfter")
            snd.scalars(f"{base}/{side}", tt, vals, style)
        summary.bounds_drawn.append(f"{s.arm}/{s.parameter}")

    # Violations: warnings, 0/1 flag per decoding, and the extreme value on the parameter's plot.
    if violations:
        entries = []
        for v in violations:
            md = v.metadata
            entries.append((v.start_ns, "violation: {arm} {parameter} {bound} bound {limit} {unit} "
                            "exceeded (extreme {extreme}) in {sub} [{decoding}]; {dur:.3f} s".format(
                                arm=md.get("arm", "?"), parameter=md.get("parameter", "?"),
                                bound=md.get("bound", "?"), limit=md.get("limit", "?"),
                                unit=md.get("unit", ""), extreme=md.get("extreme", "?"),
                                sub=" -> ".join(readable_label(x.strip()) for x in (
                                    md.get("subtasks") or md.get("subtask_name") or md.get("subtask", "?")
                                ).split(" -> ")),
                                decoding=decoding_of(md, "?"), dur=(v.end_ns - v.start_ns) / 1e9),
                            "WARN"))
        snd.text(f"{EVENTS_ROOT}/violations", entries)
        by_decoding: dict[str, list[EventRecord]] = {}
        for v in violations:
            by_decoding.setdefault(decoding_of(v.metadata) or "offline", []).append(v)
        for dec, evs in sorted(by_decoding.items()):
            tt, vv = flag_steps(evs, t0, t1)
            style = rr.SeriesLines(names=f"violation ({dec})", widths=2.0,
                                   colors=[(240, 170, 0) if dec == "offline" else (200, 120, 0)],
                                   interpolation_mode="StepAfter")
            snd.scalars(f"{MONITOR_ROOT}/violation/{dec}", tt, vv, style)
        pts: dict[str, list[tuple[int, float]]] = {}
        for v in violations:
            md = v.metadata
            key = f"{KIN_ROOT}/{md.get('arm', '')}/{md.get('parameter', '')}"
            try:
                val = float(md.get("extreme", "nan"))
            except ValueError:
                val = math.nan
            if md.get("parameter") in layout.params.get(md.get("arm", ""), []) and math.isfinite(val):
                pts.setdefault(key, []).append((v.start_ns, val))
        for key, pv in pts.items():
            pv.sort()
            marks = rr.SeriesPoints(names="violation", colors=[(240, 170, 0)], markers="diamond",
                                    marker_sizes=5.0)
            snd.scalars(f"{key}/violations", np.array([p[0] for p in pv], np.int64),
                        np.array([p[1] for p in pv]), marks)
        tt, st = span_states([(v.start_ns, v.end_ns, "{arm} {parameter} {bound} ({decoding})".format(
            arm=v.metadata.get("arm", "?"), parameter=v.metadata.get("parameter", "?"),
            bound=v.metadata.get("bound", "?"), decoding=decoding_of(v.metadata)))
            for v in violations])
        snd.send(f"{LANES_ROOT}/6_violations", tt, rr.StateChange.columns(state=pa.array(st, pa.string())))
        summary.violations = len(violations)
        summary.first_violation_s = _s(min(v.start_ns for v in violations), t0)

    # Vision failures: errors and a marker.
    if failures:
        entries = [(f.start_ns, "FAILURE: {typ} detected by {m} (confidence {c}){rest}".format(
            typ=f.metadata.get("type", "?"), m=f.metadata.get("method", "?"),
            c=f.metadata.get("confidence", "?"),
            rest=("; " + _fmt_meta(f.metadata, ("type", "method", "confidence")))
            if len(f.metadata) > 3 else ""), "ERROR") for f in failures]
        snd.text(f"{EVENTS_ROOT}/failures", entries)
        ft = np.sort(np.array([f.start_ns for f in failures], np.int64))
        marks = rr.SeriesPoints(names="failure", colors=[(220, 30, 30)], markers="cross",
                                marker_sizes=10.0)
        snd.scalars(f"{MONITOR_ROOT}/failure", ft, np.ones(len(ft)), marks)
        summary.failures = len(failures)
        summary.first_failure_s = _s(int(ft[0]), t0)

    # Failure-risk alarms (ctxlog annotate --risk): the predicted failure, as an error and a marker.
    if alarms:
        entries = [(a.start_ns, "PREDICTED FAILURE: {f} ({rule}) during {sub}".format(
            f=a.metadata.get("failure", "?"), rule=a.metadata.get("rule", "?"),
            sub=readable_label(a.metadata.get("subtask_name", "?"))), "ERROR") for a in alarms]
        snd.text(f"{EVENTS_ROOT}/risk", entries)
        at = np.sort(np.array([a.start_ns for a in alarms], np.int64))
        marks = rr.SeriesPoints(names="predicted failure", colors=[(255, 90, 0)], markers="up",
                                marker_sizes=10.0)
        snd.scalars(f"{MONITOR_ROOT}/risk_alarm", at, np.full(len(at), 0.75), marks)
        summary.risk_alarms = len(alarms)
        summary.first_risk_alarm_s = _s(int(at[0]), t0)

    # Time to react: a shaded lane span labelled with its value, a line at 0.5 on the monitor
    # plot, and its value in the event log.
    entries = []
    spans: list[tuple[int, int, str]] = []
    for i, ev in enumerate(sorted(reacts, key=lambda e: e.start_ns)):
        md = ev.metadata
        try:
            secs = float(md["seconds"])
        except (KeyError, ValueError):
            secs = (ev.end_ns - ev.start_ns) / 1e9
            summary.warnings.append(f"{Analysis.TIME_TO_REACT} event {i} at {_s(ev.start_ns, t0):.3f} s has no numeric "
                                    f"'seconds'; using the span length {secs:.3f} s")
        summary.time_to_react_s.append(secs)
        dec = decoding_of(md, "")
        label = f"time to react {secs:.2f} s" + (f" ({dec})" if dec else "")
        style = rr.SeriesLines(names=label, colors=[(160, 60, 220)], widths=4.0,
                               interpolation_mode="StepAfter")
        end = max(ev.end_ns, ev.start_ns)
        spans.append((ev.start_ns, end, label))
        snd.scalars(f"{MONITOR_ROOT}/time_to_react/{i}", np.array([ev.start_ns, end], np.int64),
                    np.array([0.5, 0.5]), style)
        text = (f"time to react {secs:.2f} s: first violation at {_s(ev.start_ns, t0):.3f} s"
                f" ({md.get('parameter', '?')}) -> failure {md.get('failure_type', '?')} at "
                f"{_s(ev.end_ns, t0):.3f} s" + (f" [{dec}]" if dec else ""))
        entries += [(ev.start_ns, f"start of {label}", "INFO"), (ev.end_ns, text, "INFO")]
    snd.text(f"{EVENTS_ROOT}/time_to_react", entries)
    if spans:
        tt, st = span_states(spans)
        snd.send(f"{LANES_ROOT}/7_time_to_react", tt,
                 rr.StateChange.columns(state=pa.array(st, pa.string())))

    # SSIM series.
    for topic in ssim_topics:
        cam = topic[len(Analysis.SSIM_PREFIX):].strip("/").replace("/", "_")
        t, ssim = r.scalars(topic)
        style = rr.SeriesLines(names=f"SSIM {cam}", colors=[(90, 160, 200)], widths=1.0)
        snd.scalars(f"{MONITOR_ROOT}/ssim/{cam}", t, ssim, style)

    # Ground-truth events (simulator / fault injection).
    for topic, ent in ((Topic.TRUTH_EVENTS, "truth"), (Topic.TRUTH_FAULT, "fault")):
        if not r.has(topic):
            continue
        evs = r.events(topic)
        units = dict(r.channel(topic).metadata)
        snd.text(f"{EVENTS_ROOT}/{ent}", [
            (e.start_ns, f"{ent}: {_truth_text(e.metadata, units) if ent == 'truth' else _fmt_meta(e.metadata)}"
             + (f" (until {_s(e.end_ns, t0):.3f} s)" if e.end_ns > e.start_ns else ""), "INFO")
            for e in evs])

    rec.flush()
    rec.disconnect()
    summary.rows = dict(snd.rows)


def _send_video(r: LogReader, snd: _Sender, topic: str, entity: str, times: np.ndarray) -> int:
    """Send the frames of ``topic`` as EncodedImage columns, FRAME_BATCH frames per call."""
    n_sent = 0
    frames = r.frames(topic)
    while True:
        batch = [fr for _, fr in zip(range(FRAME_BATCH), frames, strict=False)]
        if not batch:
            return n_sent
        t = np.array([fr.t_ns for fr in batch], np.int64)
        idx = snd.indexes(t, with_frame=False)
        idx.append(rr.TimeColumn(FRAME_TIMELINE, sequence=np.searchsorted(times, t, side="left")))
        cols = rr.EncodedImage.columns(blob=[fr.data for fr in batch],
                                       media_type=[_MEDIA.get(fr.format.lower(), "image/jpeg")
                                                   for fr in batch])
        snd.rec.send_columns(entity, indexes=idx, columns=cols)
        snd.rows[entity] = snd.rows.get(entity, 0) + len(batch)
        n_sent += len(batch)

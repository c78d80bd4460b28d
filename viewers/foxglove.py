"""A Foxglove layout (3D-free) for canonical ctxlog logs, and a check of its message paths.

Foxglove opens an MCAP file directly; a layout (JSON, imported with *Layouts -> Import from
file*) arranges its panels. The layout here shows, from left to right:

- the endoscope video (Image panel, ``/camera/<name>``) above the violation log (Log panel,
  ``/ctxlog/violation_log``, foxglove.Log) and the raw violation events (Raw Messages panel,
  ``/ctxlog/violations``, foxglove.Event with its metadata);
- the subtask lanes (State Transitions panel: ``/ctxlog/subtask.name``,
  ``/ctxlog/subtask_causal.name``, ``/labels/subtask.name``, ``/labels/gesture.name``), a monitor
  plot (violation 0/1 per arm and parameter, time to react in s, predicted risk 0/1: the
  ``/ctxlog/plot/...`` channels ``ctxlog annotate`` writes, field ``value``) and an excess plot;
- one plot per arm and parameter: ``/kinematics/<arm>.position.x`` (m) or ``.grasper_angle``
  (rad) with the bounds of the subtask in force, ``/ctxlog/plot/bound/<arm>/<param>/lower.value``
  and ``/upper.value``.

:func:`layout_for_log` keeps only the paths a given log has; :data:`SHIPPED_LAYOUT` (written by
:func:`default_layout`) is the layout for a two-arm annotated log with every series.
docs/foxglove.md lists the panels and paths.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ctxlog.log import Analysis, LogReader, Topic, write_text_atomic

SHIPPED_LAYOUT = Path(__file__).with_name("foxglove_layout.json")
PLOT = Analysis.PLOT_PREFIX
ARMS = ("left", "right")
PARAMS = {"x": ("position.x", "m"), "y": ("position.y", "m"), "z": ("position.z", "m"),
          "grasper": ("grasper_angle", "rad")}
DECODINGS = Analysis.DECODINGS  # offline, causal
LANE_PATHS = tuple(f"{t}.name" for t in (Analysis.SUBTASK, Analysis.SUBTASK_CAUSAL, Topic.LABEL_SUBTASK,
                                          Topic.LABEL_GESTURE, Topic.LABEL_ERROR))
_COLORS = {"x": "#e63c3c", "y": "#28aa46", "z": "#326ee6", "grasper": "#f09614", "bound": "#969696"}


def _series(path: str, label: str, color: str | None = None) -> dict[str, Any]:
    s: dict[str, Any] = {"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label}
    if color:
        s["color"] = color
    return s


def _plot(title: str, series: list[dict[str, Any]], y_label: str = "") -> dict[str, Any]:
    return {"title": title, "paths": series, "showXAxisLabels": True, "showYAxisLabels": True,
            "showLegend": True, "legendDisplay": "floating", "showPlotValuesInLegend": False,
            "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240,
            **({"yAxisLabel": y_label} if y_label else {})}


def _split(items: Sequence[Any], direction: str) -> Any:
    """A balanced binary split tree of panel ids (Foxglove's mosaic layout)."""
    if len(items) == 1:
        return items[0]
    half = len(items) // 2
    return {"first": _split(items[:half], direction), "second": _split(items[half:], direction),
            "direction": direction, "splitPercentage": 100.0 * half / len(items)}


def build_layout(*, camera: str | None, arms: Iterable[str], violation_series: Iterable[str],
                 excess_series: Iterable[str], ttr_decodings: Iterable[str], risk: bool,
                 bounds: Iterable[str], lanes: Iterable[str],
                 log_topic: str | None = Analysis.VIOLATION_LOG,
                 events_topic: str | None = Analysis.VIOLATIONS) -> dict[str, Any]:
    """A Foxglove layout over the given channels.

    Args:
        camera: image topic (``/camera/endoscope``) or None.
        arms: arms with a ``/kinematics/<arm>`` channel.
        violation_series: ``<decoding>/<arm>/<param>`` of ``/ctxlog/plot/violation/...``.
        excess_series: the same for ``/ctxlog/plot/excess/...``.
        ttr_decodings: decodings (offline, causal) with ``/ctxlog/plot/time_to_react/<decoding>``.
        risk: ``/ctxlog/plot/risk`` exists.
        bounds: ``<arm>/<param>`` with ``/ctxlog/plot/bound/<arm>/<param>/{lower,upper}``.
        lanes: label message paths for the State Transitions panel (``/ctxlog/subtask.name``, ...).
        log_topic: foxglove.Log topic for the Log panel, or None.
        events_topic: foxglove.Event topic for the Raw Messages panel, or None.
    """
    config: dict[str, Any] = {}
    left: list[str] = []
    if camera:
        config["Image!video"] = {"imageMode": {"imageTopic": camera}, "cameraTopic": camera}
        left.append("Image!video")
    if log_topic:
        config["Log!violations"] = {"topicToRender": log_topic, "minLogLevel": 1, "searchTerms": []}
        left.append("Log!violations")
    if events_topic:
        config["RawMessages!events"] = {"topicPath": events_topic, "diffEnabled": False,
                                        "expansion": "all"}
        left.append("RawMessages!events")

    mid: list[str] = []
    lanes = list(lanes)
    if lanes:
        config["StateTransitions!lanes"] = {
            "paths": [{"value": p, "timestampMethod": "receiveTime",
                       "label": p.rsplit(".", 1)[0].removeprefix("/")} for p in lanes],
            "isSynced": True}
        mid.append("StateTransitions!lanes")
    monitor = [_series(f"{PLOT}violation/{s}.value", f"violation {s.replace('/', ' ')}")
               for s in violation_series]
    monitor += [_series(f"{PLOT}time_to_react/{p}.value", f"time to react [s] ({p})", "#a03cdc")
                for p in ttr_decodings]
    if risk:
        monitor.append(_series(f"{PLOT}risk.value", "predicted failure", "#ff5a00"))
    if monitor:
        config["Plot!monitor"] = _plot("monitor: violation 0/1, time to react [s], predicted failure",
                                       monitor)
        mid.append("Plot!monitor")
    excess = [_series(f"{PLOT}excess/{s}.value", f"excess {s.replace('/', ' ')}") for s in excess_series]
    if excess:
        config["Plot!excess"] = _plot("excess over the bound [m or rad]", excess)
        mid.append("Plot!excess")

    bounds = set(bounds)
    columns: list[Any] = []
    for arm in arms:
        ids = []
        for param, (field, unit) in PARAMS.items():
            series = [_series(f"{Topic.kinematics(arm)}.{field}", f"{arm} {param}", _COLORS[param])]
            if f"{arm}/{param}" in bounds:
                series += [_series(f"{PLOT}bound/{arm}/{param}/{side}.value", f"{side} bound", _COLORS["bound"])
                           for side in ("lower", "upper")]
            pid = f"Plot!{arm}_{param}"
            config[pid] = _plot(f"{arm} {param} [{unit}]", series, unit)
            ids.append(pid)
        columns.append(_split(ids, "column"))

    parts = [_split(left, "column")] if left else []
    if mid:
        parts.append(_split(mid, "column"))
    parts += columns
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1, "messageOrder": "receiveTime"},
            "layout": _split(parts, "row")}


def default_layout() -> dict[str, Any]:
    """The shipped layout: two arms, endoscope, both decodings, every bounded parameter."""
    keys = [f"{p}/{a}/{q}" for p in DECODINGS for a in ARMS for q in PARAMS]
    return build_layout(camera=Topic.camera("endoscope"), arms=ARMS, violation_series=keys, excess_series=keys,
                        ttr_decodings=DECODINGS, risk=True, bounds=[f"{a}/{q}" for a in ARMS for q in PARAMS],
                        lanes=LANE_PATHS)


def layout_for_log(log: str | os.PathLike[str]) -> dict[str, Any]:
    """The layout restricted to the channels ``log`` has (every path in it exists in the log)."""
    with LogReader(log) as r:
        topics = set(r.topics)
        cams = r.camera_topics()
        arms = [a for a in ARMS if Topic.kinematics(a) in topics]

    def under(prefix: str) -> list[str]:
        return sorted(t[len(prefix):] for t in topics if t.startswith(prefix))

    bounds = sorted({b.rsplit("/", 1)[0] for b in under(f"{PLOT}bound/")})
    return build_layout(camera=cams[0] if cams else None, arms=arms,
                        violation_series=under(f"{PLOT}violation/"), excess_series=under(f"{PLOT}excess/"),
                        ttr_decodings=under(f"{PLOT}time_to_react/"), risk=f"{PLOT}risk" in topics,
                        bounds=bounds, lanes=[p for p in LANE_PATHS if p.split(".")[0] in topics],
                        log_topic=Analysis.VIOLATION_LOG if Analysis.VIOLATION_LOG in topics else None,
                        events_topic=Analysis.VIOLATIONS if Analysis.VIOLATIONS in topics else None)


def message_paths(layout: Mapping[str, Any]) -> dict[str, list[str]]:
    """Panel id -> the topics or message paths (``/topic.field.sub``) the layout opens."""
    out: dict[str, list[str]] = {}
    for pid, cfg in layout["configById"].items():
        paths = [p["value"] for p in cfg.get("paths", [])]
        for key in ("topicToRender", "topicPath", "cameraTopic"):
            if key in cfg:
                paths.append(cfg[key])
        if "imageMode" in cfg:
            paths.append(cfg["imageMode"]["imageTopic"])
        out[pid] = paths
    return out


def check_paths(layout: Mapping[str, Any], log: str | os.PathLike[str]) -> list[str]:
    """Paths of ``layout`` that ``log`` cannot serve: the topic is missing, or a field of the path
    is not in the channel's protobuf schema. Empty when every path resolves."""
    from google.protobuf import descriptor_pb2, descriptor_pool

    bad: list[str] = []
    with LogReader(log) as r:
        schemas = {ch.topic: r.summary.schemas.get(ch.schema_id) for ch in r.summary.channels.values()}
        pools: dict[str, Any] = {}
        for pid, paths in message_paths(layout).items():
            for path in paths:
                topic, _, fields = path.partition(".")
                sc = schemas.get(topic)
                if topic not in schemas:
                    bad.append(f"{pid}: {path}: no channel {topic}")
                    continue
                if not fields:
                    continue
                if sc is None or sc.encoding != "protobuf":
                    bad.append(f"{pid}: {path}: {topic} has no protobuf schema to resolve '{fields}'")
                    continue
                if sc.name not in pools:
                    pool = descriptor_pool.DescriptorPool()
                    for f in descriptor_pb2.FileDescriptorSet.FromString(sc.data).file:
                        pool.Add(f)
                    pools[sc.name] = pool.FindMessageTypeByName(sc.name)
                desc = pools[sc.name]
                for name in fields.split("."):
                    fd = desc.fields_by_name.get(name) if desc is not None else None
                    if fd is None:
                        bad.append(f"{pid}: {path}: {sc.name} has no field '{name}'")
                        break
                    desc = fd.message_type
    return bad


def write_layout(layout: Mapping[str, Any], out: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write ``layout`` as JSON (``OUT.part`` then rename)."""
    return write_text_atomic(out, json.dumps(layout, indent=1) + "\n", overwrite=overwrite)


if __name__ == "__main__":  # regenerate the shipped layout: python -m viewers.foxglove
    write_layout(default_layout(), SHIPPED_LAYOUT, overwrite=True)
    print(f"wrote {SHIPPED_LAYOUT}")

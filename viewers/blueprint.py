"""The default Rerun blueprint of a ctxlog review: one screen for the post-operative reviewer.

Layout (see docs/review.md for screenshots of the real viewer)::

    +---------------------------+-----------------------------------------------+
    | video (/camera/*, tabs)   | lanes (StateTimelineView /lanes): ctxlog      |
    |                           | offline, ctxlog causal, ground truth subtask  |
    |                           | and gesture, violations, time to react (a     |
    |                           | shaded span labelled "time to react 1.50 s")  |
    |                           +-----------------------------------------------+
    +---------------------------+ monitor: violation 0/1, failures, SSIM        |
    | event log (TextLogView    +-----------------------------------------------+
    | /events): time, level,    | per arm: x, y, z, grasper with the current    |
    | text (columns that fit)   | subtask's lower/upper bounds (one plot each)  |
    +---------------------------+-----------------------------------------------+

Every time view (lanes, monitor, kinematics) shows the whole log, 0 s to its duration, on one
linked time axis (``rrb.TimeAxis(link="LinkToGlobal", view_range=...)``), whatever the length of
the log. The time selection (and the loop of playback) is the first violation -> failure, so
the cursor starts at the first violation when the viewer plays.

Entity paths are built by :mod:`viewers.review`; this module only arranges views over them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import rerun.blueprint as rrb
import rerun.encodings as rre
from rerun.blueprint.encodings import TextLogColumn, TimelineColumn

from ctxlog.log import Analysis, Topic

TIMELINE = "time"  # duration since the log's first message (never "log_time": rerun owns that name)
FRAME_TIMELINE = "frame"  # video frame counter (sequence)

# Entity roots shared with viewers.review.
CAMERA_ROOT = "/camera"
KIN_ROOT = "/kinematics"
LANES_ROOT = "/lanes"
MONITOR_ROOT = "/monitor"
EVENTS_ROOT = "/events"

PLOT_PARAMS = ("x", "y", "z", "grasper")  # shown by default, in this order, per arm
UNITS = {"x": "m", "y": "m", "z": "m", "grasper": "rad"}

# Lane entities under LANES_ROOT, top to bottom (the lane view sorts them by path, hence the
# numeric prefixes), with the channel each one shows.
LANES = {
    "1_ctxlog_offline": Analysis.SUBTASK,
    "2_ctxlog_causal": Analysis.SUBTASK_CAUSAL,
    "3_truth_subtask": Topic.LABEL_SUBTASK,
    "4_truth_gesture": Topic.LABEL_GESTURE,
    "5_truth_error": Topic.LABEL_ERROR,
    "6_violations": Analysis.VIOLATIONS,
    "7_time_to_react": Analysis.TIME_TO_REACT,
}


@dataclass
class Layout:
    """What the export found, so the blueprint shows only views that have data."""

    cameras: list[str] = field(default_factory=list)  # entity paths, e.g. /camera/endoscope
    arms: list[str] = field(default_factory=list)  # patient-side arms shown: left, right
    params: dict[str, list[str]] = field(default_factory=dict)  # arm -> parameters plotted
    hidden_arms: list[str] = field(default_factory=list)  # e.g. master_left (data kept, view hidden)
    joints: list[str] = field(default_factory=list)  # arms with a joints entity
    units: dict[str, str] = field(default_factory=dict)  # parameter -> unit (from bounds)
    lanes: list[str] = field(default_factory=list)  # lane entity names (keys of LANES) with data
    has_monitor: bool = False
    duration_s: float = 0.0  # last message - first message, s
    time_selection_s: tuple[float, float] | None = None  # first violation -> failure, s from start

    @property
    def has_lanes(self) -> bool:
        return bool(self.lanes)


def time_axis(duration_s: float) -> rrb.TimeAxis:
    """The whole log, [0, duration_s] s, linked across views (zoom and pan move them together)."""
    rng = rre.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
                        end=rrb.TimeRangeBoundary.absolute(seconds=max(duration_s, 1e-3)))
    return rrb.TimeAxis(link="Independent", view_range=rng)


def whole_log() -> rrb.VisibleTimeRange:
    """Query every sample of the timeline, never a window around the cursor."""
    return rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                end=rrb.TimeRangeBoundary.infinite())


def _plot(layout: Layout, arm: str, param: str, unit: str, visible: bool = True) -> rrb.TimeSeriesView:
    origin = f"{KIN_ROOT}/{arm}/{param}"
    return rrb.TimeSeriesView(origin=origin, name=f"{arm} {param} [{unit}]", visible=visible,
                              plot_legend=rrb.PlotLegend(visible=False),
                              axis_x=time_axis(layout.duration_s), time_ranges=whole_log())


def _event_log() -> rrb.TextLogView:
    """Level and text (which starts with the time in s from the log start, so no column is cut);
    the entity path and the timeline columns are hidden."""
    columns = rrb.TextLogColumns(
        timeline_columns=[TimelineColumn(TIMELINE, visible=False),
                          TimelineColumn(FRAME_TIMELINE, visible=False),
                          TimelineColumn("log_time", visible=False)],
        text_log_columns=[TextLogColumn("LogLevel", visible=True), TextLogColumn("Body", visible=True),
                          TextLogColumn("EntityPath", visible=False)])
    return rrb.TextLogView(origin=EVENTS_ROOT, name="events (warnings, failures, time to react)",
                           columns=columns)


def build_blueprint(layout: Layout) -> rrb.Blueprint:
    """The default blueprint stored in the .rrd (``rec.save(path, default_blueprint=...)``)."""
    left: list[rrb.Container | rrb.View] = []
    if layout.cameras:
        cams = [rrb.Spatial2DView(origin=c, name=c.rsplit("/", 1)[-1]) for c in layout.cameras]
        left.append(cams[0] if len(cams) == 1 else rrb.Tabs(*cams, name="video"))
    left.append(_event_log())

    right: list[rrb.Container | rrb.View] = []
    shares: list[float] = []
    if layout.lanes:
        right.append(rrb.StateTimelineView(
            origin=LANES_ROOT, name="subtasks and gestures (ctxlog vs ground truth), violations, "
            "time to react", time_view=time_axis(layout.duration_s), time_ranges=whole_log()))
        shares.append(0.6 + 0.45 * len(layout.lanes))
    if layout.has_monitor:
        right.append(rrb.TimeSeriesView(
            origin=MONITOR_ROOT, name="monitor: violation 0/1, failure, time to react, SSIM",
            axis_y=rrb.ScalarAxis(range=(-0.05, 1.15)), axis_x=time_axis(layout.duration_s),
            time_ranges=whole_log(), plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True)))
        shares.append(1.6)
    plots: list[rrb.Container | rrb.View] = []
    for arm in layout.arms:
        col = [_plot(layout, arm, p, layout.units.get(p, UNITS.get(p, "")))
               for p in layout.params.get(arm, []) if p in PLOT_PARAMS]
        extra = [_plot(layout, arm, p, layout.units.get(p, ""), visible=False)
                 for p in layout.params.get(arm, []) if p not in PLOT_PARAMS]
        if arm in layout.joints:
            extra.append(rrb.TimeSeriesView(origin=f"{KIN_ROOT}/{arm}/joints", name=f"{arm} joints",
                                            visible=False, axis_x=time_axis(layout.duration_s),
                                            time_ranges=whole_log()))
        if col or extra:
            plots.append(rrb.Vertical(*col, *extra, name=f"{arm} arm"))
    hidden = [rrb.TimeSeriesView(origin=f"{KIN_ROOT}/{a}", name=f"{a}", visible=False,
                                 axis_x=time_axis(layout.duration_s), time_ranges=whole_log())
              for a in layout.hidden_arms]
    if plots or hidden:
        right.append(rrb.Horizontal(*plots, *hidden, name="kinematics and bounds"))
        shares.append(5.0)
    main = rrb.Horizontal(
        rrb.Vertical(*left, row_shares=[3.0, 2.0] if len(left) == 2 else None, name="video and events"),
        rrb.Vertical(*right, row_shares=shares or None, name="signals"),
        column_shares=[2.0, 3.0],
    )
    selection = None
    loop: Literal["Selection"] | None = None
    if layout.time_selection_s is not None:  # first violation -> failure: selected, and looped
        lo, hi = layout.time_selection_s
        selection = rrb.components.AbsoluteTimeRange(min=rre.TimeInt(nanos=round(lo * 1e9)),
                                                     max=rre.TimeInt(nanos=round(max(lo, hi) * 1e9)))
        loop = "Selection"
    time_panel = rrb.TimePanel(timeline=TIMELINE, state="collapsed", time_selection=selection,
                               loop_mode=loop, play_state="Playing" if loop else None)
    return rrb.Blueprint(main, rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), time_panel)

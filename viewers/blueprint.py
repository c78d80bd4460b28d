"""The default Rerun blueprint of a ctxlog review: one screen for the post-operative reviewer.

Layout (see docs/review.md for a drawing)::

    +---------------------------+-----------------------------------------------+
    | video (/camera/*, tabs)   | subtask lanes (StateTimelineView /lanes)      |
    |                           +-----------------------------------------------+
    |                           | monitor: violation 0/1, failures, time to     |
    |                           | react span, SSIM  (TimeSeriesView /monitor)   |
    +---------------------------+-----------------------------------------------+
    | event log (TextLogView    | per arm: x, y, z, grasper with the current    |
    | /events): warnings,       | subtask's lower/upper bounds (one plot each)  |
    | errors, time to react     | joints (hidden), other bounded parameters     |
    +---------------------------+-----------------------------------------------+

Entity paths are built by :mod:`viewers.review`; this module only arranges views over them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import rerun.blueprint as rrb
import rerun.encodings as rre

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


@dataclass
class Layout:
    """What the export found, so the blueprint shows only views that have data."""

    cameras: list[str] = field(default_factory=list)  # entity paths, e.g. /camera/endoscope
    arms: list[str] = field(default_factory=list)  # patient-side arms shown: left, right
    params: dict[str, list[str]] = field(default_factory=dict)  # arm -> parameters plotted
    hidden_arms: list[str] = field(default_factory=list)  # e.g. master_left (data kept, view hidden)
    joints: list[str] = field(default_factory=list)  # arms with a joints entity
    units: dict[str, str] = field(default_factory=dict)  # parameter -> unit (from bounds)
    has_lanes: bool = False
    has_monitor: bool = False
    time_selection_s: tuple[float, float] | None = None  # first violation -> failure, s from start


def _plot(arm: str, param: str, unit: str, visible: bool = True) -> rrb.TimeSeriesView:
    origin = f"{KIN_ROOT}/{arm}/{param}"
    return rrb.TimeSeriesView(origin=origin, name=f"{arm} {param} [{unit}]", visible=visible,
                              plot_legend=rrb.PlotLegend(visible=False))


def build_blueprint(layout: Layout) -> rrb.Blueprint:
    """The default blueprint stored in the .rrd (``rec.save(path, default_blueprint=...)``)."""
    left: list[rrb.Container | rrb.View] = []
    if layout.cameras:
        cams = [rrb.Spatial2DView(origin=c, name=c.rsplit("/", 1)[-1]) for c in layout.cameras]
        left.append(cams[0] if len(cams) == 1 else rrb.Tabs(*cams, name="video"))
    left.append(rrb.TextLogView(origin=EVENTS_ROOT, name="events (warnings, failures, time to react)"))

    right: list[rrb.Container | rrb.View] = []
    shares: list[float] = []
    if layout.has_lanes:
        right.append(rrb.StateTimelineView(origin=LANES_ROOT, name="subtask"))
        shares.append(1.0)
    if layout.has_monitor:
        right.append(rrb.TimeSeriesView(
            origin=MONITOR_ROOT, name="monitor: violation, failure, time to react, SSIM",
            axis_y=rrb.ScalarAxis(range=(-0.05, 1.15)),
            plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True)))
        shares.append(1.6)
    plots: list[rrb.Container | rrb.View] = []
    for arm in layout.arms:
        col = [_plot(arm, p, layout.units.get(p, UNITS.get(p, "")))
               for p in layout.params.get(arm, []) if p in PLOT_PARAMS]
        extra = [_plot(arm, p, layout.units.get(p, ""), visible=False)
                 for p in layout.params.get(arm, []) if p not in PLOT_PARAMS]
        if arm in layout.joints:
            extra.append(rrb.TimeSeriesView(origin=f"{KIN_ROOT}/{arm}/joints", name=f"{arm} joints",
                                            visible=False))
        if col or extra:
            plots.append(rrb.Vertical(*col, *extra, name=f"{arm} arm"))
    hidden = [rrb.TimeSeriesView(origin=f"{KIN_ROOT}/{a}", name=f"{a}", visible=False)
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
    if layout.time_selection_s is not None:  # highlight first violation -> failure in the time panel
        lo, hi = layout.time_selection_s
        selection = rre.AbsoluteTimeRange(min=rre.TimeInt(nanos=round(lo * 1e9)),
                                          max=rre.TimeInt(nanos=round(max(lo, hi) * 1e9)))
    time_panel = rrb.TimePanel(timeline=TIMELINE, state="expanded", time_selection=selection)
    return rrb.Blueprint(main, rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), time_panel)


"""A static PNG of a review .rrd, laid out like its default blueprint (for docs and headless boxes).

Reads the .rrd back with rerun's own reader (``rerun.chunk.RrdReader``), so the picture shows what
the file holds: the video frame at the first failure, the subtask lanes, the monitor plot
(violation flag, failure markers, time-to-react span, SSIM), per-arm x/y/z/grasper with their
stepping bounds, and the event log.

Usage: python -m viewers.preview REVIEW.rrd OUT.png
"""

from __future__ import annotations

import collections
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .blueprint import (
    CAMERA_ROOT,
    EVENTS_ROOT,
    KIN_ROOT,
    LANES_ROOT,
    MONITOR_ROOT,
    PLOT_PARAMS,
    TIMELINE,
)


def load_rrd(path: str | Path) -> dict[str, dict[str, Any]]:
    """Entity -> {"t": s float64[n], column -> list per row, "static": {column: value}} (``time``)."""
    from rerun.chunk import RrdReader

    parts: dict[str, list[Any]] = collections.defaultdict(list)
    static: dict[str, dict[str, Any]] = collections.defaultdict(dict)
    for c in RrdReader(str(path)).stream():
        if TIMELINE in c.timeline_names:
            parts[c.entity_path].append(c.to_record_batch())
        elif not c.timeline_names:
            b = c.to_record_batch()
            static[c.entity_path].update({n: b.column(n).to_pylist()[-1] for n in b.schema.names
                                          if ":" in n})
    out: dict[str, dict[str, Any]] = {}
    for ent, batches in parts.items():
        d: dict[str, Any] = {"t": np.concatenate(
            [b.column(TIMELINE).cast("int64").to_numpy() for b in batches]) / 1e9}
        for name in batches[0].schema.names:
            if ":" in name:
                d[name] = [v for b in batches for v in b.column(name).to_pylist()]
        order = np.argsort(d["t"], kind="stable")
        out[ent] = {k: (v[order] if k == "t" else [v[i] for i in order]) for k, v in d.items()}
        out[ent]["static"] = static.get(ent, {})
    return out


def _scal(d: dict[str, Any]) -> np.ndarray:
    return np.array([np.nan if v is None else v[0] for v in d["Scalars:scalars"]], float)


def render_preview(rrd: str | Path, png: str | Path, *, title: str | None = None) -> Path:
    """Draw the review layout of ``rrd`` into ``png`` (matplotlib, Agg)."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = load_rrd(rrd)
    arms = sorted({e.split("/")[2] for e in data if e.startswith(KIN_ROOT + "/")} & {"left", "right"})
    t_end = max(float(d["t"].max()) for d in data.values())
    fail = data.get(f"{MONITOR_ROOT}/failure")
    t_focus = float(fail["t"][0]) if fail else t_end / 2

    fig = plt.figure(figsize=(17, 10.5), constrained_layout=True)
    outer = fig.add_gridspec(1, 2, width_ratios=[2, 3])
    left = outer[0].subgridspec(2, 1, height_ratios=[3, 2])
    right = outer[1].subgridspec(3, 1, height_ratios=[1, 1.6, 5])
    fig.suptitle(title or f"ctxlog review: {Path(rrd).name} (static preview of the default blueprint)")

    # Video at the first failure.
    ax = fig.add_subplot(left[0])
    cams = [e for e in data if e.startswith(CAMERA_ROOT + "/")]
    if cams:
        d = data[cams[0]]
        i = max(0, int(np.searchsorted(d["t"], t_focus, side="right")) - 1)
        blob = np.asarray(d["EncodedImage:blob"][i][0], np.uint8)
        img = cv2.imdecode(blob, cv2.IMREAD_COLOR)
        if img is None:  # a damaged frame: say so instead of drawing nothing
            ax.set_title(f"{cams[0]}  (frame at t = {d['t'][i]:.2f} s does not decode)")
        else:
            ax.imshow(img[:, :, ::-1])
            ax.set_title(f"{cams[0]}  (frame at t = {d['t'][i]:.2f} s)")
    ax.set_axis_off()

    # Event log.
    ax = fig.add_subplot(left[1])
    ax.set_axis_off()
    ax.set_title(f"{EVENTS_ROOT} (TextLogView)", loc="left")
    entries = sorted((float(t), lv[0], tx[0], e.rsplit("/", 1)[-1]) for e, d in data.items()
                     if e.startswith(EVENTS_ROOT + "/")
                     for t, lv, tx in zip(d["t"], d["TextLog:level"], d["TextLog:text"], strict=True))
    colors = {"WARN": "#c98a00", "ERROR": "#d02020", "INFO": "#404040"}
    for k, (t, lv, tx, src) in enumerate(entries[:16]):
        tx = tx.removeprefix(f"{t:.3f} s  ")  # the text starts with its time (viewers.review)
        ax.text(0, 1 - k * 0.062, f"{t:8.3f} s  {lv:<5} {src:<13} {tx[:90]}", family="monospace",
                fontsize=7.5, color=colors.get(lv, "black"), transform=ax.transAxes, va="top")

    # Subtask lanes.
    ax = fig.add_subplot(right[0])
    lanes = sorted(e for e in data if e.startswith(LANES_ROOT + "/"))
    palette = plt.get_cmap("tab10")
    names: dict[str, int] = {}
    for k, e in enumerate(lanes):
        d = data[e]
        ts = np.r_[d["t"], t_end]
        for j, st in enumerate(s[0] for s in d["StateChange:state"]):
            if st is None or st == "unlabelled":  # a gap (null state) or no label
                continue
            c = palette(names.setdefault(st, len(names)) % 10)
            ax.broken_barh([(ts[j], ts[j + 1] - ts[j])], (k - 0.4, 0.8), color=c)
            ax.text(ts[j] + 0.02 * t_end / 10, k, st, va="center", fontsize=7, clip_on=True)
    ax.set_yticks(range(len(lanes)), [e.rsplit("/", 1)[-1] for e in lanes])
    ax.invert_yaxis()  # top to bottom, as in the viewer
    ax.set_xlim(0, t_end)
    ax.set_title(f"{LANES_ROOT} (StateTimelineView)", loc="left")

    # Monitor.
    ax = fig.add_subplot(right[1], sharex=ax)
    for e, d in sorted(data.items()):
        if not e.startswith(MONITOR_ROOT + "/"):
            continue
        v = _scal(d)
        if "/violation/" in e:
            ax.step(d["t"], v, where="post", lw=2, color="#f0aa00", label=f"violation ({e.rsplit('/', 1)[-1]})")
        elif e.endswith("/failure"):
            ax.plot(d["t"], v, "x", ms=12, mew=3, color="#d01e1e", label="failure")
        elif "/time_to_react/" in e:
            label = (d["static"].get("SeriesLines:names") or [e.rsplit("/", 1)[-1]])[0]
            ax.step(d["t"], v, where="post", lw=5, color="#a03cdc", label=label)
            ax.annotate(label, (d["t"].mean(), 0.55), ha="center", color="#a03cdc", fontsize=10,
                        weight="bold")
        elif "/ssim/" in e:
            ax.plot(d["t"], v, lw=1, color="#5aa0c8", label=f"SSIM {e.rsplit('/', 1)[-1]}")
    ax.set_ylim(-0.05, 1.15)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower left", fontsize=7, ncols=4)
    else:
        ax.text(0.5, 0.5, "plain log: no /ctxlog analysis channels (not in the blueprint)",
                ha="center", transform=ax.transAxes, color="gray")
    ax.set_title(f"{MONITOR_ROOT} (TimeSeriesView)", loc="left")

    # Kinematics with bounds.
    grid = right[2].subgridspec(len(PLOT_PARAMS), max(1, len(arms)))
    for a, arm in enumerate(arms):
        for p, param in enumerate(PLOT_PARAMS):
            base = f"{KIN_ROOT}/{arm}/{param}"
            if base not in data:
                continue
            ax = fig.add_subplot(grid[p, a])
            d = data[base]
            ax.plot(d["t"], _scal(d), lw=1, color={"x": "#e63c3c", "y": "#28aa46", "z": "#326ee6",
                                                    "grasper": "#f09614"}[param])
            for side in ("lower", "upper"):
                if f"{base}/{side}" in data:
                    b = data[f"{base}/{side}"]
                    ax.step(b["t"], _scal(b), where="post", color="#969696", lw=1)
            if f"{base}/violations" in data:
                b = data[f"{base}/violations"]
                ax.plot(b["t"], _scal(b), "D", color="#f0aa00", ms=5)
            ax.set_xlim(0, t_end)
            ax.set_title(f"{arm} {param}", fontsize=8, loc="left", pad=2)
            ax.tick_params(labelsize=7)
    out = Path(png)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python -m viewers.preview REVIEW.rrd OUT.png")
    print(render_preview(sys.argv[1], sys.argv[2]))

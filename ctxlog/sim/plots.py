"""Figures of simulated logs (matplotlib, Agg): x and grasper angle over time, one frame.

``python -m ctxlog.sim.plots sample_logs docs/img`` writes sim_demos.png and sim_frame.png.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..log import LogReader, Topic
from .task import SUBTASKS


def plot_demos(logs: list[Path], out: Path) -> Path:
    """Left-arm x (mm) and grasper angle (rad) against time, subtask spans shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(logs), 2, figsize=(12, 2.1 * len(logs)), sharex="col", squeeze=False)
    cmap = plt.get_cmap("tab10")
    for row, path in enumerate(logs):
        with LogReader(path) as r:
            kin = r.kinematics(Topic.KIN_LEFT)
            labels = r.labels(Topic.LABEL_SUBTASK)
            events = r.events(Topic.TRUTH_EVENTS)
            faults = r.events(Topic.TRUTH_FAULT) if r.has(Topic.TRUTH_FAULT) else []
        if kin.position is None or kin.grasper_angle is None:
            raise InputError(f"{path}: {Topic.KIN_LEFT} lacks position or grasper_angle; the demo plot "
                             "shows both")
        t0 = kin.t_ns[0]
        t = (kin.t_ns - t0) / 1e9
        for col, (y, name) in enumerate(((kin.position[:, 0] * 1e3, "x (mm)"),
                                         (kin.grasper_angle, "grasper (rad)"))):
            ax = axes[row, col]
            for a, b, i in labels.spans():
                ax.axvspan((a - t0) / 1e9, (b - t0) / 1e9, color=cmap(i), alpha=0.12, lw=0)
            ax.plot(t, y, lw=1.0, color="k")
            for f in faults:
                ax.axvspan((f.start_ns - t0) / 1e9, (f.end_ns - t0) / 1e9, color="red", alpha=0.25, lw=0)
            for e in events:
                ax.axvline((e.start_ns - t0) / 1e9, color="C3", lw=0.8, ls="--")
                if col == 1:
                    ax.text((e.start_ns - t0) / 1e9, 1.6,
                            e.metadata["type"].replace("block_", ""), fontsize=6, rotation=90,
                            va="top", ha="right", color="C3")
            ax.set_ylabel(name, fontsize=8)
            if col == 0:
                ax.set_title(path.stem, fontsize=8, loc="left")
    for col in range(2):
        axes[-1, col].set_xlabel("time (s)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i), alpha=0.3) for i in SUBTASKS]
    fig.legend(handles, [f"{i} {n}" for i, n in SUBTASKS.items()], loc="upper center", ncol=7,
               fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def save_frame(log: Path, out: Path, at_s: float) -> Path:
    import cv2

    with LogReader(log) as r:
        t0 = r.start_ns
        frame = next(f for f in r.frames(Topic.camera("endoscope")) if f.t_ns - t0 >= at_s * 1e9)
        img = frame.image()
    cv2.imwrite(str(out), img)
    return out


def render_frame(out: Path, subject: int = 2, trial: int = 1, seed: int = 2001,
                 at_s: float = 4.6) -> Path:
    """A full-resolution (640x480) frame of a freshly generated demonstration."""
    import cv2

    from .replay import generate

    res = generate(subject, trial, seed)
    k = int(np.searchsorted(res.frame_t_ns - res.left.t_ns[0], at_s * 1e9))
    for i, (_, img) in enumerate(res.frames()):
        if i == k:
            cv2.imwrite(str(out), img)
            break
    return out


if __name__ == "__main__":  # pragma: no cover
    src, dst = Path(sys.argv[1]), Path(sys.argv[2])
    names = ["S1_T1", "S2_T2", "S3_T1", "S4_T2", "S5_T1", "F1_grasper_open", "F2_grasper_closed_drop",
             "F3_jump"]
    plot_demos([src / f"{n}.mcap" for n in names], dst / "sim_demos.png")
    render_frame(dst / "sim_frame.png")

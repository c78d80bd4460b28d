"""Writers for a simulated log: canonical MCAP, ground-truth JSON, and the raw Raven setup
(``rostopic echo -p`` CSV of ``raven_state``, a video file and its frame-timestamps CSV).

All outputs are written atomically (``*.part`` then rename) and carry no wall-clock time, so a
log regenerated from its seed is byte-identical.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..log import Kinematics, Labels, LogWriter, Meta, Topic
from .kinematics import matrix_from_quat
from .replay import SimResult
from .task import CONTROL_HZ, ROBOT, VIDEO_FPS
from .world import truth_channel_metadata

CAMERA = "endoscope"
CAMERA_TOPIC = Topic.camera(CAMERA)
VIDEO_FOURCC = "mp4v"  # works with opencv-python-headless' FFMPEG build (avc1/H.264 does not)
VIDEO_EXT = ".mp4"
FRAME_ID = "/0_link"


def _atomic(path: Path) -> Path:
    return path.with_name(path.name + ".part")


def provenance(res: SimResult, source_files: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    p = {"source_format": "sim", "source_files": json.dumps(source_files or []),
         "original_units": json.dumps({"position": "m", "grasper_angle": "rad",
                                       "joint_positions": "rad (insertion m)"}),
         "original_rates_hz": json.dumps({"kinematics": CONTROL_HZ, "video": VIDEO_FPS}),
         "converter": "ctxlog.sim", "ctxlog_version": __version__,
         "video": json.dumps({"width": res.width, "height": res.height})}
    p.update({k: (v if isinstance(v, str) else json.dumps(v)) for k, v in res.provenance.items()})
    return p


def write_mcap(res: SimResult, path: str | os.PathLike[str], *, jpeg_quality: int = 90,
               overwrite: bool = False, zstd_level: int = 19, raw_dir: str | os.PathLike[str] | None = None,
               raw_stem: str | None = None, source_files: list[dict[str, Any]] | None = None,
               keep_labels: Labels | None = None, frame_chunks: bool = True) -> Path:
    """Write the canonical log; with ``raw_dir`` also the raw Raven setup (same frames).
    ``frame_chunks``: see :class:`~ctxlog.log.LogWriter` (False for the shipped sample logs)."""
    from .camera import encode_jpeg

    path = Path(path)
    video = None
    if raw_dir is not None:
        raw_dir = Path(raw_dir)
        stem = raw_stem or path.stem
        write_raven_csv(res, raw_dir / f"{stem}.csv", overwrite=overwrite)
        write_frame_times(res, raw_dir / f"{stem}_frames.csv", overwrite=overwrite)
        video = _VideoOut(raw_dir / f"{stem}{VIDEO_EXT}", res.width, res.height, overwrite)
    kmeta = {"robot": ROBOT, "source_rate_hz": str(CONTROL_HZ),
             "source_units": json.dumps({"position": "um", "jpos": "deg", "grasp_d": "rad"})}
    try:
        with LogWriter(path, overwrite=overwrite, chunk_size=4 << 20, zstd_level=zstd_level,
                       frame_chunks=frame_chunks) as w:
            w.write_kinematics(Topic.KIN_LEFT, res.left, {"arm": "left", **kmeta})
            w.write_kinematics(Topic.KIN_RIGHT, res.right, {"arm": "right", **kmeta})
            labels = keep_labels if keep_labels is not None else res.labels
            if labels is not None:
                w.write_labels(Topic.LABEL_SUBTASK, labels, kind="subtask",
                               metadata={"source": "simulator"})
            w.write_events(Topic.TRUTH_EVENTS,
                           [(e.start_ns, e.end_ns, e.metadata()) for e in res.events],
                           metadata=truth_channel_metadata("ctxlog.sim world model"))
            if res.faults:
                w.write_events(Topic.TRUTH_FAULT,
                               [(f.start_ns, f.end_ns, f.meta) for f in res.faults],
                               metadata={"source": "ctxlog.sim"})
            fmeta = {"fps": f"{VIDEO_FPS:g}", "width": str(res.width), "height": str(res.height),
                     "jpeg_quality": str(jpeg_quality), "camera": "ctxlog.sim.camera (pinhole)"}
            for t, img in res.frames():
                w.add_frame(CAMERA_TOPIC, t, encode_jpeg(img, jpeg_quality), frame_id=CAMERA,
                            metadata=fmeta)
                if video is not None:
                    video.write(img)
            w.add_metadata(Meta.PROVENANCE, provenance(res, source_files))
    except BaseException:
        if video is not None:
            video.abort()
        raise
    if video is not None:
        video.close()
    return path


class _VideoOut:
    def __init__(self, path: Path, width: int, height: int, overwrite: bool) -> None:
        import cv2

        if path.exists() and not overwrite:
            raise FileExistsError(f"{path}: exists (pass --force to replace it)")
        self.path = path
        self.part = path.with_name(path.stem + ".part" + path.suffix)  # keep the extension for FFMPEG
        self.w = cv2.VideoWriter(str(self.part), cv2.VideoWriter.fourcc(*VIDEO_FOURCC), VIDEO_FPS,
                                 (width, height))
        if not self.w.isOpened():
            raise RuntimeError(f"{path}: OpenCV cannot open a {VIDEO_FOURCC} video writer")

    def write(self, img: np.ndarray) -> None:
        self.w.write(img)

    def close(self) -> None:
        self.w.release()
        os.replace(self.part, self.path)

    def abort(self) -> None:
        self.w.release()
        if self.part.exists():
            self.part.unlink()


def write_frame_times(res: SimResult, path: Path, *, overwrite: bool = False) -> Path:
    """``frame,t_ns``: the capture time (ns since the epoch) of every video frame."""
    _check(path, overwrite)
    part = _atomic(path)
    with open(part, "w", newline="\n") as f:
        f.write("frame,t_ns\n")
        f.writelines(f"{i},{t}\n" for i, t in enumerate(res.frame_t_ns.tolist()))
    os.replace(part, path)
    return path


def _check(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists (pass --force to replace it)")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: directory {path.parent} does not exist")


def raven_columns() -> list[str]:
    cols = ["%time", "field.hdr.seq", "field.hdr.stamp", "field.hdr.frame_id", "field.runlevel",
            "field.sublevel"]
    cols += [f"field.pos{i}" for i in range(6)]
    cols += [f"field.ori{i}" for i in range(18)]
    cols += [f"field.pos_d{i}" for i in range(6)]
    cols += [f"field.jpos{i}" for i in range(16)]
    cols += [f"field.grasp_d{i}" for i in range(2)]
    cols += ["field.seg_label"]
    return cols


def _raven_field(kin: Kinematics, name: str, arm: str) -> np.ndarray:
    """Field ``name`` of ``kin`` (SI units); ValueError if the arm does not carry it."""
    v: np.ndarray | None = getattr(kin, name)
    if v is None:
        raise ValueError(f"the Raven CSV needs the {arm} arm's {name}, which the kinematics lack")
    return v


def write_raven_csv(res: SimResult, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """The ``raven_state`` topic as ``rostopic echo -p`` writes it (one row per 1 kHz sample).

    Units as on the robot: ``pos``/``pos_d`` integer micrometres (left x, y, z then right),
    ``ori`` the two 3x3 tool rotation matrices row-major (left then right), ``jpos`` degrees
    (0-7 left, 8-15 right; the insertion joint 2/10 is its metre value times 180/pi, as Raven's
    uniform RAD2DEG conversion gives), ``grasp_d`` rad, ``seg_label`` the subtask id.
    ``field.hdr.stamp`` is the sample time, ``%time`` the (later) receive time, both ns.
    """
    path = Path(path)
    _check(path, overwrite)
    left, right = res.left, res.right
    n = len(left)
    if len(right) != n or (right.t_ns != left.t_ns).any():
        raise ValueError("the Raven CSV needs both arms sampled on the same clock")
    rng = np.random.default_rng(np.random.SeedSequence([res.seed, 41]))
    stamp = left.t_ns
    recv = stamp + rng.integers(80_000, 600_001, n)
    seg = (res.labels.at(stamp) if res.labels is not None else np.full(n, -1)).astype(np.int64)
    arms = (("left", left), ("right", right))
    pos = np.c_[tuple(_raven_field(k, "position", a) for a, k in arms)] * 1e6
    pos_d = np.c_[tuple(_raven_field(k, "position_desired", a) for a, k in arms)] * 1e6
    ori = np.c_[tuple(matrix_from_quat(_raven_field(k, "orientation", a)).reshape(n, 9) for a, k in arms)]
    jpos = np.rad2deg(np.c_[tuple(_raven_field(k, "joint_positions", a) for a, k in arms)])
    grasp = np.c_[tuple(_raven_field(k, "grasper_angle", a) for a, k in arms)]
    cols: list[np.ndarray] = [recv, np.arange(n), stamp, np.full(n, 3), np.zeros(n, np.int64)]
    fmt = ["%d", "%d", "%d", FRAME_ID, "%d", "%d"]
    cols += list(np.round(pos).astype(np.int64).T)
    fmt += ["%d"] * 6
    cols += list(ori.T)
    fmt += ["%.4f"] * 18
    cols += list(np.round(pos_d).astype(np.int64).T)
    fmt += ["%d"] * 6
    cols += list(jpos.T)
    fmt += ["%.3f"] * 16
    cols += list(grasp.T)
    fmt += ["%.4f"] * 2
    cols.append(seg)
    fmt.append("%d")
    rows = np.empty((n, len(cols)), object)
    for k, c in enumerate(cols):
        rows[:, k] = c.tolist()
    line = ",".join(fmt) + "\n"
    part = _atomic(path)
    with open(part, "w", newline="\n") as f:
        f.write(",".join(raven_columns()) + "\n")
        f.writelines(line % tuple(r) for r in rows.tolist())
    os.replace(part, path)
    return path


def truth_dict(res: SimResult, name: str = "") -> dict[str, Any]:
    t0 = int(res.left.t_ns[0])
    spans = []
    if res.labels is not None:
        spans = [{"id": i, "name": res.labels.names.get(i, ""), "start_ns": a, "end_ns": b,
                  "start_s": round((a - t0) / 1e9, 4), "end_s": round((b - t0) / 1e9, 4)}
                 for a, b, i in res.labels.spans()]
    return {
        "name": name, "start_ns": t0, "end_ns": int(res.left.t_ns[-1]),
        "duration_s": round(res.duration_s, 4),
        "provenance": {k: v for k, v in res.provenance.items() if k != "scene"},
        "scene": json.loads(res.scene.to_json()),
        "subtasks": spans,
        "events": [e.to_dict() | {"t_s": round((e.start_ns - t0) / 1e9, 4)} for e in res.events],
        "faults": [{"start_ns": f.start_ns, "end_ns": f.end_ns, **f.meta} for f in res.faults],
        "video": {"frames": len(res.frame_t_ns), "fps": VIDEO_FPS, "width": res.width,
                  "height": res.height},
    }


def write_truth_json(res: SimResult, path: str | os.PathLike[str], *, name: str = "",
                     overwrite: bool = False) -> Path:
    """The sidecar ground truth: subtask spans, world events, faults, scene (times ns)."""
    path = Path(path)
    _check(path, overwrite)
    part = _atomic(path)
    part.write_text(json.dumps(truth_dict(res, name), indent=1, sort_keys=False) + "\n")
    os.replace(part, path)
    return path

"""JIGSAWS trials (kinematics, gesture transcriptions, meta file, videos) -> canonical logs.

A task folder holds ``kinematics/AllGestures/<Task>_<Trial>.txt`` (76 whitespace-separated
columns, 30 Hz, one row per video frame), ``transcriptions/<Task>_<Trial>.txt`` (``start end Gk``,
1-based inclusive frames), ``video/<Task>_<Trial>_capture1.avi`` / ``_capture2.avi`` and
``meta_file_<Task>.txt`` (skill level, GRS scores), and optionally ``errors/<Task>_<Trial>.csv``
(executional-error labels per gesture clip: ``start_frame,end_frame,gesture,error,error_types``,
1-based inclusive frames, ``error`` 1 = erroneous, ``error_types`` ``;``-separated).

Error labels become two channels: ``/labels/error`` (a label track, one state per clip: 0
"error-free", 1 "erroneous"; -1 "unlabelled" between clips, since frames outside the labelled
clips are *not* known to be error-free) and ``/labels/error_clips`` (a ``foxglove.Event`` per
clip with its frames, gesture code and name, error flag and types).

Columns (1-based): 1-19 master left, 20-38 master right, 39-57 slave left, 58-76 slave right.
Each 19-column block: position x, y, z (m), rotation matrix (9, read row-major), linear velocity
(3, m/s), angular velocity (3, rad/s), gripper angle (1, rad).

Clock: JIGSAWS has no absolute time. Frame k (1-based) is stamped ``t0 + (k - 1) / 30 s`` with
``t0_ns`` an option, by default :data:`JIGSAWS_T0_NS` = 2013-01-01T00:00:00Z.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ctxlog.log import UNLABELLED, Kinematics, Labels, LogWriter, Topic
from ctxlog.log.schemas import GESTURES  # the gesture table lives with the schemas

from .common import (
    ConversionReport,
    Repairs,
    listed,
    matrices_to_quaternions,
    row_ranges,
    write_provenance,
)
from .errors import BadInputError, EmptyDataError

JIGSAWS_T0_NS = 1_356_998_400 * 10**9  # 2013-01-01T00:00:00Z, the default time of frame 1
RATE_HZ = 30.0
N_COLS = 76
BLOCKS = {Topic.KIN_MASTER_LEFT: (0, "master_left"), Topic.KIN_MASTER_RIGHT: (19, "master_right"),
          Topic.KIN_LEFT: (38, "left"), Topic.KIN_RIGHT: (57, "right")}
GRS_ITEMS = ("respect_for_tissue", "suture_needle_handling", "time_and_motion", "flow_of_operation",
             "overall_performance", "quality_of_final_product")
ERROR_TYPES = ("multiple_attempts", "needle_drop", "out_of_view", "needle_position", "needle_curve")
ERROR_NAMES = {UNLABELLED: "unlabelled", 0: "error-free", 1: "erroneous"}
_TRIAL = re.compile(r"^(?P<task>.+)_(?P<subject>[A-Z])(?P<rep>\d{3})$")


def frame_times(n_frames: int, t0_ns: int = JIGSAWS_T0_NS) -> np.ndarray:
    """ns time of frames 1..n: t0 + (k - 1) / 30 s."""
    return int(t0_ns) + np.round(np.arange(n_frames) * (1e9 / RATE_HZ)).astype(np.int64)


def is_jigsaws_task(d: Path) -> bool:
    k = d / "kinematics" / "AllGestures"
    return d.is_dir() and k.is_dir() and any(k.glob("*.txt"))


def _looks_like_kinematics(p: Path) -> bool:
    try:
        with open(p, "rb") as f:
            line = f.readline(1 << 16)
        vals = line.split()
        if len(vals) != N_COLS:
            return False
        [float(v) for v in vals]
    except (OSError, ValueError):
        return False
    return True


def is_jigsaws(p: Path) -> bool:
    """A task folder, or one trial's kinematics file (76 numeric columns)."""
    p = Path(p)
    return is_jigsaws_task(p) if p.is_dir() else (p.suffix == ".txt" and _looks_like_kinematics(p))


def trials(task: Path) -> list[Path]:
    """The kinematics files of every trial in a task folder, sorted."""
    return sorted((Path(task) / "kinematics" / "AllGestures").glob("*.txt"))


def task_root(kin: Path) -> Path:
    return kin.parent.parent.parent if kin.parent.name == "AllGestures" else kin.parent


def load_kinematics(path: Path, repairs: Repairs) -> tuple[np.ndarray, np.ndarray]:
    """(float[n, 76], 1-based frame numbers) with malformed rows dropped (as repairs)."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise BadInputError(f"{path}: not a text file (expected 76 whitespace-separated numbers per line)") from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    rows = [ln.split() for ln in lines]
    lens = np.array([len(r) for r in rows])
    wrong = np.flatnonzero(lens != N_COLS)
    if len(wrong):
        repairs.add("dropped_malformed_rows", f"{path} line {row_ranges(wrong + 1)}",
                    f"dropped {len(wrong)} rows with {listed(sorted(set(lens[wrong].tolist())))} columns "
                    f"(expected {N_COLS}; truncated or merged rows)")
    good = np.flatnonzero(lens == N_COLS)
    try:
        data = np.array([rows[i] for i in good], dtype=np.float64).reshape(-1, N_COLS)
    except ValueError:
        for i in good:
            for c, v in enumerate(rows[i]):
                try:
                    float(v)
                except ValueError:
                    raise BadInputError(f"{path}: line {i + 1} column {c + 1}: {v!r} is not a number "
                                        f"(expected {N_COLS} numbers per line)") from None
        raise
    nan = np.flatnonzero(~np.isfinite(data).all(axis=1))
    if len(nan):
        repairs.add("dropped_nan_rows", f"{path} line {row_ranges(good[nan] + 1)}",
                    f"dropped {len(nan)} rows holding NaN or inf (expected finite numbers)")
        keep = np.isfinite(data).all(axis=1)
        data, good = data[keep], good[keep]
    return data, good + 1


def load_transcription(path: Path, n_frames: int, repairs: Repairs) -> list[tuple[int, int, int]]:
    """[(start, end, gesture id)] with 1-based inclusive frames, clipped to the recording."""
    out = []
    for ln, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        m = re.fullmatch(r"G(\d+)", parts[2]) if len(parts) == 3 else None
        if m is None or not (parts[0].isdigit() and parts[1].isdigit()):
            raise BadInputError(f"{path}: line {ln}: {line.strip()!r}: expected `start end Gk` "
                                f"(1-based frame numbers and a gesture G1..G15)")
        s, e, g = int(parts[0]), int(parts[1]), int(m.group(1))
        if e < s:
            raise BadInputError(f"{path}: line {ln}: end frame {e} before start frame {s}")
        if e > n_frames:
            repairs.add("clipped_gesture", f"{path} line {ln}",
                        f"gesture G{g} ends at frame {e}, after the last kinematics frame {n_frames}; "
                        f"clipped")
            e = n_frames
        if s <= n_frames:
            out.append((s, e, g))
    return out


def load_error_labels(path: Path, n_frames: int, repairs: Repairs
                      ) -> list[tuple[int, int, int, int, tuple[str, ...]]]:
    """[(start, end, gesture id, error 0/1, error types)] per clip, 1-based inclusive frames,
    clipped to the recording, sorted by start. Overlapping clips are an error (a frame has one label)."""
    import csv

    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise BadInputError(f"{path}: not a UTF-8 text file (expected a CSV "
                            f"start_frame,end_frame,gesture,error,error_types)") from None
    rows = list(csv.reader(text.splitlines()))
    want = ["start_frame", "end_frame", "gesture", "error", "error_types"]
    if not rows or [c.strip() for c in rows[0][:5]] != want:
        raise BadInputError(f"{path}: line 1: expected the header {','.join(want)}, got "
                            f"{','.join(rows[0]) if rows else 'an empty file'!r}")
    out = []
    for ln, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        row = row + [""] * (5 - len(row))
        s_, e_, g_, err_, types_ = (c.strip() for c in row[:5])
        m = re.fullmatch(r"G(\d+)", g_)
        if not (s_.isdigit() and e_.isdigit() and m and err_ in ("0", "1")):
            raise BadInputError(f"{path}: line {ln}: {','.join(row)!r}: expected start and end frames "
                                f"(1-based integers), a gesture G1..G15, error 0 or 1")
        s, e, g = int(s_), int(e_), int(m.group(1))
        types = tuple(t for t in (x.strip() for x in types_.split(";")) if t)
        unknown = [t for t in types if t not in ERROR_TYPES]
        if e < s:
            raise BadInputError(f"{path}: line {ln}: end frame {e} before start frame {s}")
        if unknown:
            raise BadInputError(f"{path}: line {ln}: unknown error type(s) {unknown} "
                                f"(expected {', '.join(ERROR_TYPES)})")
        if e > n_frames:
            repairs.add("clipped_error_clip", f"{path} line {ln}",
                        f"clip G{g} ends at frame {e}, after the last kinematics frame {n_frames}; clipped")
            e = n_frames
        if s <= n_frames:
            out.append((s, e, g, int(err_), types))
    out.sort()
    for (s0, e0, *_), (s1, _e1, *_r) in itertools.pairwise(out):
        if s1 <= e0:
            raise BadInputError(f"{path}: clips at frames {s0}-{e0} and from {s1} overlap "
                                f"(expected one label per frame)")
    return out


def error_labels(clips: list[tuple[int, int, int, int, tuple[str, ...]]], tf: np.ndarray,
                 end_ns: int) -> Labels:
    """The ``/labels/error`` track: one state per clip (not merged, so clip boundaries survive),
    ``UNLABELLED`` in the gaps between clips and after the last one."""
    t: list[int] = []
    ids: list[int] = []
    for s, e, _g, err, _ty in clips:
        start = int(tf[s - 1])
        if t and t[-1] == start:  # the previous clip's gap marker: this clip follows it directly
            t.pop()
            ids.pop()
        t += [start, int(tf[e]) if e < len(tf) else int(end_ns)]
        ids += [err, UNLABELLED]
    return Labels(np.array(t, np.int64), np.array(ids, np.int64), dict(ERROR_NAMES))


def read_meta(task: Path, trial: str) -> dict[str, Any]:
    """Skill level and GRS scores of ``trial`` from ``meta_file_<Task>.txt`` (empty if absent)."""
    for meta in sorted(task.glob("meta_file_*.txt")):
        for line in meta.read_text().splitlines():
            parts = [p for p in re.split(r"\s+", line.strip()) if p]
            if parts and parts[0] == trial and len(parts) >= 3:
                rec: dict[str, Any] = {"skill_level": parts[1], "grs": int(parts[2]),
                                       "meta_file": str(meta)}
                if len(parts) >= 3 + len(GRS_ITEMS):
                    rec["grs_items"] = dict(zip(GRS_ITEMS, map(int, parts[3:3 + len(GRS_ITEMS)]),
                                                strict=True))
                return rec
    return {}


def block_kinematics(data: np.ndarray, t: np.ndarray, c0: int) -> tuple[Kinematics, np.ndarray]:
    b = data[:, c0:c0 + 19]
    q, bad = matrices_to_quaternions(b[:, 3:12], "row")
    return Kinematics(t_ns=t, position=b[:, 0:3], orientation=q, grasper_angle=b[:, 18],
                      linear_velocity=b[:, 12:15], angular_velocity=b[:, 15:18]), bad


def convert_jigsaws(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
                    t0_ns: int | None = None, strict: bool = False, force: bool = False,
                    jpeg_quality: int = 90, with_video: bool = True, **_: Any) -> ConversionReport:
    """One trial (its kinematics .txt) -> ``dst`` .mcap, or a task folder -> ``dst``/<trial>.mcap.

    The trial's ``video/<trial>_capture1.avi`` / ``_capture2.avi`` are added unless
    ``with_video=False``.
    """
    src = Path(src)
    if src.is_dir():
        if not is_jigsaws_task(src):
            raise BadInputError(f"{src}: not a JIGSAWS task folder (expected kinematics/AllGestures/*.txt)")
        out = Path(dst)
        out.mkdir(parents=True, exist_ok=True)
        rep = ConversionReport("jigsaws", [str(src)], str(out))
        for k in trials(src):
            rep.parts.append(convert_jigsaws(k, out / f"{k.stem}.mcap", t0_ns=t0_ns, strict=strict,
                                             force=force, jpeg_quality=jpeg_quality,
                                             with_video=with_video))
        return rep
    if not src.is_file():
        raise BadInputError(f"{src}: no such file")
    trial = src.stem
    task = task_root(src)
    t0 = JIGSAWS_T0_NS if t0_ns is None else int(t0_ns)
    repairs = Repairs(strict=strict)
    data, frames = load_kinematics(src, repairs)
    if len(data) == 0:
        raise EmptyDataError(f"{src}: no kinematics rows (expected {N_COLS} numbers per line)")
    n_frames = int(frames[-1])
    t = t0 + np.round((frames - 1) * (1e9 / RATE_HZ)).astype(np.int64)
    report = ConversionReport("jigsaws", [str(src)], str(dst), start_ns=int(t[0]), end_ns=int(t[-1]))
    sources: list[Path] = [src]
    m = _TRIAL.match(trial)
    with LogWriter(dst, overwrite=force) as w:
        for topic, (c0, arm) in BLOCKS.items():
            kin, bad = block_kinematics(data, t, c0)
            if bad.any():
                repairs.add("non_orthonormal_rotation", f"{src} columns {c0 + 4}-{c0 + 12} ({arm})",
                            f"{int(bad.sum())} rotation matrices are not orthonormal at lines "
                            f"{row_ranges(frames[bad])}; projected onto the nearest rotation")
            w.write_kinematics(topic, kin, {"arm": arm, "robot": "davinci", "source_rate_hz": "30",
                                            "source_units": "m, m/s, rad/s, rad", "source": src.name})
            report.rows[topic] = len(kin)
            report.rate_hz[topic] = RATE_HZ
        tr = task / "transcriptions" / f"{trial}.txt"
        if tr.is_file():
            spans = load_transcription(tr, n_frames, repairs)
            ids = np.full(n_frames, -1, np.int64)
            for s, e, g in spans:
                ids[s - 1:e] = g
            tf = frame_times(n_frames, t0)
            labels = Labels.from_samples(tf, ids, {g: f"G{g}" for g in GESTURES},
                                         end_ns=int(tf[-1]) + round(1e9 / RATE_HZ))
            w.write_labels(Topic.LABEL_GESTURE, labels, kind="gesture", metadata={
                "descriptions": json.dumps({f"G{g}": d for g, d in GESTURES.items()}),
                "source": tr.name, "frames": "1-based inclusive"})
            report.rows[Topic.LABEL_GESTURE] = len(labels.ids)
            sources.append(tr)
        else:
            report.notes.append(f"no transcription {tr}: no /labels/gesture")
        ef = task / "errors" / f"{trial}.csv"
        if ef.is_file():
            clips = load_error_labels(ef, n_frames, repairs)
            tf = frame_times(n_frames, t0)
            end = int(tf[-1]) + round(1e9 / RATE_HZ)
            src_meta = {"source": ef.name, "frames": "1-based inclusive"}
            w.write_labels(Topic.LABEL_ERROR, error_labels(clips, tf, end), kind="error", metadata={
                **src_meta, "meaning": "per labelled gesture clip: 1 erroneous, 0 error-free; "
                                      "-1 unlabelled (outside the clips: not known to be error-free)"})
            w.write_events(Topic.LABEL_ERROR_CLIPS, [
                (int(tf[s - 1]), int(tf[e - 1]), {
                    "start_frame": s, "end_frame": e, "gesture": f"G{g}", "gesture_name": GESTURES.get(g, ""),
                    "error": err, "error_types": ";".join(ty)})
                for s, e, g, err, ty in clips], metadata=src_meta)
            report.rows[Topic.LABEL_ERROR] = len(clips)
            n_err = sum(c[3] for c in clips)
            report.notes.append(f"error labels: {len(clips)} clips, {n_err} erroneous ({ef.name})")
            sources.append(ef)
        if with_video:
            from .video import add_video

            for cap in ("capture1", "capture2"):
                v = task / "video" / f"{trial}_{cap}.avi"
                if v.is_file():
                    n, _vt = add_video(w, v, camera=cap, start_ns=t0, fps=RATE_HZ,
                                       jpeg_quality=jpeg_quality, repairs=repairs)
                    report.rows[Topic.camera(cap)] = n
                    report.rate_hz[Topic.camera(cap)] = RATE_HZ
                    sources.append(v)
        meta = read_meta(task, trial)
        if meta.get("meta_file"):
            sources.append(Path(meta.pop("meta_file")))
        write_provenance(w, "jigsaws", sources, converter="jigsaws",
                         original_units={"position": "m", "rotation": "3x3 matrix (row-major)",
                                         "velocity": "m/s", "angular_velocity": "rad/s",
                                         "gripper": "rad"},
                         original_rates_hz={"kinematics": RATE_HZ, "video": RATE_HZ},
                         task=m.group("task") if m else task.name, subject=m.group("subject") if m else None,
                         trial=trial, repetition=m.group("rep") if m else None, robot="davinci",
                         t0_ns=str(t0), clock="frame k at t0 + (k-1)/30 s", **meta)
        repairs.write(w)
    report.repairs = repairs.items
    if meta:
        report.notes.append(f"skill {meta.get('skill_level')}, GRS {meta.get('grs')}")
    return report

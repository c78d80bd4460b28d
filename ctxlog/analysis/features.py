"""Kinematic tracks of a log and the per-frame features the segmenters use.

A :class:`Track` is one log's kinematics (both arms aligned on the left arm's sample times),
its ground-truth labels if any, and where it came from. Features are computed at a decimated
frame rate (``frame_rate_hz``, default 30 Hz) and are **causal**: every feature of frame ``i``
uses samples up to frame ``i`` only (backward differences, trailing windows), so the same
emission model serves the offline (Viterbi) and the causal (forward-filter) decoders.

Units: positions m, angles rad, velocities per second, times ns (int64) or s where stated.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..log import UNLABELLED, Kinematics, LogReader, Meta, Topic

ARMS = ("left", "right")
LABEL_TOPICS = (Topic.LABEL_SUBTASK, Topic.LABEL_GESTURE)


@dataclass
class Track:
    """One log's kinematics, aligned on the left arm's sample times.

    Attributes:
        path: the log file.
        t_ns: int64[n] sample times (ns since the Unix epoch).
        arms: arm name -> Kinematics with exactly ``n`` rows (nearest sample of that arm).
        labels: int64[n] ground-truth label id per sample (``UNLABELLED`` = -1), or None.
        label_kind: "subtask" / "gesture" / None.
        label_names: id -> name.
        rate_hz: median native sample rate.
        cameras: camera topics of the log.
        meta: the log's ``ctxlog.provenance`` metadata (subject, trial, task, ...).
        errors: int64[n] executional-error label per sample from ``/labels/error`` (1 erroneous,
            0 error-free, ``UNLABELLED`` outside the labelled clips), or None.
    """

    path: str
    t_ns: np.ndarray
    arms: dict[str, Kinematics]
    labels: np.ndarray | None = None
    label_kind: str | None = None
    label_names: dict[int, str] = field(default_factory=dict)
    rate_hz: float = 0.0
    cameras: list[str] = field(default_factory=list)
    meta: dict[str, str] = field(default_factory=dict)
    errors: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def subject(self) -> str:
        """Subject id from the provenance, else the file-name prefix before '_T' (S1_T2 -> S1)."""
        s = self.meta.get("subject")
        if s:
            return str(s)
        stem = Path(self.path).stem
        return stem.split("_T")[0] if "_T" in stem else stem[:1]

    def frame_index(self, frame_rate_hz: float) -> np.ndarray:
        """Native sample indices of the decimated frames (every ``step``-th sample)."""
        return np.arange(0, len(self), frame_step(self.rate_hz, frame_rate_hz))


def labels_of(tracks: Sequence[Track]) -> list[np.ndarray]:
    """Each track's ground-truth label ids (int64[n] per sample), for fitting or scoring.

    Raises:
        InputError: a track's log carries no label channel (``/labels/subtask`` or
            ``/labels/gesture``); the message names the log.
    """
    out = []
    for t in tracks:
        if t.labels is None:
            raise InputError(f"{t.path}: no label channel ({' or '.join(LABEL_TOPICS)}); "
                             "this step needs labelled logs")
        out.append(t.labels)
    return out


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _align(kin: Kinematics, t_ns: np.ndarray) -> Kinematics:
    if len(kin) == len(t_ns) and np.array_equal(kin.t_ns, t_ns):
        return kin
    i = np.clip(np.searchsorted(kin.t_ns, t_ns), 1, max(1, len(kin) - 1))
    prev = np.clip(i - 1, 0, len(kin) - 1)
    i = np.clip(i, 0, len(kin) - 1)
    nearest = np.where(np.abs(kin.t_ns[i] - t_ns) < np.abs(kin.t_ns[prev] - t_ns), i, prev)
    out = kin.select(nearest)
    out.t_ns = t_ns.copy()
    return out


def load_track(path: str | Path, label_topic: str | None = None) -> Track:
    """Read a canonical log's kinematics (and ground-truth labels if present)."""
    path = Path(path)
    with LogReader(path) as r:
        arms_present = [a for a in ARMS if r.has(Topic.kinematics(a))]
        if not arms_present:
            raise InputError(f"{path}: no /kinematics/left or /kinematics/right channel; "
                             "analysis needs patient-side arm kinematics")
        raw = {a: r.kinematics(Topic.kinematics(a)) for a in arms_present}
        ref = raw[arms_present[0]]
        if len(ref) < 10:
            raise InputError(f"{path}: {Topic.kinematics(arms_present[0])} has only {len(ref)} samples")
        t_ns = ref.t_ns
        arms = {a: _align(k, t_ns) for a, k in raw.items()}
        labels = None
        kind = None
        names: dict[int, str] = {}
        topics = [label_topic] if label_topic else list(LABEL_TOPICS)
        for lt in topics:
            if lt and r.has(lt):
                lb = r.labels(lt)
                labels = lb.at(t_ns)
                names = dict(lb.names)
                kind = lt.rsplit("/", 1)[-1]
                break
        meta = r.metadata().get(Meta.PROVENANCE, {})
        cams = r.camera_topics()
        errors = r.labels(Topic.LABEL_ERROR).at(t_ns) if r.has(Topic.LABEL_ERROR) else None
    dt = np.diff(t_ns)
    rate = 1e9 / float(np.median(dt)) if len(dt) else 0.0
    return Track(str(path), t_ns, arms, labels, kind, names, rate, cams, dict(meta), errors)


# --------------------------------------------------------------------------------------------
# Feature helpers (vectorized)


def _trailing_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Mean of x[max(0, i-w+1) .. i] along axis 0 (causal moving average)."""
    return _Trailing(w)(x)


class _Trailing:
    """:func:`_trailing_mean` over rows pushed in blocks: the cumulative sums are carried from
    block to block (the last ``w + 1`` of them), so any split gives the one-push result bit for bit."""

    def __init__(self, w: int) -> None:
        self.w = w
        self.n = 0  # rows pushed so far
        self.c: np.ndarray | None = None  # cumulative sums at rows [n - len(c) + 1, n] (c[0] = 0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.w <= 1:
            return x
        head = np.zeros((1, *x.shape[1:])) if self.c is None else self.c
        c = np.cumsum(np.concatenate([head[-1:], x]), axis=0)  # c[n] .. c[n + b], added in order
        c = np.concatenate([head[:-1], c])  # cumulative sums at rows [n - len(head) + 1, n + b]
        base = self.n - len(head) + 1
        i = np.arange(self.n + 1, self.n + len(x) + 1)
        lo = np.maximum(0, i - self.w)
        cnt = (i - lo).reshape((-1,) + (1,) * (x.ndim - 1))
        out = (c[i - base] - c[lo - base]) / cnt
        self.n += len(x)
        self.c = c[-(self.w + 1):]
        return out


def _backdiff(x: np.ndarray, k: int, dt: float, start: int = 0) -> np.ndarray:
    """(x[i] - x[i-k]) / (k dt), with x[<0] = x[0] (causal). ``x`` holds rows ``start ..``
    of the series (rows before ``start + k`` then lack their past unless ``start`` is 0)."""
    idx = np.maximum(np.maximum(np.arange(start, start + len(x)) - k, 0) - start, 0)
    return (x - x[idx]) / (k * dt)


def arm_signals(kin: Kinematics, idx: np.ndarray) -> dict[str, np.ndarray]:
    """The raw signals of one arm at frames ``idx``: position, grasper, joints, orientation."""
    out: dict[str, np.ndarray] = {}
    if kin.position is not None:
        out["position"] = kin.position[idx]
    if kin.grasper_angle is not None:
        out["grasper"] = kin.grasper_angle[idx][:, None]
    if kin.joint_positions is not None:
        out["joints"] = kin.joint_positions[idx]
    if kin.orientation is not None:
        q = kin.orientation[idx]
        out["orientation"] = q * np.where(q[:, 3:4] < 0, -1.0, 1.0)  # one hemisphere
    return out


def frame_step(rate_hz: float, frame_rate_hz: float) -> int:
    """Native samples per decoded frame (frames are every ``step``-th sample from the first)."""
    return max(1, round(rate_hz / frame_rate_hz)) if rate_hz > 0 else 1


class FrameFeatures:
    """The causal features of :func:`frame_features`, computed frame block by frame block.

    Every feature of a frame depends on earlier frames only, so a live monitor pushes each
    frame (or block of frames) as it arrives and gets the rows :func:`frame_features` computes
    for the whole log, bit for bit: the state carried between pushes is the last few raw
    rows (backward differences), the cumulative sums of the trailing means, the grasper's last
    second and each arm's path length.

    Args:
        rate_hz: native sample rate (the frames are every :func:`frame_step`-th sample).
        frame_rate_hz: decoding rate (frames per second).
        exclude: signal groups or single joints left out (see :func:`frame_features`).
        relative: also give each arm's position relative to its first frame and the vector from
            the right tool tip to the left one (see :func:`frame_features`).
    """

    LAG = 5  # frames of raw history the backward differences need
    MEMORY_S = 2.0  # the longest trailing window over a signal (speed over 2 s), on top of LAG

    def memory_frames(self) -> int:
        """How many frames a sample stays in some feature (the longest trailing window plus
        the backward differences): after that many clean frames a disturbance has left them."""
        return max(1, round(self.MEMORY_S / self.dt)) + self.LAG

    def __init__(self, rate_hz: float, frame_rate_hz: float = 30.0, exclude: tuple[str, ...] = (),
                 relative: bool = False) -> None:
        self.step = frame_step(rate_hz, frame_rate_hz)
        self.dt = self.step / rate_hz if rate_hz > 0 else 1 / frame_rate_hz  # s between frames
        self.exclude = tuple(exclude)
        self.relative = bool(relative)
        self.n = 0  # frames pushed so far
        self.t0: int | None = None
        self._trails: dict[tuple[str, ...], _Trailing] = {}  # trailing means by feature key
        self._rows: dict[tuple[str, ...], np.ndarray] = {}  # raw history rows / the grasper's last second
        self._paths: dict[str, tuple[np.ndarray, float]] = {}  # arm -> (last position [1, 3] m, path m)

    def _trail(self, key: tuple[str, ...], x: np.ndarray, w: int) -> np.ndarray:
        tr = self._trails.get(key)
        if tr is None:
            tr = self._trails[key] = _Trailing(w)
        return tr(x)

    def push(self, t_ns: np.ndarray, arms: dict[str, Kinematics], idx: np.ndarray | None = None) -> np.ndarray:
        """Features float64[b, d] of the next ``b`` frames: their times ``t_ns`` (int64[b]) and
        each arm's rows ``idx`` (default: all rows) of ``arms`` (SI units)."""
        t_ns = np.asarray(t_ns, np.int64)
        b = len(t_ns)
        if b == 0:
            raise ValueError("FrameFeatures.push needs at least one frame")
        if self.t0 is None and b:
            self.t0 = int(t_ns[0])
        dt = self.dt
        fr = 1.0 / dt
        n0 = self.n
        st = self._rows
        cols: list[np.ndarray] = []
        pos = {}
        for arm in ARMS:
            kin = arms.get(arm)
            if kin is None:
                continue
            sig = {k: v for k, v in arm_signals(kin, np.arange(len(kin)) if idx is None else idx).items()
                   if k not in self.exclude}
            drop_j = [int(e.split(":")[1]) for e in self.exclude if e.startswith("joint:")]
            if "joints" in sig and drop_j:
                keep = [j for j in range(sig["joints"].shape[1]) if j not in drop_j]
                sig["joints"] = sig["joints"][:, keep]
            for name, v in sig.items():
                cols.append(v)
                if name in ("position", "grasper", "joints"):
                    hist = st.get((arm, name, "raw"))
                    ext = v if hist is None else np.concatenate([hist, v])
                    s0 = n0 - (len(ext) - b)
                    v1 = _backdiff(ext, 1, dt, s0)[len(ext) - b:]
                    v5 = _backdiff(ext, 5, dt, s0)[len(ext) - b:]
                    st[(arm, name, "raw")] = ext[-self.LAG:]
                    cols += [self._trail((arm, name, "v1"), v1, 3), v5]
                    sp = np.linalg.norm(v5, axis=1, keepdims=True)
                    cols += [self._trail((arm, name, "sp05"), sp, max(1, round(0.5 * fr))),
                             self._trail((arm, name, "sp2"), sp, max(1, round(self.MEMORY_S * fr)))]
            if "grasper" in sig:
                g = sig["grasper"][:, 0]
                w = max(1, round(fr))
                from numpy.lib.stride_tricks import sliding_window_view

                pad = st.get((arm, "grasper", "window"))
                gp = np.concatenate([np.full(w - 1, g[0]) if pad is None else pad, g])
                st[(arm, "grasper", "window")] = gp[len(gp) - (w - 1):]
                win = sliding_window_view(gp, w)
                cols += [win.min(axis=1)[:, None], win.max(axis=1)[:, None]]
            if "position" in sig:
                p = sig["position"]
                pos[arm] = p
            if "position" in sig and "path" not in self.exclude:
                last = self._paths.get(arm)
                if last is None:
                    step = np.r_[0.0, np.linalg.norm(np.diff(p, axis=0), axis=1)]
                    done = 0.0
                else:
                    lp, done = last
                    step = np.linalg.norm(np.diff(np.concatenate([lp, p]), axis=0), axis=1)
                path = np.cumsum(np.r_[done, step])[1:]
                self._paths[arm] = (p[-1:], float(path[-1]))
                cols.append(path[:, None])
        if len(pos) == 2:
            cols.append(np.linalg.norm(pos["left"] - pos["right"], axis=1, keepdims=True))
        cols.append(((t_ns - self.t0) / 1e9)[:, None])
        if self.relative:
            for arm, p in pos.items():
                p0 = st.setdefault((arm, "origin"), p[:1].copy())
                cols.append(p - p0)  # type: ignore[operator]
            if len(pos) == 2:
                cols.append(pos["left"] - pos["right"])
        self.n += b
        X = np.concatenate([np.asarray(c, np.float64).reshape(b, -1) for c in cols], axis=1)
        return np.nan_to_num(X, copy=False)


def frame_features(track: Track, frame_rate_hz: float = 30.0, exclude: tuple[str, ...] = (),
                   relative: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Causal per-frame features of a track.

    Returns (idx, X): native sample index of each frame (int64[m]) and float64[m, d] features:
    per arm the raw signals (position m, grasper rad, joints rad, orientation quaternion), their
    velocities over 1 and 5 frames (per s), trailing means of the speeds over 0.5 s and 2 s, the
    trailing min/max of the grasper over 1 s; and across arms the tool-tip separation (m), the
    elapsed time (s) and the cumulative path length of each arm (m). ``exclude`` drops signal
    groups ("grasper", "joints", "orientation", "position", "path": the cumulative path length, which
    keeps a position fault's extra distance for the rest of the log) or single joints ("joint:6").
    ``relative`` appends, after the elapsed time, each arm's position minus its position at the
    log's first frame (m) and the vector from the right tool tip to the left one (m, both arms
    present): where a surgeon works, a few centimetres from where another does, then matters less
    than how the tools move from where they started and relative to each other.
    :class:`FrameFeatures` computes the same rows frame by frame (the live monitor).
    """
    idx = track.frame_index(frame_rate_hz)
    X = FrameFeatures(track.rate_hz, frame_rate_hz, exclude, relative).push(track.t_ns[idx], track.arms, idx)
    return idx, X


def frame_labels(track: Track, idx: np.ndarray) -> np.ndarray | None:
    return None if track.labels is None else track.labels[idx]


def expand_to_samples(idx: np.ndarray, frame_ids: np.ndarray, n: int, causal: bool) -> np.ndarray:
    """Per-frame label ids -> per native sample (hold the previous frame's id when causal,
    the nearest frame's id otherwise)."""
    s = np.arange(n)
    j = np.searchsorted(idx, s, side="right") - 1
    j = np.clip(j, 0, len(idx) - 1)
    if not causal:
        nxt = np.clip(j + 1, 0, len(idx) - 1)
        j = np.where(np.abs(idx[nxt] - s) < np.abs(s - idx[j]), nxt, j)
    return frame_ids[j]


def runs(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encoding: (start index, end index exclusive, value) of each run."""
    ids = np.asarray(ids)
    if len(ids) == 0:
        z = np.zeros(0, np.int64)
        return z, z, z
    ch = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    starts = np.r_[0, ch]
    ends = np.r_[ch, len(ids)]
    return starts, ends, ids[starts]


def grasper_joints(tracks: list[Track], threshold: float = 0.95) -> list[int]:
    """Joint indices that move with the grasper angle (|correlation| > ``threshold`` on every
    track), e.g. the two jaw joints of a Raven II arm."""
    out: set[int] | None = None
    for t in tracks:
        for kin in t.arms.values():
            if kin.joint_positions is None or kin.grasper_angle is None or np.std(kin.grasper_angle) < 1e-9:
                continue
            J = kin.joint_positions
            g = kin.grasper_angle - kin.grasper_angle.mean()
            Jc = J - J.mean(axis=0)
            den = np.sqrt((Jc**2).sum(axis=0) * (g**2).sum())
            with np.errstate(invalid="ignore", divide="ignore"):
                r = np.abs((Jc * g[:, None]).sum(axis=0) / den)
            hit = {int(j) for j in np.flatnonzero(np.nan_to_num(r) > threshold)}
            out = hit if out is None else out & hit
    return sorted(out or [])


def with_jaw_joints(exclude: Sequence[str] | None, tracks: Sequence[Track]) -> list[str]:
    """``exclude`` (signal groups left out of the features) and, when it leaves the grasper
    out, the jaw joints that mirror it on ``tracks`` (:func:`grasper_joints`), which would
    otherwise carry the grasper into the features under another name."""
    excl = list(exclude or ())
    if "grasper" in excl:
        excl += [f"joint:{j}" for j in grasper_joints(list(tracks))]
    return excl


def json_dumps(doc: object) -> str:
    return json.dumps(doc, indent=1, allow_nan=False, sort_keys=False)


__all__ = ["ARMS", "UNLABELLED", "FrameFeatures", "Track", "arm_signals", "expand_to_samples", "frame_features",
           "frame_labels", "frame_step", "load_track", "runs", "sha256_file", "with_jaw_joints"]

"""Fault models: pure functions on :class:`ctxlog.log.Kinematics` (SI units, int64 ns times).

Faults are *additive perturbations inside a time window* ``[start_ns, end_ns)``, as in the study
(Yasar & Alemzadeh, DSN 2020): every sample outside the window keeps its value exactly, and the
input arrays are never modified (each function returns a copy).

* :func:`sudden_jump` -- a Cartesian offset ``magnitude * direction`` (m) on ``position`` and
  ``position_desired`` for the window's samples (the robot "jumps" and comes back at the end).
  ``mode="ramp"`` gives the jump a rise time ``ramp_s`` (smoothstep in at the window start and
  out at its end, both inside the window): a real arm follows a step in its commanded position
  within its control bandwidth (tens of ms), it does not teleport.
* :func:`grasper_force` -- the grasper angle forced to ``target`` rad (0.1 .. 1.4) as a step, or
  as a linear ramp from its value at the window start reaching the target after ``ramp_s``.
* :func:`wrong_scale` -- position increments inside the window multiplied by ``factor`` (a wrong
  motion-scaling factor); the displacement accumulated by the end of the window persists, since
  the arm is where the scaled motion took it.

Windows come from :func:`resolve_window`: by subtask (ground-truth ``/labels/subtask`` of the
fault-free log), by time from the log start, or by fraction of the trajectory.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..log import Kinematics, Labels

FAULT_KINDS = ("jump", "grasper", "scale")
GRASPER_RANGE = (0.1, 1.4)  # rad: the study's forced grasper targets


class FaultSpecError(ValueError):
    """A fault specification is inconsistent (bad kind, magnitude, window, ...)."""


@dataclass(frozen=True)
class Window:
    """Where a fault applies. Exactly one of ``subtask``, ``start_s`` or ``start_frac`` is set.

    Attributes:
        subtask: ground-truth subtask id (int) or name (str); the fault starts ``offset_frac`` of
            the way into its ``occurrence``-th span (0-based).
        start_s: start in seconds after the first kinematic sample.
        start_frac, end_frac: start (and end) as fractions of the trajectory duration.
        duration_s: window length in s; None = until the end of the subtask span / ``end_frac`` /
            the log.
    """

    subtask: int | str | None = None
    occurrence: int = 0
    offset_frac: float = 0.0
    start_s: float | None = None
    start_frac: float | None = None
    end_frac: float | None = None
    duration_s: float | None = None

    def describe(self) -> str:
        if self.subtask is not None:
            how = f"subtask {self.subtask!r}#{self.occurrence}+{self.offset_frac:.2f}"
        elif self.start_s is not None:
            how = f"t={self.start_s:.3f}s"
        else:
            how = f"frac={self.start_frac}..{self.end_frac}"
        return how + (f" for {self.duration_s:.3f}s" if self.duration_s is not None else "")


@dataclass(frozen=True)
class FaultSpec:
    """One fault: kind, arm, size and window.

    ``magnitude`` means: jump -> metres; grasper -> target angle in rad; scale -> the factor.
    ``direction`` is the jump's unit vector (normalized here); None draws one from ``seed``.
    ``mode`` is "step" or "ramp" (grasper: linear ramp to the target; jump: smoothstep rise and
    fall); ``ramp_s`` the ramp length in s.
    """

    kind: str
    magnitude: float
    window: Window
    arm: str = "left"
    direction: tuple[float, float, float] | None = None
    mode: str = "step"
    ramp_s: float = 0.5
    seed: int = 0

    def validate(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise FaultSpecError(f"fault kind {self.kind!r}: expected one of {', '.join(FAULT_KINDS)}")
        if self.kind == "jump" and not self.magnitude > 0:
            raise FaultSpecError(f"jump magnitude must be > 0 m, got {self.magnitude}")
        if self.kind == "grasper" and not GRASPER_RANGE[0] <= self.magnitude <= GRASPER_RANGE[1]:
            raise FaultSpecError(f"grasper target {self.magnitude} rad outside {GRASPER_RANGE} rad")
        if self.kind in ("grasper", "jump") and self.mode not in ("step", "ramp"):
            raise FaultSpecError(f"{self.kind} mode {self.mode!r}: expected step or ramp")
        if self.mode == "ramp" and not self.ramp_s > 0:
            raise FaultSpecError(f"ramp_s must be > 0 s, got {self.ramp_s}")
        if self.kind == "scale" and not self.magnitude > 0:
            raise FaultSpecError(f"scale factor must be > 0, got {self.magnitude}")
        w = self.window
        if sum(x is not None for x in (w.subtask, w.start_s, w.start_frac)) != 1:
            raise FaultSpecError("window: give exactly one of subtask, start_s or start_frac")
        if w.duration_s is not None and not w.duration_s > 0:
            raise FaultSpecError(f"window duration must be > 0 s, got {w.duration_s}")
        if not 0.0 <= w.offset_frac < 1.0:
            raise FaultSpecError(f"offset_frac must be in [0, 1), got {w.offset_frac}")

    def unit_direction(self) -> np.ndarray:
        """The jump direction as a unit 3-vector (drawn from ``seed`` when not given)."""
        if self.direction is None:
            v = np.random.default_rng(self.seed).normal(size=3)
        else:
            v = np.asarray(self.direction, float).reshape(3)
        n = float(np.linalg.norm(v))
        if n == 0:
            raise FaultSpecError("jump direction is the zero vector")
        return v / n

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["window"] = asdict(self.window)
        if self.kind == "jump":
            d["direction"] = self.unit_direction().tolist()
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> FaultSpec:
        d = dict(d)
        w = Window(**d.pop("window"))
        if d.get("direction") is not None:
            d["direction"] = tuple(float(x) for x in d["direction"])
        return FaultSpec(window=w, **d)

    def digest(self) -> str:
        """Short stable hash of the spec (for run ids and file names)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:12]


@dataclass
class ResolvedWindow:
    """A window in log time: [start_ns, end_ns), and the subtask it was placed in (if any)."""

    start_ns: int
    end_ns: int
    subtask_id: int | None = None
    subtask_name: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def mask(self, t_ns: np.ndarray) -> np.ndarray:
        return (t_ns >= self.start_ns) & (t_ns < self.end_ns)


def resolve_window(window: Window, kin: Kinematics, labels: Labels | None = None) -> ResolvedWindow:
    """Turn a :class:`Window` into log times, using the fault-free log's subtask labels."""
    if len(kin) == 0:
        raise FaultSpecError("the kinematics channel is empty")
    t0, t1 = int(kin.t_ns[0]), int(kin.t_ns[-1]) + 1
    dur = None if window.duration_s is None else round(window.duration_s * 1e9)
    sid, sname = None, ""
    if window.subtask is not None:
        if labels is None or len(labels.ids) == 0:
            raise FaultSpecError("a subtask window needs /labels/subtask in the fault-free log")
        if isinstance(window.subtask, str) and not window.subtask.lstrip("-").isdigit():
            by_name = {v.lower(): k for k, v in labels.names.items()}
            if window.subtask.lower() not in by_name:
                raise FaultSpecError(f"subtask {window.subtask!r} not in the log's subtasks "
                                     f"{sorted(labels.names.values())}")
            sid = by_name[window.subtask.lower()]
        else:
            sid = int(window.subtask)
        spans = [(s, e) for s, e, i in labels.spans() if i == sid]
        if len(spans) <= window.occurrence:
            raise FaultSpecError(f"subtask {window.subtask!r} occurs {len(spans)} time(s) in the log, "
                                 f"occurrence {window.occurrence} requested")
        s, e = spans[window.occurrence]
        sname = labels.names.get(sid, "")
        start = s + round(window.offset_frac * (e - s))
        end = e if dur is None else start + dur
    elif window.start_s is not None:
        start = t0 + round(window.start_s * 1e9)
        end = t1 if dur is None else start + dur
    else:
        span = t1 - t0
        start = t0 + round(float(window.start_frac) * span)  # type: ignore[arg-type]
        if window.end_frac is not None:
            end = t0 + round(window.end_frac * span)
        else:
            end = t1 if dur is None else start + dur
    start, end = max(start, t0), min(end, t1)
    if end <= start:
        raise FaultSpecError(f"window {window.describe()} is empty inside the log "
                             f"({(t1 - t0) / 1e9:.3f} s long)")
    return ResolvedWindow(int(start), int(end), sid, sname)


# ------------------------------------------------------------------------------------------
# The fault models (pure)


def sudden_jump(kin: Kinematics, win: ResolvedWindow, magnitude_m: float,
                direction: np.ndarray, rise_s: float = 0.0) -> Kinematics:
    """Add ``magnitude_m * direction`` (m) to position and position_desired inside the window;
    with ``rise_s > 0`` the offset rises and falls with a smoothstep of that length (inside the
    window, so samples outside it are untouched)."""
    out = kin.copy()
    m = win.mask(out.t_ns)
    off = float(magnitude_m) * np.asarray(direction, float).reshape(3)
    w = np.ones(int(m.sum()))
    if rise_s > 0:
        t = out.t_ns[m]
        r = rise_s * 1e9
        up = np.clip((t - win.start_ns) / r, 0.0, 1.0)
        down = np.clip((win.end_ns - 1 - t) / r, 0.0, 1.0)
        w = np.minimum(up, down)
        w = w * w * (3.0 - 2.0 * w)
    out.position[m] += w[:, None] * off  # type: ignore[index]
    if out.position_desired is not None:
        out.position_desired[m] += w[:, None] * off
    return out


def grasper_force(kin: Kinematics, win: ResolvedWindow, target_rad: float, mode: str = "step",
                  ramp_s: float = 0.5) -> Kinematics:
    """Force the grasper angle to ``target_rad`` inside the window (step, or ramp over ramp_s)."""
    if kin.grasper_angle is None:
        raise FaultSpecError("the kinematics channel has no grasper_angle")
    out = kin.copy()
    m = win.mask(out.t_ns)
    if not m.any():
        return out
    if mode == "step":
        out.grasper_angle[m] = target_rad  # type: ignore[index]
    else:
        g0 = float(kin.grasper_angle[np.flatnonzero(m)[0]])
        frac = np.clip((out.t_ns[m] - win.start_ns) / max(ramp_s * 1e9, 1.0), 0.0, 1.0)
        out.grasper_angle[m] = g0 + (target_rad - g0) * frac  # type: ignore[index]
    return out


def _scaled(p: np.ndarray, m: np.ndarray, factor: float) -> np.ndarray:
    """Positions whose increments inside mask ``m`` are multiplied by ``factor``."""
    inc = np.diff(p, axis=0, prepend=p[:1])
    extra = np.where(m[:, None], (factor - 1.0) * inc, 0.0)
    return p + np.cumsum(extra, axis=0)


def wrong_scale(kin: Kinematics, win: ResolvedWindow, factor: float) -> Kinematics:
    """Multiply position (and position_desired) increments inside the window by ``factor``."""
    out = kin.copy()
    m = win.mask(out.t_ns)
    out.position = _scaled(kin.position, m, factor)  # type: ignore[arg-type]
    if kin.position_desired is not None:
        out.position_desired = _scaled(kin.position_desired, m, factor)
    return out


def apply_fault(kin: Kinematics, spec: FaultSpec, labels: Labels | None = None
                ) -> tuple[Kinematics, ResolvedWindow]:
    """The faulty copy of ``kin`` and the resolved window."""
    spec.validate()
    win = resolve_window(spec.window, kin, labels)
    if spec.kind == "jump":
        rise = spec.ramp_s if spec.mode == "ramp" else 0.0
        return sudden_jump(kin, win, spec.magnitude, spec.unit_direction(), rise), win
    if spec.kind == "grasper":
        return grasper_force(kin, win, spec.magnitude, spec.mode, spec.ramp_s), win
    return wrong_scale(kin, win, spec.magnitude), win

"""Block physics and ground-truth events, driven by the left tool's trajectory.

Rules (thresholds in :mod:`ctxlog.sim.task`):

- **pick**: the jaws close through ``GRASP_ANGLE`` while the tool tip is within ``GRASP_RADIUS``
  of the resting block; from then on the block moves rigidly with the tip.
- **release**: a carried block slips out as soon as the grasper opens beyond ``RELEASE_ANGLE``
  (so always when a fault forces it above the study's 0.8 rad). It falls ballistically with the
  tool's velocity and lands on the receptacle floor, the obstacle top or the table, whichever it
  reaches first at its x, y. Over the receptacle this is ``block_released`` followed by
  ``block_in_receptacle``; anywhere else ``block_dropped_unintended``.
- **drop failed**: the block is still held at the end of the drop phase (subtask 5 when labels are
  given, else the tool's last hover over the receptacle): ``drop_failed``.
- **collision**: the tool tip goes below the table surface (``collision_table``) or into the
  obstacle box (``collision_obstacle``); contacts less than 50 ms apart form one event.

Times are int64 ns; an event's end is inclusive (``foxglove.Event``). Positions in the event
metadata (``where``, ``release_at``, ``landed_at``: ``x,y,z``) and ``depth_m`` are in m, 5 decimals
(0.01 mm). Vectorized per phase: the only Python loop is over pick/release cycles.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..log import Kinematics
from .task import GRASP_ANGLE, GRASP_RADIUS, RELEASE_ANGLE, G, Scene

RESTING, CARRIED, FALLING = 0, 1, 2
EVENT_TYPES = ("block_picked", "block_released", "block_dropped_unintended", "drop_failed",
               "collision_table", "collision_obstacle", "block_in_receptacle")


@dataclass
class WorldEvent:
    """A ground-truth event: [start_ns, end_ns] (inclusive) and string metadata."""

    start_ns: int
    end_ns: int
    type: str
    meta: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        return {"type": self.type, "start_ns": int(self.start_ns), "end_ns": int(self.end_ns),
                **self.meta}

    def metadata(self) -> dict[str, str]:
        return {"type": self.type, **self.meta}


@dataclass
class WorldState:
    """Block state at every kinematic sample and the events, in time order."""

    t_ns: np.ndarray
    block_pos: np.ndarray  # float64[n, 3], m (block centre)
    block_state: np.ndarray  # int8[n]: RESTING, CARRIED, FALLING
    events: list[WorldEvent]

    def block_at(self, t_ns: np.ndarray) -> np.ndarray:
        """Block centre (m) at arbitrary times, linearly interpolated."""
        t = (np.asarray(t_ns, np.int64) - self.t_ns[0]).astype(float)
        ts = (self.t_ns - self.t_ns[0]).astype(float)
        return np.stack([np.interp(t, ts, self.block_pos[:, k]) for k in range(3)], -1)


POSITION_KEYS = ("where", "release_at", "landed_at")  # "x,y,z" in m (``where`` may name a surface)
EVENT_UNITS = "where=m;release_at=m;landed_at=m;depth_m=m;grasper_rad=rad"
"""``/truth/events`` channel metadata ``units``: its presence marks a log whose positions are in m.
Logs written before it (ctxlog <= 9282dbf, e.g. older sample logs) give them in mm, and
``depth_mm``: :func:`event_si` reads both."""


def _fmt(p: np.ndarray) -> str:
    """``x,y,z`` in m with 5 decimals (0.01 mm, the resolution the older mm strings had)."""
    return ",".join(f"{v:.5f}" for v in p)


def truth_channel_metadata(source: str) -> dict[str, str]:
    """Channel metadata of a ``/truth/events`` channel written by ``source`` (with its units)."""
    return {"source": source, "units": EVENT_UNITS}


def positions_in_m(channel_metadata: Mapping[str, str]) -> bool:
    """Whether a ``/truth/events`` channel gives positions in m (its metadata has ``units``)."""
    return "where=m" in str(channel_metadata.get("units", "")).split(";")


def parse_position(text: str) -> np.ndarray | None:
    """``"x,y,z"`` -> float64[3] (in the unit of the string), None for anything else (a surface
    name such as ``where=table``)."""
    parts = text.split(",")
    if len(parts) != 3:
        return None
    try:
        out = np.array([float(v) for v in parts])
    except ValueError:
        return None
    return out if np.isfinite(out).all() else None


def event_si(meta: Mapping[str, str], channel_metadata: Mapping[str, str]) -> dict[str, str]:
    """A ``/truth/events`` event's metadata with every position in m and ``depth_m``.

    ``channel_metadata``: the channel's (see :data:`EVENT_UNITS`). Events of a channel without
    ``units`` (logs written before positions were SI) have ``where``/``release_at``/``landed_at``
    in mm and ``depth_mm``: they are converted to the m strings the simulator writes now. Other
    keys, surface names and unparsable values are kept as they are."""
    out = dict(meta)
    if positions_in_m(channel_metadata):
        return out
    for k in POSITION_KEYS:
        p = parse_position(out.get(k, ""))
        if p is not None:
            out[k] = _fmt(p / 1e3)
    if "depth_mm" in out and "depth_m" not in out:
        mm = out.pop("depth_mm")
        try:
            out["depth_m"] = f"{float(mm) / 1e3:.5f}"
        except ValueError:
            out["depth_mm"] = mm
    return out


def _runs(mask: np.ndarray, merge_gap: int) -> list[tuple[int, int]]:
    """(first, last) index of each run of True, runs closer than ``merge_gap`` merged."""
    if not mask.any():
        return []
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    out = [(int(starts[0]), int(ends[0]))]
    for s, e in zip(starts[1:], ends[1:], strict=True):
        if s - out[-1][1] <= merge_gap:
            out[-1] = (out[-1][0], int(e))
        else:
            out.append((int(s), int(e)))
    return out


def _landing(scene: Scene, p0: np.ndarray, v0: np.ndarray) -> tuple[float, np.ndarray, str]:
    """Fall time (s), resting centre and surface name of a block released at p0 with velocity v0."""
    half = 0.5 * scene.block_size
    surfaces = [
        ("obstacle", scene.table_z + scene.obstacle_height,
         lambda xy: bool(scene.on_obstacle_xy(xy)[0])),
        ("receptacle", scene.table_z + scene.receptacle_wall,
         lambda xy: bool(scene.in_receptacle_xy(xy)[0])),
        ("table", scene.table_z, lambda xy: True),
    ]
    for name, top, on in surfaces:
        dz = p0[2] - (top + half)
        if dz < 0 and name != "table":
            continue
        # z0 + vz t - g t^2 / 2 = top + half  ->  positive root
        vz = v0[2]
        tf = (vz + np.sqrt(max(vz * vz + 2 * G * max(dz, 0.0), 0.0))) / G
        xy = p0[:2] + v0[:2] * tf
        if on(xy):
            if name == "table":  # a block that hits a rim or an edge tips off to the outside
                xy = _push_out(xy, np.asarray(scene.receptacle_xy),
                               scene.receptacle_half + scene.receptacle_wall + half)
                xy = _push_out(xy, np.asarray(scene.obstacle_xy), scene.obstacle_half + half)
            return float(tf), np.r_[xy, top + half], name
    raise AssertionError("unreachable: the table catches everything")


def _push_out(xy: np.ndarray, centre: np.ndarray, reach: float) -> np.ndarray:
    """Move a point inside the square ``|xy - centre| < reach`` to just outside its nearest side."""
    d = xy - centre
    if (np.abs(d) >= reach).any():
        return xy
    k = int(np.argmax(np.abs(d)))
    out = xy.copy()
    out[k] = centre[k] + np.copysign(reach + 0.5e-3, d[k] if d[k] != 0 else 1.0)
    return out


def simulate(left: Kinematics, scene: Scene, *, subtask: np.ndarray | None = None,
             right: Kinematics | None = None) -> WorldState:
    """Run the block world on the left tool's trajectory (tip position m, grasper rad)."""
    t_ns = left.t_ns
    n = len(t_ns)
    tip = left.position
    if tip is None:
        raise ValueError("the left arm's kinematics carry no position")
    if left.grasper_angle is None:
        raise ValueError("the left arm's kinematics carry no grasper_angle")
    g = left.grasper_angle
    ts = (t_ns - t_ns[0]) / 1e9
    block = np.empty((n, 3))
    state = np.zeros(n, np.int8)
    events: list[WorldEvent] = []
    rest = scene.block0.copy()
    cur = 0
    closing = np.r_[False, (g[1:] < GRASP_ANGLE) & (g[:-1] >= GRASP_ANGLE)]
    opening = g > RELEASE_ANGLE
    for _ in range(50):
        near = np.linalg.norm(tip - rest, axis=1) <= GRASP_RADIUS
        cand = np.flatnonzero(closing[cur:] & near[cur:])
        if len(cand) == 0:
            block[cur:] = rest
            break
        ip = cur + int(cand[0])
        block[cur:ip] = rest
        events.append(WorldEvent(int(t_ns[ip]), int(t_ns[ip]), "block_picked",
                                 {"object": "block", "where": _fmt(rest), "arm": "left"}))
        offset = rest - tip[ip]
        rel = np.flatnonzero(opening[ip + 1:])
        jr = ip + 1 + int(rel[0]) if len(rel) else n
        block[ip:jr] = tip[ip:jr] + offset
        state[ip:jr] = CARRIED
        if jr >= n:
            cur = n
            break
        p0 = tip[jr] + offset
        k = max(jr - 10, 0)
        v0 = (tip[jr] - tip[k]) / max(ts[jr] - ts[k], 1e-3)
        tf, landed, surface = _landing(scene, p0, v0)
        t_land = int(t_ns[jr]) + round(tf * 1e9)
        jl = int(np.searchsorted(t_ns, t_land, side="left"))
        dt = ts[jr:jl] - ts[jr]
        fall = p0 + v0 * dt[:, None]
        fall[:, 2] -= 0.5 * G * dt * dt
        block[jr:jl] = fall
        state[jr:jl] = FALLING
        meta = {"object": "block", "where": surface, "arm": "left",
                "release_at": _fmt(p0), "landed_at": _fmt(landed),
                "grasper_rad": f"{g[jr]:.3f}"}
        if surface == "receptacle":
            events.append(WorldEvent(int(t_ns[jr]), t_land, "block_released", meta))
            events.append(WorldEvent(t_land, t_land, "block_in_receptacle",
                                     {"object": "block", "where": "receptacle",
                                      "landed_at": _fmt(landed)}))
        else:
            events.append(WorldEvent(int(t_ns[jr]), t_land, "block_dropped_unintended", meta))
        rest = landed
        cur = min(jl, n)
        if cur >= n:
            break
    events += _drop_failed(t_ns, tip, state, scene, subtask)
    events += collisions(left, scene, "left")
    if right is not None:
        events += collisions(right, scene, "right")
    events.sort(key=lambda e: (e.start_ns, EVENT_TYPES.index(e.type)))
    return WorldState(t_ns, block, state, events)


def _drop_failed(t_ns: np.ndarray, tip: np.ndarray, state: np.ndarray, scene: Scene,
                 subtask: np.ndarray | None) -> list[WorldEvent]:
    if subtask is not None and (subtask == 5).any():
        idx = np.flatnonzero(subtask == 5)
        phase = [(int(idx[0]), int(idx[-1]))]
        source = "subtask"
    else:
        over = (np.abs(tip[:, :2] - np.asarray(scene.receptacle_xy)) <= scene.receptacle_half).all(1)
        over &= tip[:, 2] > scene.table_z + scene.receptacle_height
        runs = [r for r in _runs(over, 100) if r[1] - r[0] >= 300]
        phase = runs[-1:]
        source = "hover"
    out = []
    for a, b in phase:
        if (state[a:b + 1] == CARRIED).all():
            out.append(WorldEvent(int(t_ns[a]), int(t_ns[b]), "drop_failed",
                                  {"object": "block", "where": "receptacle", "phase": source}))
    return out


def collisions(kin: Kinematics, scene: Scene, arm: str) -> list[WorldEvent]:
    """Tool-tip contacts with the table and the obstacle (contacts < 50 ms apart merged)."""
    tip, t_ns = kin.position, kin.t_ns
    if tip is None:
        raise ValueError(f"the {arm} arm's kinematics carry no position")
    gap = 50
    out = []
    table = tip[:, 2] < scene.table_z
    obst = (scene.on_obstacle_xy(tip[:, :2])
            & (tip[:, 2] <= scene.table_z + scene.obstacle_height) & ~table)
    for mask, typ, obj in ((table, "collision_table", "table"),
                           (obst, "collision_obstacle", "obstacle")):
        for a, b in _runs(mask, gap):
            depth = (scene.table_z - tip[a:b + 1, 2].min() if obj == "table"
                     else scene.table_z + scene.obstacle_height - tip[a:b + 1, 2].min())
            out.append(WorldEvent(int(t_ns[a]), int(t_ns[b]), typ,
                                  {"object": obj, "where": _fmt(tip[a]), "arm": arm,
                                   "depth_m": f"{depth:.5f}"}))
    return out

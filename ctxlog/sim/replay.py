"""Re-run the world (block physics, events, camera) on a given trajectory.

:func:`replay` takes the two arms' kinematics (fault-free, fault-injected, or read from any
canonical log) and returns a :class:`SimResult`: the block's fate, the ground-truth events and the
video all follow from the trajectory, deterministically for a seed. :func:`generate` plans a
fault-free demonstration and replays it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..log import Kinematics, Labels
from .kinematics import matrix_from_quat
from .motion import arms, demonstration
from .task import GRASP_ANGLE, ROBOT, SIM_VERSION, SUBTASKS, TASK, VIDEO_FPS, Scene
from .world import WorldState, simulate


@dataclass
class FaultRecord:
    """An injected fault window for ``/truth/fault`` (times ns, end inclusive)."""

    start_ns: int
    end_ns: int
    meta: dict[str, str]


@dataclass
class SimResult:
    """A simulated (or replayed) log: kinematics, labels, world state, frame times, ground truth.

    Frames are rendered on demand by :meth:`frames` (deterministic for ``seed``).
    """

    left: Kinematics
    right: Kinematics
    labels: Labels | None
    scene: Scene
    world: WorldState
    frame_t_ns: np.ndarray
    seed: int
    width: int = 640
    height: int = 480
    faults: list[FaultRecord] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def events(self) -> list:
        return self.world.events

    @property
    def duration_s(self) -> float:
        return float(self.left.t_ns[-1] - self.left.t_ns[0]) / 1e9

    def frame_state(self, t_ns: int) -> dict[str, Any]:
        """What the camera sees at ``t_ns``: block centre and each tool (nearest 1 kHz sample)."""
        i = int(np.clip(np.searchsorted(self.left.t_ns, t_ns), 0, len(self.left) - 1))
        j = int(np.clip(np.searchsorted(self.right.t_ns, t_ns), 0, len(self.right) - 1))
        return {"block": self.world.block_at(np.array([t_ns]))[0],
                "left": _tool_state(self.left, i), "right": _tool_state(self.right, j)}

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """(t_ns, BGR uint8 image) for every video frame, rendered now."""
        from .camera import Renderer

        r = Renderer(self.scene, arms(self.scene), width=self.width, height=self.height,
                     seed=self.seed)
        t_first = int(self.left.t_ns[0])
        for t in self.frame_t_ns.tolist():
            st = self.frame_state(t)
            yield t, r.render((t - t_first) / 1e9, st["block"], st["left"], st["right"])


def _tool_state(kin: Kinematics, i: int) -> tuple[np.ndarray, float, np.ndarray]:
    g = float(kin.grasper_angle[i]) if kin.grasper_angle is not None else 1.0
    if kin.orientation is not None:
        axis = matrix_from_quat(kin.orientation[i:i + 1])[0, :, 0]
    else:
        axis = np.array([1.0, 0.0, 0.0])
    # SimResult arms always carry position: simulate() rejects arms without it.
    assert kin.position is not None
    return kin.position[i].copy(), g, axis


def frame_times(t_ns: np.ndarray, seed: int, fps: float = VIDEO_FPS) -> np.ndarray:
    """Capture times (ns) of a camera running at ``fps`` beside the kinematics clock: a random
    start offset of 5-25 ms and +-1 ms capture jitter, all inside the kinematics span."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 30]))
    t0, t1 = int(t_ns[0]), int(t_ns[-1])
    start = t0 + int(rng.integers(5_000_000, 25_000_001))
    period = 1e9 / fps
    n = int((t1 - start) // period) + 1
    t = start + np.round(np.arange(n) * period).astype(np.int64)
    t += rng.integers(-1_000_000, 1_000_001, n)
    t = np.clip(t, t0, t1)
    return np.maximum.accumulate(t)


def infer_scene(left: Kinematics) -> Scene:
    """A scene for a trajectory that carries none: the block lies where the jaws first close."""
    sc = Scene()
    if left.grasper_angle is not None:
        g = left.grasper_angle
        idx = np.flatnonzero((g[1:] < GRASP_ANGLE) & (g[:-1] >= GRASP_ANGLE))
        if len(idx):
            if left.position is None:
                raise ValueError("the left arm's kinematics carry no position to place the block at")
            p = left.position[idx[0] + 1]
            sc.block_centre = [float(p[0]), float(p[1]), sc.table_z + 0.5 * sc.block_size]
    return sc


def replay(kinematics_left: Kinematics, kinematics_right: Kinematics, *, seed: int,
           scene: Scene | None = None, labels: Labels | None = None,
           faults: Sequence[FaultRecord] = (), width: int = 640, height: int = 480,
           fps: float = VIDEO_FPS, provenance: Mapping[str, Any] | None = None) -> SimResult:
    """Re-run the world on a (possibly fault-injected) trajectory.

    Args:
        kinematics_left, kinematics_right: the arms (SI units; the left one needs position and
            grasper_angle). The block follows the left tool.
        seed: seeds the camera (noise, flicker) and the frame clock; same inputs + seed give the
            same result.
        scene: block, receptacle and obstacle placement; inferred from the trajectory if None.
        labels: subtask ground truth; its "Dropping the block" span is the drop phase for
            ``drop_failed`` (else the tool's last hover over the receptacle).
        faults: injected fault windows, passed through to ``/truth/fault``.
        width, height, fps: video geometry (px) and rate (Hz).
    """
    if kinematics_left.position is None or len(kinematics_left) < 2:
        raise ValueError("replay needs at least two samples of the left arm's position")
    sc = scene if scene is not None else infer_scene(kinematics_left)
    sub = labels.at(kinematics_left.t_ns) if labels is not None else None
    world = simulate(kinematics_left, sc, subtask=sub, right=kinematics_right)
    prov = {"source_format": "sim", "task": TASK, "robot": ROBOT, "seed": str(seed),
            "sim_version": SIM_VERSION, "scene": sc.to_json()}
    prov.update(dict(provenance or {}))
    return SimResult(kinematics_left, kinematics_right, labels, sc, world,
                     frame_times(kinematics_left.t_ns, seed, fps), seed, width, height,
                     list(faults), prov)


def generate(subject: int, trial: int, seed: int, *, width: int = 640, height: int = 480,
             fps: float = VIDEO_FPS) -> SimResult:
    """A fault-free demonstration of ``subject`` (trial ``trial``), replayed through the world."""
    demo = demonstration(subject, trial, seed)
    labels = Labels.from_samples(demo.left.t_ns, demo.subtask, dict(SUBTASKS))
    return replay(demo.left, demo.right, seed=seed, scene=demo.scene, labels=labels,
                  width=width, height=height, fps=fps,
                  provenance={"subject": str(subject), "trial": str(trial)})

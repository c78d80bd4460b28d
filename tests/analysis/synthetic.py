"""A one-subtask 1 kHz left-arm track for violation tests, constraints fitted on its calm twin, and
random block splits for the push-in-blocks tests."""

from __future__ import annotations

import numpy as np

from ctxlog.analysis.constraints import SubtaskConstraints
from ctxlog.analysis.features import Track
from ctxlog.log import Kinematics

T0_NS = np.int64(1_700_000_000_000_000_000)


def grasper_track(grasper_rad: np.ndarray, path: str = "synthetic") -> Track:
    """A track whose left grasper follows ``grasper_rad`` (rad, one sample per ms), at rest, labelled
    subtask 0 ("Only") throughout."""
    n = len(grasper_rad)
    t = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    kin = Kinematics(t_ns=t, position=np.zeros((n, 3)), grasper_angle=np.asarray(grasper_rad, float))
    return Track(path, t, {"left": kin}, np.zeros(n, np.int64), "subtask", {0: "Only"}, 1000.0)


def grasper_constraints(n: int, calm_rad: float = 0.5) -> SubtaskConstraints:
    """Grasper constraints fitted on an ``n``-sample track held at ``calm_rad``."""
    train = grasper_track(np.full(n, calm_rad), "train")
    return SubtaskConstraints(parameters=("grasper",), arms=("left",)).fit([train], [train.labels])


def random_blocks(n: int, seed: int, longest: int) -> list[tuple[int, int]]:
    """``[a, b)`` spans of random lengths 1 .. ``longest - 1`` that cover ``0 .. n`` in order."""
    rng = np.random.default_rng(seed)
    out, a = [], 0
    while a < n:
        b = min(n, a + int(rng.integers(1, longest)))
        out.append((a, b))
        a = b
    return out

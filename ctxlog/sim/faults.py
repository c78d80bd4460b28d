"""Small additive fault perturbations of a fault-free trajectory (the simulator's own, for the
shipped sample logs; ``ctxlog inject`` in ctxlog/faults/ is the general tool).

A fault adds ``magnitude * w(t)`` to one signal, where ``w`` ramps from 0 to 1 over ``ramp_s``
at the window start, stays 1, and ramps back at the window end. After perturbing the
Cartesian position (and the commanded one) or the grasper angle, joints and orientation are
recomputed with the RCM inverse kinematics, so every channel stays consistent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..log import Kinematics
from .kinematics import RcmArm
from .motion import kinematics_from_path, roll_wrist
from .replay import FaultRecord
from .task import GRASPER_CLOSED

FAULT_TYPES = ("grasper_open", "grasper_closed", "cartesian_jump")


@dataclass
class Fault:
    """One fault window on the left arm. Times ns (end inclusive); magnitude rad or m."""

    type: str
    start_ns: int
    end_ns: int
    magnitude: float
    direction: list[float] = field(default_factory=lambda: [0.0, 0.0, -1.0])  # jump only
    ramp_s: float = 0.03

    def window(self, t_ns: np.ndarray) -> np.ndarray:
        t = np.asarray(t_ns, np.int64)
        ramp = max(self.ramp_s, 1e-3) * 1e9
        up = np.clip((t - self.start_ns) / ramp, 0.0, 1.0)
        down = np.clip((self.end_ns - t) / ramp + 1.0, 0.0, 1.0) if self.end_ns < t[-1] else 1.0
        w = np.minimum(up, down)
        return w * w * (3.0 - 2.0 * w)  # smoothstep

    def record(self) -> FaultRecord:
        unit = "m" if self.type == "cartesian_jump" else "rad"
        target = "position" if self.type == "cartesian_jump" else "grasper_angle"
        meta = {"type": self.type, "magnitude": f"{self.magnitude:.6g}", "unit": unit,
                "arm": "left", "field": target, "start_ns": str(self.start_ns),
                "end_ns": str(self.end_ns), "ramp_s": f"{self.ramp_s:g}", "mode": "additive"}
        if self.type == "cartesian_jump":
            meta["direction"] = ",".join(f"{v:.6g}" for v in self.direction)
        return FaultRecord(self.start_ns, self.end_ns, meta)


def perturb(kin: Kinematics, arm: RcmArm, fault: Fault) -> Kinematics:
    """The trajectory with ``fault`` added (new arrays; the input is untouched)."""
    if fault.type not in FAULT_TYPES:
        raise ValueError(f"unknown fault type {fault.type!r}; expected one of {FAULT_TYPES}")
    if kin.position is None or kin.grasper_angle is None:
        raise ValueError("perturb needs the arm's position and grasper_angle")
    w = fault.window(kin.t_ns)
    pos, pos_d = kin.position.copy(), (kin.position_desired if kin.position_desired is not None
                                       else kin.position).copy()
    g = kin.grasper_angle.copy()
    if fault.type == "cartesian_jump":
        d = np.asarray(fault.direction, float)
        d = d / np.linalg.norm(d)
        delta = fault.magnitude * w[:, None] * d
        pos += delta
        pos_d += delta
    else:
        sign = 1.0 if fault.type == "grasper_open" else -1.0
        g = np.maximum(g + sign * abs(fault.magnitude) * w, GRASPER_CLOSED)
    roll, wrist = roll_wrist(arm, kin)
    return kinematics_from_path(arm, kin.t_ns, pos, pos_d, g, roll, wrist)

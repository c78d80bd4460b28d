"""The Raven II debridement (block transfer) task: subtasks, calibration and scene constants.

Calibrated to the fault-free demonstrations of the context-aware monitoring study (left arm,
Raven units micrometres, grasper rad); see docs/simulator.md. Everything here is SI (m, rad, s).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

TASK = "debridement"
ROBOT = "raven2"
SIM_VERSION = "1"

CONTROL_HZ = 1000  # Raven control loop (1 ms step)
VIDEO_FPS = 30.0
T0_NS = 1_767_225_600_000_000_000  # 2026-01-01 00:00:00 UTC: base of the deterministic clock

SUBTASKS: dict[int, str] = {
    0: "Start",
    1: "Moving to the block",
    2: "Grabbing the block",
    3: "Moving up",
    4: "Moving to the receptacle",
    5: "Dropping the block",
    6: "End",
}
# Median subtask start times as fractions of the trajectory (study's fault-free demonstrations).
MEDIAN_BOUNDARIES = (0.0, 0.130, 0.389, 0.488, 0.573, 0.774, 0.842)
MEDIAN_FRACTIONS = np.diff(np.r_[MEDIAN_BOUNDARIES, 1.0])

MM = 1e-3
# Left-arm calibration points (Raven base frame, metres).
START_POS = np.array([-77.5, -24.2, 13.8]) * MM
BLOCK_X_RANGE = (-160.0 * MM, -125.0 * MM)  # block centre; the tool's x at the block spans -164..-121 mm
BLOCK_Y_RANGE = (-55.0 * MM, -48.0 * MM)
GRASP_Z_RANGE = (-28.0 * MM, -22.0 * MM)  # tool-tip z while grabbing
UP_Z = 43.0 * MM  # end of "Moving up"
DROP_Z_RANGE = (58.0 * MM, 68.0 * MM)  # hover height over the receptacle
GRASPER_OPEN = 1.57
GRASPER_PRESHAPE = 1.31  # opening when the jaws reach the block
GRASPER_CLOSED = 0.114  # jaws closed on the block
GRASPER_DROP = 0.58  # opening after the drop

# Physics thresholds (rad).
GRASP_ANGLE = 0.30  # the jaws hold the block once they close below this at the block
RELEASE_ANGLE = 0.50  # a carried block slips out once the jaws open beyond this
FAULT_OPEN_ANGLE = 0.80  # the study's unsafe opening while carrying (always releases)
GRASP_RADIUS = 6.0 * MM  # tool tip within this distance of the block centre to grasp it
G = 9.81  # m/s^2


@dataclass
class Scene:
    """Fixed objects on the table (metres, Raven base frame, z up).

    Boxes are axis-aligned: ``centre`` is the centre of the footprint at table height, ``half``
    the half extents in x, y and ``height`` the height above the table.
    """

    table_z: float = -30.0 * MM
    block_centre: list[float] = field(default_factory=lambda: [-140.0 * MM, -52.0 * MM, -25.0 * MM])
    block_size: float = 10.0 * MM  # cube edge
    receptacle_xy: list[float] = field(default_factory=lambda: [-109.0 * MM, -32.5 * MM])
    receptacle_half: float = 11.0 * MM  # inner half width of the square opening
    receptacle_wall: float = 2.0 * MM
    receptacle_height: float = 22.0 * MM
    obstacle_xy: list[float] = field(default_factory=lambda: [-92.0 * MM, -54.0 * MM])
    obstacle_half: float = 7.0 * MM
    obstacle_height: float = 35.0 * MM
    left_rcm: list[float] = field(default_factory=lambda: [-115.0 * MM, -190.0 * MM, 160.0 * MM])
    right_rcm: list[float] = field(default_factory=lambda: [-20.0 * MM, 60.0 * MM, 170.0 * MM])

    def to_json(self) -> str:
        return json.dumps({k: (np.round(v, 9).tolist() if isinstance(v, list | np.ndarray)
                               else round(float(v), 9)) for k, v in asdict(self).items()},
                          sort_keys=True)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Scene:
        known = set(Scene.__dataclass_fields__)
        return Scene(**{k: v for k, v in d.items() if k in known})

    @property
    def block0(self) -> np.ndarray:
        return np.asarray(self.block_centre, float)

    def in_receptacle_xy(self, xy: np.ndarray) -> np.ndarray:
        """True where a point's x, y lie inside the receptacle opening (minus half a block)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        lim = self.receptacle_half - 0.5 * self.block_size
        return (np.abs(xy - np.asarray(self.receptacle_xy)) <= lim).all(axis=1)

    def on_obstacle_xy(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        return (np.abs(xy - np.asarray(self.obstacle_xy)) <= self.obstacle_half).all(axis=1)


@dataclass(frozen=True)
class Subject:
    """Per-subject motion style (durations in s, distances in m)."""

    id: int
    duration_s: float  # typical demonstration length
    duration_sd: float  # trial-to-trial relative spread
    fraction_bias: tuple[float, ...]  # multiplies the median subtask fractions
    smooth_s: float  # Gaussian blending of sub-movements (larger = smoother)
    waypoint_sd: float  # aiming noise of reach targets
    corrections: float  # expected corrective sub-movements per reach
    hesitation_p: float  # probability of a pause inside a reach
    arc_height: float  # path style: lift of the reach path above the straight line
    arc_lateral: float  # path style: sideways bow
    tremor: float  # RMS physiological tremor
    tremor_hz: float  # centre of the tremor band (8-12 Hz)
    drop_open: float  # grasper opening after the drop (rad)
    close_speed: float  # fraction of the grab phase used to close the jaws


SUBJECTS: dict[int, Subject] = {
    1: Subject(1, 9.2, 0.06, (1.0, 0.9, 0.9, 1.1, 0.9, 1.0, 1.0), 0.030, 1.0 * MM, 0.6, 0.10,
               6.0 * MM, 3.0 * MM, 0.05 * MM, 9.5, 0.58, 0.55),
    2: Subject(2, 11.0, 0.08, (1.2, 1.1, 1.2, 0.9, 1.0, 0.9, 0.9), 0.050, 1.6 * MM, 1.2, 0.30,
               12.0 * MM, -4.0 * MM, 0.08 * MM, 10.5, 0.62, 0.75),
    3: Subject(3, 10.4, 0.07, (0.9, 1.0, 1.1, 1.0, 1.1, 1.1, 0.8), 0.040, 1.2 * MM, 0.8, 0.15,
               3.0 * MM, 6.0 * MM, 0.06 * MM, 8.5, 0.55, 0.60),
    4: Subject(4, 11.6, 0.07, (1.1, 1.1, 1.0, 1.1, 1.0, 0.8, 1.0), 0.060, 2.0 * MM, 1.6, 0.35,
               9.0 * MM, 1.0 * MM, 0.10 * MM, 11.5, 0.60, 0.80),
    5: Subject(5, 9.6, 0.05, (0.8, 1.0, 0.9, 0.9, 1.0, 1.2, 1.2), 0.035, 0.9 * MM, 0.5, 0.05,
               15.0 * MM, -2.0 * MM, 0.04 * MM, 10.0, 0.57, 0.50),
}


def subject(sid: int) -> Subject:
    """The motion style of subject ``sid`` (1-5); other ids reuse them cyclically with a twist."""
    if sid in SUBJECTS:
        return SUBJECTS[sid]
    base = SUBJECTS[(sid - 1) % len(SUBJECTS) + 1]
    from dataclasses import replace

    k = 1.0 + 0.05 * ((sid * 7) % 5 - 2)
    return replace(base, id=sid, duration_s=base.duration_s * k, smooth_s=base.smooth_s * k)

"""Approximate kinematics of a Raven II arm: a spherical remote-centre-of-motion (RCM) mechanism.

The tool shaft passes through a fixed point (the RCM, the port in the body wall). Two revolute
joints rotate it about the RCM: the shoulder (axis ``z0`` of the mechanism frame) and the elbow,
whose axis is tilted by ``ALPHA1`` = 75 deg from the shoulder axis; the shaft is tilted by
``ALPHA2`` = 52 deg from the elbow axis (Raven II link angles). A prismatic joint inserts the tool
along the shaft, then come tool roll, wrist and the two grasper jaws. Joint vector per arm, as Raven
``jpos`` 0-7: ``[shoulder, elbow, insertion, (unused), tool_roll, wrist, grasp1, grasp2]`` (rad,
insertion in m; the grasper angle is ``grasp1 + grasp2``).

Approximation: the wrist and jaw lengths are ignored, so the tool tip is the end of the shaft,
``tip = rcm + insertion * u(shoulder, elbow)``. Each arm's mechanism frame is rotated so that the
shaft pointing from the RCM to ``nominal_target`` has shoulder 0 and elbow 90 deg.
All functions are vectorized over samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ALPHA1 = np.deg2rad(75.0)
ALPHA2 = np.deg2rad(52.0)
N_JOINTS = 8
SHOULDER, ELBOW, Z_INS, NO_CONNECTION, TOOL_ROT, WRIST, GRASP1, GRASP2 = range(8)


def rot_x(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _shaft_dir_mech(shoulder: np.ndarray, elbow: np.ndarray) -> np.ndarray:
    """Shaft direction in the mechanism frame: Rz(q1) Rx(a1) Rz(q2) Rx(a2) z."""
    s2 = np.sin(ALPHA2)
    v = np.stack([s2 * np.sin(elbow), -s2 * np.cos(elbow), np.full_like(elbow, np.cos(ALPHA2))], -1)
    w = np.stack([v[..., 0], v[..., 1] * np.cos(ALPHA1) - v[..., 2] * np.sin(ALPHA1),
                  v[..., 1] * np.sin(ALPHA1) + v[..., 2] * np.cos(ALPHA1)], -1)
    c, s = np.cos(shoulder), np.sin(shoulder)
    return np.stack([c * w[..., 0] - s * w[..., 1], s * w[..., 0] + c * w[..., 1], w[..., 2]], -1)


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


@dataclass(frozen=True)
class RcmArm:
    """One arm: its RCM point (m) and the rotation from mechanism frame to Raven base frame."""

    rcm: np.ndarray
    base: np.ndarray  # 3x3, mechanism -> base

    @staticmethod
    def build(rcm: np.ndarray, nominal_target: np.ndarray) -> RcmArm:
        rcm = np.asarray(rcm, float)
        u_nom = np.asarray(nominal_target, float) - rcm
        u_mech = _shaft_dir_mech(np.array(0.0), np.array(np.pi / 2))
        return RcmArm(rcm, _align(u_mech, u_nom))

    def shaft_dir(self, shoulder: np.ndarray, elbow: np.ndarray) -> np.ndarray:
        return _shaft_dir_mech(shoulder, elbow) @ self.base.T

    def inverse(self, tip: np.ndarray, roll: np.ndarray, wrist: np.ndarray,
                grasper: np.ndarray, jaw_yaw: np.ndarray | float = 0.0) -> np.ndarray:
        """Joint positions float64[n, 8] for tool-tip positions float64[n, 3] (m)."""
        tip = np.asarray(tip, float)
        d = tip - self.rcm
        ins = np.linalg.norm(d, axis=1)
        u = (d / ins[:, None]) @ self.base  # into the mechanism frame
        ca = (np.cos(ALPHA1) * np.cos(ALPHA2) - u[:, 2]) / (np.sin(ALPHA1) * np.sin(ALPHA2))
        elbow = np.arccos(np.clip(ca, -1.0, 1.0))
        w = _shaft_dir_mech(np.zeros_like(elbow), elbow)
        shoulder = np.arctan2(u[:, 1], u[:, 0]) - np.arctan2(w[:, 1], w[:, 0])
        shoulder = (shoulder + np.pi) % (2 * np.pi) - np.pi
        n = len(tip)
        q = np.zeros((n, N_JOINTS))
        q[:, SHOULDER], q[:, ELBOW], q[:, Z_INS] = shoulder, elbow, ins
        q[:, TOOL_ROT] = roll
        q[:, WRIST] = wrist
        q[:, GRASP1] = jaw_yaw + 0.5 * np.asarray(grasper)
        q[:, GRASP2] = -np.asarray(jaw_yaw) + 0.5 * np.asarray(grasper)
        return q

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Tool-tip positions float64[n, 3] (m) of joint vectors float64[n, 8]."""
        q = np.asarray(q, float)
        return self.rcm + q[:, Z_INS, None] * self.shaft_dir(q[:, SHOULDER], q[:, ELBOW])

    def rotation(self, q: np.ndarray) -> np.ndarray:
        """Tool frame float64[n, 3, 3] in the base frame (after tool roll and wrist)."""
        q = np.asarray(q, float)
        r = (rot_z(q[:, SHOULDER]) @ rot_x(np.full(len(q), ALPHA1)) @ rot_z(q[:, ELBOW])
             @ rot_x(np.full(len(q), ALPHA2)) @ rot_z(q[:, TOOL_ROT]) @ rot_x(q[:, WRIST]))
        return self.base @ r


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) float64[n, 4] of rotation matrices float64[n, 3, 3], w >= 0."""
    r = np.asarray(r, float)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([
        np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1], 1 + tr], -1),
        np.stack([1 + m00 - m11 - m22, r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0],
                  r[:, 2, 1] - r[:, 1, 2]], -1),
        np.stack([r[:, 0, 1] + r[:, 1, 0], 1 - m00 + m11 - m22, r[:, 1, 2] + r[:, 2, 1],
                  r[:, 0, 2] - r[:, 2, 0]], -1),
        np.stack([r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1], 1 - m00 - m11 + m22,
                  r[:, 1, 0] - r[:, 0, 1]], -1),
    ], 1)
    pick = np.argmax(np.stack([tr, m00, m11, m22], -1), axis=1)
    q = cand[np.arange(len(r)), pick]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:4] < 0, -q, q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], 1)

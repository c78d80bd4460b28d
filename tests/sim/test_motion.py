"""Trajectories: calibration to the study's demonstrations, IK consistency, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from ctxlog.sim.kinematics import RcmArm, matrix_from_quat, quat_from_matrix
from ctxlog.sim.motion import arms, demonstration
from ctxlog.sim.task import MEDIAN_BOUNDARIES, SUBTASKS

MM = 1e-3


@pytest.fixture(scope="module")
def demos() -> list:
    return [demonstration(s, k, 1000 * s + k) for s in range(1, 6) for k in (1, 2)]


def test_calibration_ranges(demos: list) -> None:
    for d in demos:
        p, g, sub = d.left.position, d.left.grasper_angle, d.subtask
        assert set(np.unique(sub)) == set(SUBTASKS)
        start = p[sub == 0]
        assert np.abs(start.mean(0) - np.array([-77.5, -24.2, 13.8]) * MM).max() < 6 * MM
        assert g[sub == 0].min() > 1.5
        grab = p[sub == 2]
        assert grab[:, 0].min() > -166 * MM and grab[:, 0].max() < -119 * MM
        assert grab[:, 1].min() > -58 * MM and grab[:, 1].max() < -45 * MM
        assert grab[:, 2].min() > -29 * MM and grab[:, 2].max() < -21 * MM
        assert g[sub == 2].max() == pytest.approx(1.31, abs=0.06)
        assert g[sub == 2].min() == pytest.approx(0.114, abs=1e-6)
        up = p[sub == 3]
        assert up[:, 2].min() < -20 * MM and 38 * MM < up[:, 2].max() < 48 * MM
        assert np.allclose(g[sub == 3], 0.114, atol=1e-6)
        rec = p[sub == 4]
        assert -112 * MM < rec[-1, 0] < -106 * MM and -36 * MM < rec[-1, 1] < -29 * MM
        assert rec[:, 2].min() > 37 * MM and rec[:, 2].max() < 70 * MM
        assert g[sub == 5].max() == pytest.approx(0.58, abs=0.08)


def test_variation_across_demos(demos: list) -> None:
    # Median boundaries near the study's; realistic spread of durations and block positions.
    fr = np.array([np.array(d.boundaries_s) / (len(d.left) / 1000.0) for d in demos])
    assert np.abs(np.median(fr, 0) - np.array(MEDIAN_BOUNDARIES)).max() < 0.05
    assert fr[:, 2].std() > 0.01
    dur = np.array([len(d.left) / 1000.0 for d in demos])
    assert dur.min() > 9.0 and dur.max() < 16.0 and dur.std() > 0.5
    x_grab = np.array([d.left.position[d.subtask == 2, 0].mean() for d in demos])
    assert x_grab.std() > 5 * MM


def test_joints_orientation_consistent_with_path(demos: list) -> None:
    d = demos[0]
    arm_l, arm_r = arms(d.scene)
    for arm, kin in ((arm_l, d.left), (arm_r, d.right)):
        q = kin.joint_positions
        assert q.shape == (len(kin), 8)
        assert np.abs(arm.forward(q) - kin.position).max() < 2e-5  # float32 joints
        r = matrix_from_quat(kin.orientation)
        np.testing.assert_allclose(r, arm.rotation(q), atol=1e-5)
        assert np.allclose(np.linalg.norm(kin.orientation, axis=1), 1.0, atol=1e-6)
        np.testing.assert_allclose(q[:, 6] + q[:, 7], kin.grasper_angle, atol=1e-6)
    # Joints move with the Cartesian path (the study segments on them).
    q = d.left.joint_positions
    assert np.ptp(q[:, 0]) > 0.05 and np.ptp(q[:, 1]) > 0.2 and np.ptp(q[:, 2]) > 0.02


def test_ik_round_trip_random_points() -> None:
    arm = RcmArm.build(np.array([-0.115, -0.19, 0.16]), np.array([-0.12, -0.04, -0.01]))
    rng = np.random.default_rng(0)
    tip = np.array([-0.12, -0.04, 0.0]) + rng.uniform(-0.05, 0.05, (500, 3))
    q = arm.inverse(tip, rng.normal(size=500), rng.normal(size=500), np.full(500, 1.0))
    np.testing.assert_allclose(arm.forward(q), tip, atol=1e-9)
    r = arm.rotation(q)
    np.testing.assert_allclose(matrix_from_quat(quat_from_matrix(r)), r, atol=1e-9)


def test_demonstration_is_deterministic() -> None:
    a, b, c = demonstration(4, 2, 9), demonstration(4, 2, 9), demonstration(4, 2, 10)
    for f in ("t_ns", "position", "orientation", "joint_positions", "grasper_angle", "position_desired"):
        assert np.array_equal(getattr(a.left, f), getattr(b.left, f)), f
        assert np.array_equal(getattr(a.right, f), getattr(b.right, f)), f
    assert not np.array_equal(a.left.position[:1000], c.left.position[:1000])


def test_tremor_band(demos: list) -> None:
    # Physiological tremor: the Start hold's residual motion peaks in 8-12 Hz.
    d = demos[3]
    x = d.left.position_desired[d.subtask == 0, 0]
    x = x - np.convolve(x, np.ones(101) / 101, mode="same")
    x = x[100:-100]
    f = np.fft.rfftfreq(len(x), 1e-3)
    p = np.abs(np.fft.rfft(x)) ** 2
    band = p[(f > 7) & (f < 13)].sum()
    assert band > 0.5 * p[(f > 2) & (f < 40)].sum()
    assert 1e-6 < x.std() < 3e-4

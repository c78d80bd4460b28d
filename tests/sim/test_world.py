"""Block physics and events: pick, release above the threshold, drop failed, collisions."""

from __future__ import annotations

import numpy as np
import pytest

from ctxlog.log import Kinematics
from ctxlog.sim.faults import Fault, perturb
from ctxlog.sim.motion import arms, demonstration, minjerk
from ctxlog.sim.task import FAULT_OPEN_ANGLE, GRASPER_CLOSED, RELEASE_ANGLE, Scene
from ctxlog.sim.world import CARRIED, FALLING, RESTING, simulate

T0 = 1_800_000_000_000_000_000


def _carry(grasper_after: float, *, n: int = 4000, switch: int = 2500) -> tuple[Kinematics, Scene]:
    """Tip goes to the block, closes at 1.0 s, lifts to 60 mm, then the grasper is set."""
    sc = Scene()
    b = sc.block0
    t = np.arange(n) / 1000.0
    lift = np.array([0.02, 0.0, 0.085])
    far = b + np.array([0.0, 0.03, 0.04])
    pos = minjerk(t, np.array([0.0, 0.8, 1.2, 2.0, 4.0]),
                  np.array([far, b, b, b + lift, b + lift]))
    g = np.where(t < 1.0, 1.3, GRASPER_CLOSED)
    g[switch:] = grasper_after
    kin = Kinematics(t_ns=T0 + np.arange(n) * 1_000_000, position=pos, grasper_angle=g)
    return kin, sc


def test_release_above_threshold_while_carrying() -> None:
    kin, sc = _carry(FAULT_OPEN_ANGLE + 0.05)
    w = simulate(kin, sc)
    types = [e.type for e in w.events]
    assert types == ["block_picked", "block_dropped_unintended"]
    assert w.events[0].start_ns == kin.t_ns[1000]  # the sample where the jaws close
    assert w.events[1].start_ns == kin.t_ns[2500]  # exactly when the grasper exceeds the threshold
    assert (w.block_state[1000:2500] == CARRIED).all()
    assert w.block_state[2501] == FALLING
    # The block falls to the table (not in the receptacle) and rests there.
    assert w.block_state[-1] == RESTING
    assert w.block_pos[-1, 2] == pytest.approx(sc.table_z + sc.block_size / 2)
    assert w.events[1].meta["where"] == "table"
    fall_s = (w.events[1].end_ns - w.events[1].start_ns) / 1e9
    assert fall_s == pytest.approx(np.sqrt(2 * (0.085) / 9.81), rel=0.05)


def test_no_release_while_closed_and_drop_failed() -> None:
    kin, sc = _carry(GRASPER_CLOSED)
    w = simulate(kin, sc)
    assert [e.type for e in w.events] == ["block_picked"]
    assert (w.block_state[1000:] == CARRIED).all()
    np.testing.assert_allclose(w.block_pos[-1] - kin.position[-1], w.block_pos[1000] - kin.position[1000])
    # With a drop phase labelled, staying closed through it is a failed drop.
    sub = np.zeros(len(kin), np.int64)
    sub[3000:3600] = 5
    w = simulate(kin, sc, subtask=sub)
    failed = [e for e in w.events if e.type == "drop_failed"]
    assert len(failed) == 1
    assert (failed[0].start_ns, failed[0].end_ns) == (kin.t_ns[3000], kin.t_ns[3599])


def test_below_release_threshold_keeps_block() -> None:
    kin, sc = _carry(RELEASE_ANGLE - 0.05)
    assert "block_dropped_unintended" not in [e.type for e in simulate(kin, sc).events]


def test_no_grasp_when_jaws_close_away_from_block() -> None:
    kin, sc = _carry(GRASPER_CLOSED)
    kin.position[:, 1] += 0.02  # 20 mm beside the block
    assert simulate(kin, sc).events == []


@pytest.mark.parametrize("subject", [1, 2, 3, 4, 5])
def test_fault_free_demos_transfer_the_block(subject: int) -> None:
    d = demonstration(subject, 1, 500 + subject)
    w = simulate(d.left, d.scene, subtask=d.subtask, right=d.right)
    assert [e.type for e in w.events] == ["block_picked", "block_released", "block_in_receptacle"]
    t = (np.array([e.start_ns for e in w.events]) - d.left.t_ns[0]) / 1e9
    b = d.boundaries_s
    assert b[1] < t[0] < b[4]  # picked while grabbing (or at the lift-off)
    assert b[5] <= t[1] < b[6] + 0.2  # released while dropping


def test_jump_into_table_collides() -> None:
    d = demonstration(3, 1, 42)
    t0 = int(d.left.t_ns[0])
    i1 = int(np.flatnonzero(d.subtask == 1)[0])
    start = int(d.left.t_ns[i1 + 800])
    f = Fault("cartesian_jump", start, start + 300_000_000, 0.06, [0.0, 0.0, -1.0], 0.005)
    left = perturb(d.left, arms(d.scene)[0], f)
    w = simulate(left, d.scene, subtask=d.subtask)
    col = [e for e in w.events if e.type == "collision_table"]
    assert len(col) == 1
    assert start <= col[0].start_ns <= start + 50_000_000
    assert col[0].meta["arm"] == "left"
    assert t0 < col[0].end_ns <= start + 320_000_000
    # Joints were recomputed: the forward kinematics of the perturbed joints is the perturbed path.
    fk = arms(d.scene)[0].forward(left.joint_positions)
    assert np.abs(fk - left.position).max() < 2e-5


def test_obstacle_collision() -> None:
    sc = Scene()
    n = 1000
    top = np.r_[sc.obstacle_xy, sc.table_z + sc.obstacle_height]
    pos = np.tile(top + np.array([0, 0, 0.01]), (n, 1))
    pos[400:500, 2] = top[2] - 0.003
    kin = Kinematics(t_ns=T0 + np.arange(n) * 1_000_000, position=pos, grasper_angle=np.full(n, 1.5))
    w = simulate(kin, sc)
    assert [(e.type, e.start_ns, e.end_ns) for e in w.events] == [
        ("collision_obstacle", int(kin.t_ns[400]), int(kin.t_ns[499]))]


def test_block_hitting_the_receptacle_rim_tips_off_outside() -> None:
    sc = Scene()
    n = 3000
    rx, ry = sc.receptacle_xy
    rim = np.array([rx - sc.receptacle_half, ry, 0.05])  # right above the -x wall
    b = sc.block0
    t = np.arange(n) / 1000.0
    pos = minjerk(t, np.array([0.0, 0.5, 1.5, 3.0]), np.array([b, b, rim, rim]))
    g = np.where(t < 0.2, 1.3, GRASPER_CLOSED)
    g[2000:] = 1.0
    kin = Kinematics(t_ns=T0 + np.arange(n) * 1_000_000, position=pos, grasper_angle=g)
    w = simulate(kin, sc)
    drop = [e for e in w.events if e.type == "block_dropped_unintended"]
    assert len(drop) == 1 and "block_in_receptacle" not in [e.type for e in w.events]
    x_land = w.block_pos[-1, 0]
    assert x_land < rx - sc.receptacle_half - sc.receptacle_wall - sc.block_size / 2
    assert w.block_pos[-1, 2] == pytest.approx(sc.table_z + sc.block_size / 2)

"""Kinematics without a field the simulator needs give a clear error, not a TypeError deep inside.

The trajectories are the real sample logs' arms with one field dropped (``dataclasses.replace``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from ctxlog.errors import InputError
from ctxlog.log import Kinematics, LogReader, LogWriter, Topic
from ctxlog.sim.faults import Fault, perturb
from ctxlog.sim.motion import arms
from ctxlog.sim.output import write_raven_csv
from ctxlog.sim.plots import plot_demos
from ctxlog.sim.replay import infer_scene, replay
from ctxlog.sim.task import Scene


def _arms(sample_logs: Path) -> tuple[Kinematics, Kinematics]:
    with LogReader(sample_logs / "S1_T1.mcap") as r:
        return r.kinematics(Topic.KIN_LEFT), r.kinematics(Topic.KIN_RIGHT)


def test_replay_rejects_a_right_arm_without_position(sample_logs: Path) -> None:
    left, right = _arms(sample_logs)
    with pytest.raises(ValueError, match="right arm's kinematics carry no position"):
        replay(left, dataclasses.replace(right, position=None), seed=1)


def test_infer_scene_rejects_a_left_arm_without_position(sample_logs: Path) -> None:
    left, _ = _arms(sample_logs)
    assert infer_scene(left).block_centre != Scene().block_centre  # the jaws do close in S1_T1
    with pytest.raises(ValueError, match="no position"):
        infer_scene(dataclasses.replace(left, position=None))


def test_perturb_rejects_an_arm_without_grasper(sample_logs: Path) -> None:
    left, _ = _arms(sample_logs)
    fault = Fault("grasper_open", int(left.t_ns[100]), int(left.t_ns[500]), 0.5)
    arm = arms(Scene())[0]
    assert len(perturb(left, arm, fault)) == len(left)
    with pytest.raises(ValueError, match="position and grasper_angle"):
        perturb(dataclasses.replace(left, grasper_angle=None), arm, fault)


def test_raven_csv_names_the_missing_field(sample_logs: Path, tmp_path: Path) -> None:
    left, right = _arms(sample_logs)
    res = replay(left, dataclasses.replace(right, orientation=None), seed=1)
    with pytest.raises(ValueError, match="right arm's orientation"):
        write_raven_csv(res, tmp_path / "out.csv")
    assert not (tmp_path / "out.csv").exists()


def test_plot_demos_rejects_a_log_without_position(sample_logs: Path, tmp_path: Path) -> None:
    left, _ = _arms(sample_logs)
    log = tmp_path / "no_position.mcap"
    with LogReader(sample_logs / "S1_T1.mcap") as r:
        labels = r.labels(Topic.LABEL_SUBTASK)
        events = r.events(Topic.TRUTH_EVENTS)
    with LogWriter(log) as w:
        w.write_kinematics(Topic.KIN_LEFT, dataclasses.replace(left, position=None))
        w.write_labels(Topic.LABEL_SUBTASK, labels)
        w.write_events(Topic.TRUTH_EVENTS, [(e.start_ns, e.end_ns, e.metadata) for e in events])
    with pytest.raises(InputError, match="lacks position"):
        plot_demos([log], tmp_path / "plot.png")

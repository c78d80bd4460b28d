"""Kinematics without a field the simulator needs give a clear error, not a TypeError deep inside.

The trajectories are the real sample logs' arms with one field dropped (``dataclasses.replace``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.errors import InputError
from ctxlog.faults import FaultInjectionError, FaultSpec, Window
from ctxlog.faults.inject import faulty_kinematics
from ctxlog.log import Kinematics, LogReader, LogWriter, Meta, Topic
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


def _copy_without(sample_logs: Path, dst: Path, topic: str, field: str) -> Path:
    """S1_T1 (a simulated log) with ``field`` dropped from ``topic``: both arms, subtask labels
    and the provenance, written with LogWriter."""
    with LogReader(sample_logs / "S1_T1.mcap") as r:
        kins = {t: r.kinematics(t) for t in (Topic.KIN_LEFT, Topic.KIN_RIGHT)}
        labels = r.labels(Topic.LABEL_SUBTASK)
        prov = r.metadata()[Meta.PROVENANCE]
    kins[topic] = dataclasses.replace(kins[topic], **{field: None})
    with LogWriter(dst) as w:
        for t, k in kins.items():
            w.write_kinematics(t, k)
        w.write_labels(Topic.LABEL_SUBTASK, labels)
        w.add_metadata(Meta.PROVENANCE, prov)
    return dst


def test_cli_replay_of_a_right_arm_without_position(sample_logs: Path, tmp_path: Path) -> None:
    src = _copy_without(sample_logs, tmp_path / "no_right_position.mcap", Topic.KIN_RIGHT, "position")
    res = CliRunner().invoke(app, ["simulate", "--replay", str(src), "-o", str(tmp_path / "out.mcap"),
                                   "--width", "160", "--height", "120"])
    assert res.exit_code == 3, res.output
    assert "carries no position" in res.output
    assert not (tmp_path / "out.mcap").exists()


def test_fault_on_a_simulated_log_without_left_position(sample_logs: Path, tmp_path: Path) -> None:
    spec = FaultSpec("grasper", 0.1, Window(start_frac=0.5))
    kin, _ = faulty_kinematics(sample_logs / "S1_T1.mcap", spec)  # the IK path, left arm intact
    assert kin.position is not None
    src = _copy_without(sample_logs, tmp_path / "no_left_position.mcap", Topic.KIN_LEFT, "position")
    with pytest.raises(FaultInjectionError, match="carries no position"):
        faulty_kinematics(src, spec)

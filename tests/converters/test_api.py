"""detect / discover / convert entry points, the CLI, and the simulator's raw Raven layout."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

import converters
from ctxlog.cli.app import app
from ctxlog.log import LogReader, Topic

from .fixtures import raven_state, write_compass, write_frame_times, write_raven_csv, write_video
from .test_rosbag import write_ros1, write_ros2

pytestmark = pytest.mark.filterwarnings("ignore::ctxlog.errors.RepairWarning")


def test_detect_and_discover(tmp_path, shared_data):
    arch = tmp_path / "archive"
    (arch / "raven").mkdir(parents=True)
    st = raven_state(200)
    csv1 = write_raven_csv(arch / "raven" / "run1.csv", st)
    csv2 = write_raven_csv(arch / "raven" / "run2.csv", st)
    write_video(arch / "raven" / "run2.mp4", 5)
    write_frame_times(arch / "raven" / "run2_frames.csv", st["stamp"][:5] + 20_000_000)
    (arch / "bags").mkdir()
    write_ros1(arch / "bags" / "a.bag")
    write_ros2(arch / "bags" / "b2")
    comp = write_compass(arch / "c.csv")
    shutil.copytree(shared_data / "JIGSAWS_Knot_Tying", arch / "Knot_Tying")
    (arch / "notes.txt").write_text("hello\n")
    assert converters.detect(csv1) == "raven-csv"
    assert converters.detect(comp) == "compass"
    assert converters.detect(arch / "bags" / "a.bag") == "rosbag"
    assert converters.detect(arch / "bags" / "b2") == "rosbag"
    assert converters.detect(arch / "Knot_Tying") == "jigsaws"
    kin = arch / "Knot_Tying" / "kinematics" / "AllGestures" / "Knot_Tying_E001.txt"
    assert converters.detect(kin) == "jigsaws"
    assert converters.detect(arch / "notes.txt") is None
    found = converters.discover(arch)
    fmts = [f for f, _ in found]
    assert fmts.count("jigsaws") == 13 and fmts.count("rosbag") == 2 and fmts.count("compass") == 1
    assert ("raven-csv", csv1) in found
    assert ("raven-csv", [csv2, arch / "raven" / "run2.mp4", arch / "raven" / "run2_frames.csv"]) in found
    assert not any(isinstance(p, type(csv1)) and p.name.endswith("_frames.csv") for _, p in found)
    # a converted log is discovered as mcap
    converters.convert(csv1, arch / "raven" / "run1.mcap")
    assert ("mcap", arch / "raven" / "run1.mcap") in converters.discover(arch)
    assert converters.mcap_profile(arch / "raven" / "run1.mcap") == "ctxlog"
    with pytest.raises(converters.UnknownFormatError, match="already a canonical ctxlog log"):
        converters.convert(arch / "raven" / "run1.mcap", tmp_path / "again.mcap")


def test_cli_jigsaws_folder_and_bag(tmp_path, shared_data):
    runner = CliRunner()
    res = runner.invoke(app, ["convert", str(shared_data / "JIGSAWS_Knot_Tying"), "-o", str(tmp_path / "j")])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "j").glob("*.mcap"))) == 13
    assert "13 trials" in res.output
    bag = tmp_path / "x.bag"
    write_ros1(bag)
    res = runner.invoke(app, ["convert", str(bag), "-o", str(tmp_path / "x.mcap"), "--runlevels", "all"])
    assert res.exit_code == 0, res.output
    assert "/kinematics/left 40" in res.output
    res = runner.invoke(app, ["convert", str(bag), "-o", str(tmp_path / "y.mcap"), "--runlevels", "two"])
    assert res.exit_code == 3 and "--runlevels" in res.output
    res = runner.invoke(app, ["info", str(tmp_path / "x.mcap")])
    assert res.exit_code == 0 and "sync /camera/left" in res.output
    src = write_compass(tmp_path / "c.csv", n=30, empty_from=10)
    res = runner.invoke(app, ["convert", str(src), "-o", str(tmp_path / "c.mcap")])
    assert res.exit_code == 3 and "rows 11-30 of 30 are empty" in res.output.replace("\n", "")


def test_simulator_raw_layout(tmp_path):
    """What `ctxlog simulate --raw-dir` writes converts back to the simulator's own log."""
    runner = CliRunner()
    raw = tmp_path / "raw"
    raw.mkdir()
    res = runner.invoke(app, ["-q", "simulate", "-o", str(tmp_path / "sim.mcap"), "--raw-dir", str(raw),
                              "--width", "64", "--height", "48"])
    if res.exit_code != 0:
        pytest.skip(f"simulator not available: {res.output[-300:]}")
    stem = raw / "sim.csv"
    assert converters.discover(raw) == [("raven-csv", [stem, raw / "sim.mp4", raw / "sim_frames.csv"])]
    rep = converters.convert(stem, tmp_path / "conv.mcap")
    assert not rep.repairs
    with LogReader(tmp_path / "sim.mcap") as a, LogReader(tmp_path / "conv.mcap") as b:
        for topic in (Topic.KIN_LEFT, Topic.KIN_RIGHT):
            ka, kb = a.kinematics(topic), b.kinematics(topic)
            np.testing.assert_array_equal(ka.t_ns, kb.t_ns)
            np.testing.assert_allclose(kb.position, ka.position, atol=1e-6)  # integer micrometres
            np.testing.assert_allclose(kb.position_desired, ka.position_desired, atol=1e-6)
            np.testing.assert_allclose(kb.grasper_angle, ka.grasper_angle, atol=1e-4)  # printed rounded
            np.testing.assert_allclose(kb.joint_positions, ka.joint_positions, atol=1e-5)
            dots = np.abs((kb.orientation * ka.orientation).sum(axis=1))
            np.testing.assert_allclose(dots, 1.0, atol=1e-5)
        fa = [f.t_ns for f in a.frames("/camera/endoscope")]
        fb = [f.t_ns for f in b.frames("/camera/endoscope")]
        assert fa == fb
        la, lb = a.labels(Topic.LABEL_SUBTASK), b.labels(Topic.LABEL_SUBTASK)
        t = a.kinematics(Topic.KIN_LEFT).t_ns
        np.testing.assert_array_equal(la.at(t), lb.at(t))

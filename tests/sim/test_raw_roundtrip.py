"""The raw Raven setup the simulator writes goes through the Raven converter end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ctxlog.cli.app import app
from ctxlog.log import LogReader, Topic


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory, sample_logs: Path) -> Path:
    converters = pytest.importorskip("converters", reason="the converters package is not installed")
    src = sample_logs / "raw" / "S1_T1.csv"
    if not src.exists():
        pytest.skip(f"{src} missing: run `ctxlog simulate --sample-logs {sample_logs}`")
    dst = tmp_path_factory.mktemp("raw") / "S1_T1.mcap"
    converters.convert(src, dst)
    return dst


def test_converted_raw_matches_canonical(converted: Path, sample_logs: Path) -> None:
    with LogReader(converted) as a, LogReader(sample_logs / "S1_T1.mcap") as b:
        for topic in (Topic.KIN_LEFT, Topic.KIN_RIGHT):
            ka, kb = a.kinematics(topic), b.kinematics(topic)
            assert np.array_equal(ka.t_ns, kb.t_ns)
            np.testing.assert_allclose(ka.position, kb.position, atol=1e-8)  # integer um in the CSV
            np.testing.assert_allclose(ka.position_desired, kb.position_desired, atol=1e-8)
            np.testing.assert_allclose(ka.joint_positions, kb.joint_positions, atol=2e-5)  # 0.001 deg
            np.testing.assert_allclose(ka.grasper_angle, kb.grasper_angle, atol=1e-4)
            dots = np.abs((ka.orientation * kb.orientation).sum(1))
            assert dots.min() > 1 - 1e-6
        la, lb = a.labels(Topic.LABEL_SUBTASK), b.labels(Topic.LABEL_SUBTASK)
        t = b.kinematics(Topic.KIN_LEFT).t_ns
        assert np.array_equal(la.at(t), lb.at(t))
        fa, fb = list(a.frames("/camera/endoscope")), list(b.frames("/camera/endoscope"))
        assert [f.t_ns for f in fa] == [f.t_ns for f in fb]


def test_replay_from_raven_csv(tmp_path: Path, sample_logs: Path, converted: Path) -> None:
    out = tmp_path / "replayed.mcap"
    res = CliRunner().invoke(app, ["simulate", "--replay", str(sample_logs / "raw" / "S1_T1.csv"),
                                   "-o", str(out), "--width", "160", "--height", "120"])
    assert res.exit_code == 0, res.output
    with LogReader(out) as r, LogReader(sample_logs / "S1_T1.mcap") as b:
        assert [e.metadata["type"] for e in r.events(Topic.TRUTH_EVENTS)] == \
            [e.metadata["type"] for e in b.events(Topic.TRUTH_EVENTS)]

"""Outputs read back: canonical MCAP (LogReader), Raven CSV columns and units, video, frame times."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

from ctxlog.log import LogReader, Topic
from ctxlog.sim.output import raven_columns
from ctxlog.sim.replay import SimResult
from ctxlog.sim.task import SUBTASKS


def test_mcap_reads_back(demo: SimResult, demo_files: dict[str, Path]) -> None:
    with LogReader(demo_files["mcap"]) as r:
        assert set(r.topics) == {Topic.KIN_LEFT, Topic.KIN_RIGHT, "/camera/endoscope",
                                 Topic.LABEL_SUBTASK, Topic.TRUTH_EVENTS}
        for topic, kin in ((Topic.KIN_LEFT, demo.left), (Topic.KIN_RIGHT, demo.right)):
            back = r.kinematics(topic)
            for f in ("t_ns", "position", "orientation", "joint_positions", "grasper_angle",
                      "position_desired"):
                assert np.array_equal(getattr(back, f), getattr(kin, f)), (topic, f)
            meta = r.channel(topic).metadata
            assert meta["robot"] == "raven2" and meta["n_joints"] == "8"
        ch = r.channel(Topic.KIN_LEFT)
        assert abs(ch.rate_hz - 1000.0) < 1.0
        labels = r.labels(Topic.LABEL_SUBTASK)
        assert labels.names == SUBTASKS
        assert np.array_equal(labels.at(demo.left.t_ns), demo.labels.at(demo.left.t_ns))
        ev = r.events(Topic.TRUTH_EVENTS)
        assert [e.metadata["type"] for e in ev] == [e.type for e in demo.events]
        assert [e.start_ns for e in ev] == [e.start_ns for e in demo.events]
        frames = list(r.frames("/camera/endoscope"))
        assert [f.t_ns for f in frames] == demo.frame_t_ns.tolist()
        assert frames[0].image().shape == (240, 320, 3)
        cam = r.channel("/camera/endoscope")
        assert 29.0 < cam.rate_hz < 31.0
        prov = r.metadata()["ctxlog.provenance"]
        for k, v in {"source_format": "sim", "task": "debridement", "robot": "raven2",
                     "subject": "2", "trial": "1", "seed": "77"}.items():
            assert prov[k] == v, k
        assert "block_centre" in json.loads(prov["scene"])
        assert r.attachments() == {}


def test_truth_json(demo: SimResult, demo_files: dict[str, Path]) -> None:
    doc = json.loads(demo_files["truth"].read_text())
    assert [e["type"] for e in doc["events"]] == [e.type for e in demo.events]
    assert [s["id"] for s in doc["subtasks"]] == list(range(7))
    assert doc["video"]["frames"] == len(demo.frame_t_ns)


def test_raven_csv_columns_and_units(demo: SimResult, demo_files: dict[str, Path]) -> None:
    with open(demo_files["csv"], newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert header == raven_columns()
    assert header[0] == "%time" and "field.hdr.stamp" in header and "field.seg_label" in header
    assert [c for c in header if c.startswith("field.pos_d")] == [f"field.pos_d{i}" for i in range(6)]
    assert len([c for c in header if c.startswith("field.ori")]) == 18
    assert len([c for c in header if c.startswith("field.jpos")]) == 16
    data = rows[1:]
    assert len(data) == len(demo.left)
    col = {c: i for i, c in enumerate(header)}
    stamp = np.array([int(r[col["field.hdr.stamp"]]) for r in data])
    recv = np.array([int(r[col["%time"]]) for r in data])
    assert np.array_equal(stamp, demo.left.t_ns)
    assert (recv > stamp).all() and (recv - stamp).max() < 1_000_000
    assert [int(r[col["field.hdr.seq"]]) for r in data[:3]] == [0, 1, 2]
    pos = np.array([[int(r[col[f"field.pos{i}"]]) for i in range(6)] for r in data])
    np.testing.assert_array_equal(pos[:, :3], np.round(demo.left.position * 1e6))  # micrometres
    np.testing.assert_array_equal(pos[:, 3:], np.round(demo.right.position * 1e6))
    pos_d = np.array([[int(r[col[f"field.pos_d{i}"]]) for i in range(3)] for r in data])
    np.testing.assert_array_equal(pos_d, np.round(demo.left.position_desired * 1e6))
    jpos = np.array([[float(r[col[f"field.jpos{i}"]]) for i in range(16)] for r in data])
    np.testing.assert_allclose(np.deg2rad(jpos[:, :8]), demo.left.joint_positions, atol=2e-5)  # degrees
    np.testing.assert_allclose(np.deg2rad(jpos[:, 8:]), demo.right.joint_positions, atol=2e-5)
    grasp = np.array([float(r[col["field.grasp_d0"]]) for r in data])
    np.testing.assert_allclose(grasp, demo.left.grasper_angle, atol=1e-4)  # radians
    ori = np.array([[float(r[col[f"field.ori{i}"]]) for i in range(9)] for r in data[::500]]).reshape(-1, 3, 3)
    np.testing.assert_allclose(ori @ ori.transpose(0, 2, 1), np.broadcast_to(np.eye(3), ori.shape), atol=1e-3)
    seg = np.array([int(r[col["field.seg_label"]]) for r in data])
    assert np.array_equal(seg, demo.labels.at(demo.left.t_ns))
    assert {r[col["field.runlevel"]] for r in data} == {"3"}


def test_video_and_frame_times(demo: SimResult, demo_files: dict[str, Path]) -> None:
    with open(demo_files["frames"], newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["frame", "t_ns"]
    t = np.array([int(r[1]) for r in rows[1:]])
    assert np.array_equal(t, demo.frame_t_ns)
    assert [int(r[0]) for r in rows[1:]] == list(range(len(t)))
    cap = cv2.VideoCapture(str(demo_files["video"]))
    assert cap.isOpened()
    n = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        assert img.shape == (240, 320, 3)
        n += 1
    cap.release()
    assert n == len(t)
    assert abs(np.median(np.diff(t)) - 1e9 / 30) < 2e6

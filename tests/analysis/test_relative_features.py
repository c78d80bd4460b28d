"""The relative features (``HSMMSegmenter(relative=True)``, the monitor's default): each arm's
position from where it started and the vector between the tool tips."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ctxlog.analysis.features import FrameFeatures, frame_features, load_track

from .synthetic import random_blocks


def _shifted(track, d: np.ndarray):  # type: ignore[no-untyped-def]
    return dataclasses.replace(track, arms={a: dataclasses.replace(k, position=k.position + d)
                                            for a, k in track.arms.items()})


def test_relative_columns_ignore_where_the_tools_work(sample_logs: Path) -> None:
    """The same motion 3 cm elsewhere gives the same relative columns; the absolute position
    columns move by exactly the shift."""
    t = load_track(sample_logs / "S2_T1.mcap")
    d = np.array([0.03, -0.01, 0.02])
    idx, plain = frame_features(t, exclude=("grasper",))
    _, a = frame_features(t, exclude=("grasper",), relative=True)
    _, b = frame_features(_shifted(t, d), exclude=("grasper",), relative=True)
    w = plain.shape[1]
    assert a.shape[1] == w + 9  # left and right from their first frame, left minus right
    np.testing.assert_allclose(a[:, w:], b[:, w:], atol=1e-12)
    np.testing.assert_array_equal(a[:, :w], plain)  # the other columns are the plain features
    p = t.arms["left"].position[idx]
    np.testing.assert_allclose(a[:, w:w + 3], p - p[0])
    np.testing.assert_allclose(a[:, w + 6:], p - t.arms["right"].position[idx])
    moved = ~np.isclose(a[:, :w], b[:, :w]).all(axis=0)
    assert moved.sum() == 6  # the two arms' positions, and nothing else, see the shift
    np.testing.assert_allclose(b[:, :w][:, moved][:, :3] - a[:, :w][:, moved][:, :3], np.tile(d, (len(idx), 1)))


def test_pushed_in_blocks_the_relative_features_equal_the_whole_log(sample_logs: Path) -> None:
    t = load_track(sample_logs / "S3_T2.mcap")
    idx, whole = frame_features(t, relative=True)
    ff = FrameFeatures(t.rate_hz, 30.0, (), relative=True)
    parts = [ff.push(t.t_ns[idx[a:b]], t.arms, idx[a:b]) for a, b in random_blocks(len(idx), 3, 60)]
    np.testing.assert_array_equal(np.concatenate(parts), whole)

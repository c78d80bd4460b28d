"""The block in the video is where the world model says it is; frames are deterministic."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctxlog.log import LogReader
from ctxlog.sim.camera import Camera, block_mask, project
from ctxlog.sim.replay import SimResult, replay
from ctxlog.sim.world import CARRIED, FALLING, RESTING


def _frames_by_state(demo: SimResult) -> dict[int, list[int]]:
    idx = np.clip(np.searchsorted(demo.left.t_ns, demo.frame_t_ns), 0, len(demo.left) - 1)
    st = demo.world.block_state[idx]
    return {s: np.flatnonzero(st == s).tolist() for s in (RESTING, CARRIED, FALLING)}


def test_block_centroid_matches_projection(demo: SimResult, demo_files: dict[str, Path]) -> None:
    """Threshold the decoded MCAP frames on the block colour and compare the centroid with the
    projection of the world model's block centre."""
    by_state = _frames_by_state(demo)
    with LogReader(demo_files["mcap"]) as r:
        frames = list(r.frames("/camera/endoscope"))
    errors, checked = [], 0
    area = np.array([block_mask(f.image()).sum() for f in frames])
    for k in by_state[RESTING] + by_state[CARRIED][::5]:
        if area[k] < 0.7 * np.median(area[area > 0]):
            continue  # occluded by an instrument
        img = frames[k].image()
        ys, xs = np.nonzero(block_mask(img))
        centroid = np.array([xs.mean(), ys.mean()])
        expected = project(demo.world.block_at(np.array([frames[k].t_ns])), img.shape[1], img.shape[0])[0]
        errors.append(np.linalg.norm(centroid - expected))
        checked += 1
    assert checked > 100
    assert np.median(errors) < 2.0 and np.max(errors) < 4.0  # pixels at 320x240


def test_released_block_visibly_falls(demo: SimResult, demo_files: dict[str, Path]) -> None:
    by_state = _frames_by_state(demo)
    falling = by_state[FALLING]
    assert len(falling) >= 2  # ~0.13 s fall at 30 fps
    with LogReader(demo_files["mcap"]) as r:
        frames = list(r.frames("/camera/endoscope"))
    v = []
    for k in [falling[0] - 1, *falling, falling[-1] + 2]:
        ys, xs = np.nonzero(block_mask(frames[k].image()))
        v.append(ys.mean())
    assert v[-1] > v[0] + 3  # the block moved down in the image


def test_nothing_else_is_block_coloured(demo: SimResult, demo_files: dict[str, Path]) -> None:
    cam = Camera(demo.width, demo.height)
    with LogReader(demo_files["mcap"]) as r:
        frames = list(r.frames("/camera/endoscope"))
    for f in frames[::30]:
        ys, xs = np.nonzero(block_mask(f.image()))
        u, v = cam.project(demo.world.block_at(np.array([f.t_ns])))[0]
        assert len(xs) > 0
        assert (np.hypot(xs - u, ys - v) < 20).all()


def test_replay_is_deterministic(demo: SimResult) -> None:
    a = replay(demo.left, demo.right, seed=5, scene=demo.scene, labels=demo.labels, width=160, height=120)
    b = replay(demo.left, demo.right, seed=5, scene=demo.scene, labels=demo.labels, width=160, height=120)
    c = replay(demo.left, demo.right, seed=6, scene=demo.scene, labels=demo.labels, width=160, height=120)
    assert np.array_equal(a.frame_t_ns, b.frame_t_ns)
    fa = [img for _, (_, img) in zip(range(20), a.frames(), strict=False)]
    fb = [img for _, (_, img) in zip(range(20), b.frames(), strict=False)]
    fc = [img for _, (_, img) in zip(range(20), c.frames(), strict=False)]
    assert all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(fa, fc, strict=True))
    assert [e.to_dict() for e in a.events] == [e.to_dict() for e in demo.events]  # physics ignores the seed

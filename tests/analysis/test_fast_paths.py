"""The annotate step's fast paths give the results of the plain ones.

- one feature / emission pass for both decodings (``predict_both``),
- the video analysed on a thread beside the kinematics (``vision_workers=1``),
- coarse-to-fine vision (``vision_mode="coarse"``): the same block track (so the same DTW
  failures) and the same SSIM failures, within one frame, as analysing every frame,
- the chunk copy on a thread: an analysis error leaves no output behind,
- the skewed-layout DTW: the textbook path, ties included.
"""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from ctxlog.analysis import annotate_log
from ctxlog.analysis.features import load_track
from ctxlog.analysis.vision import (
    analyse_video,
    dtw_path,
    resample_track,
    ssim_failures,
    track_frames,
)
from ctxlog.errors import InputError, ModelError
from ctxlog.log import LogReader, LogWriter, rewrite

CAM = "/camera/endoscope"
LOGS = ("F1_grasper_open", "F2_grasper_closed_drop", "F3_jump", "S1_T1", "S5_T2")


def _frame_ns(path: Path) -> float:
    with LogReader(path) as r:
        return float(np.median(np.diff(r.message_times(CAM))))


def _same_failures(a, b, tol_ns: float) -> None:  # type: ignore[no-untyped-def]
    assert [(f.type, f.method) for f in a] == [(f.type, f.method) for f in b]
    for fa, fb in zip(a, b, strict=True):
        assert abs(fa.time_ns - fb.time_ns) <= tol_ns and abs(fa.peak_ns - fb.peak_ns) <= tol_ns


def test_predict_both_equals_the_two_decodings(model, sample_logs) -> None:  # type: ignore[no-untyped-def]
    tr = load_track(sample_logs / "F1_grasper_open.mcap")
    off, causal = model.segmenter.predict_both(tr)
    assert np.array_equal(off, model.segmenter.predict(tr))
    assert np.array_equal(causal, model.segmenter.predict_causal(tr))


@pytest.mark.parametrize("name", LOGS)
def test_coarse_to_fine_vision_finds_the_full_rate_failures(model, sample_logs, tmp_path, name) -> None:  # type: ignore[no-untyped-def]
    src = sample_logs / f"{name}.mcap"
    if not src.exists():
        pytest.skip(f"{src} not found")
    full = annotate_log(src, tmp_path / "full.mcap", model, vision_workers=0)
    fast = annotate_log(src, tmp_path / "fast.mcap", model, vision_mode="coarse", vision_workers=1)
    assert full.vision["ran"] and fast.vision["mode"] == "coarse" and fast.vision["worker"] is True
    assert fast.vision["frames_analysed"] < full.vision["frames_analysed"] == full.vision["frames"]
    _same_failures(full.failures, fast.failures, _frame_ns(src))
    assert [v.to_dict() for v in full.violations] == [v.to_dict() for v in fast.violations]
    assert [r.decoding for r in full.reactions] == [r.decoding for r in fast.reactions]
    assert [r.seconds for r in full.reactions] == pytest.approx([r.seconds for r in fast.reactions],
                                                                abs=_frame_ns(src) / 1e9)
    if name.startswith("F"):
        assert any(f.method == "dtw" for f in fast.failures)
    # the block track the DTW detector reads is the full-rate one, bit for bit
    va_full = analyse_video(str(src), CAM)
    va_fast = analyse_video(str(src), CAM, mode="coarse")
    assert np.array_equal(resample_track(va_full), resample_track(va_fast))
    # the SSIM channel says which frames carry a value
    with LogReader(tmp_path / "fast.mcap") as r:
        t, v = r.scalars("/ctxlog/ssim/endoscope")
        meta = r.channel("/ctxlog/ssim/endoscope").metadata
    assert meta["mode"] == "coarse" and int(meta["frames_analysed"]) == len(t) == fast.vision["frames_analysed"]
    assert set(track_frames(va_full.t_ns).tolist()) <= set(np.searchsorted(va_full.t_ns, t).tolist())


def _with_scene_change(src: Path, dst: Path, at_s: float) -> int:
    """``src`` with the camera knocked at ``at_s``: every later frame shifted 24 px and darker."""
    with LogReader(src) as r:
        frames = [(f.t_ns, f.image()) for f in r.frames(CAM)]
        meta = r.channel(CAM).metadata
    t_change = frames[0][0] + int(at_s * 1e9)

    def add(w: LogWriter) -> None:
        for t, img in frames:
            if t >= t_change:
                img = (np.roll(img, (24, 24), axis=(0, 1)) * 0.6).astype(np.uint8)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
            assert ok
            w.add_frame(CAM, t, buf.tobytes(), frame_id="endoscope", metadata=meta)

    rewrite(src, dst, drop=lambda t: t == CAM or t.startswith("/ctxlog/"), add=add, overwrite=True)
    return next(t for t, _ in frames if t >= t_change)


def test_coarse_to_fine_locates_a_sudden_scene_change(model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    log = tmp_path / "bumped.mcap"
    t_change = _with_scene_change(sample_logs / "S1_T1.mcap", log, 4.0)
    vm = model.vision
    kw = {"z_threshold": vm["ssim_z"], "min_drop": vm["ssim_min_drop"]}
    full = ssim_failures(analyse_video(str(log), CAM), **kw)
    fast = ssim_failures(analyse_video(str(log), CAM, mode="coarse",
                                       ssim_thresholds=(vm["ssim_z"], vm["ssim_min_drop"])), **kw)
    assert len(full) == 1 and full[0].peak_ns == t_change
    _same_failures(full, fast, _frame_ns(log))
    s = annotate_log(log, tmp_path / "out.mcap", model, vision_mode="coarse")
    assert any(f.method == "ssim" and f.peak_ns == t_change for f in s.failures)


def test_threaded_and_serial_vision_write_the_same_channels(model, sample_logs, tmp_path) -> None:  # type: ignore[no-untyped-def]
    src = sample_logs / "F3_jump.mcap"
    a = annotate_log(src, tmp_path / "a.mcap", model, vision_workers=1)
    b = annotate_log(src, tmp_path / "b.mcap", model, vision_workers=0)
    da, db = a.to_dict(), b.to_dict()
    assert da["vision"].pop("worker") is True and db["vision"].pop("worker") is False
    for d in (da, db):
        d.pop("output")
    assert da == db
    with LogReader(tmp_path / "a.mcap") as ra, LogReader(tmp_path / "b.mcap") as rb:
        assert ra.topics == rb.topics
        ta, va = ra.scalars("/ctxlog/ssim/endoscope")
        tb, vb = rb.scalars("/ctxlog/ssim/endoscope")
        assert np.array_equal(ta, tb) and np.array_equal(va, vb)
        assert [(e.start_ns, e.metadata) for e in ra.events("/ctxlog/failures")] == \
            [(e.start_ns, e.metadata) for e in rb.events("/ctxlog/failures")]


def test_analysis_error_leaves_no_output(model, sample_logs, tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    def broken(track):  # type: ignore[no-untyped-def]
        raise ModelError("features do not match")

    monkeypatch.setattr(model.segmenter, "frame_loglik", broken)  # under every decoding annotate uses
    out = tmp_path / "out.mcap"
    with pytest.raises(InputError, match="features do not match"):
        annotate_log(sample_logs / "F1_grasper_open.mcap", out, model, vision_workers=1)
    assert list(tmp_path.iterdir()) == []
    # the abandoned video job was stopped and its thread has ended
    assert not [t for t in threading.enumerate() if t.name.startswith(("ctxlog-video", "ctxlog-decode"))]


@pytest.mark.parametrize("hidden", [(0, 12), (40, 47), (0, 200)])
def test_coarse_block_track_holds_what_the_full_rate_track_holds(tmp_path, hidden) -> None:  # type: ignore[no-untyped-def]
    """A red block that is hidden at the start, in the middle or always, in single frames too,
    and jittered frame times: the coarse pass's 10 Hz track equals the full-rate one."""
    rng = np.random.default_rng(0)
    log = tmp_path / "synthetic.mcap"
    t = np.cumsum(rng.integers(28_000_000, 38_000_000, 150))
    a, b = hidden
    with LogWriter(log) as w:
        for i, ti in enumerate(t):
            img = np.full((144, 192, 3), 90, np.uint8)
            if not (a <= i < b or i % 17 == 5):  # hidden in [a, b) and in scattered single frames
                x, y = 20 + i, 30 + (i * 7) % 80
                img[y:y + 16, x:x + 16] = (0, 0, 220)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
            w.add_frame(CAM, int(ti), buf.tobytes(), frame_id="endoscope")
    full = analyse_video(str(log), CAM)
    for th in (None, (20.0, 0.1)):  # without SSIM refinement, only the hidden block decides
        fast = analyse_video(str(log), CAM, mode="coarse", ssim_thresholds=th)
        assert np.array_equal(resample_track(full), resample_track(fast))
        assert np.array_equal(full.block[fast.frame_index], fast.block)


def _dtw_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The textbook anti-diagonal DTW (the former dtw_path): fancy-indexed diagonals, numpy argmin backtrack."""
    n, m = len(a), len(b)
    C = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2))
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    for s in range(2, n + m + 1):
        i = np.arange(max(1, s - m), min(n, s - 1) + 1)
        j = s - i
        D[i, j] = C[i - 1, j - 1] + np.minimum(np.minimum(D[i - 1, j], D[i, j - 1]), D[i - 1, j - 1])
    path = []
    i, j = n, m
    while i > 0 and j > 0:
        path.append((i - 1, j - 1))
        k = int(np.argmin((D[i - 1, j - 1], D[i - 1, j], D[i, j - 1])))
        if k == 0:
            i, j = i - 1, j - 1
        elif k == 1:
            i -= 1
        else:
            j -= 1
    return np.array(path[::-1], np.int64).reshape(-1, 2)


@pytest.mark.parametrize("seed", range(4))
def test_skewed_dtw_path_equals_the_textbook_one(seed: int) -> None:
    """Same path, ties included (rounded tracks, a held centroid, the visibility channel)."""
    rng = np.random.default_rng(seed)
    for t in range(60):
        n, m = (int(x) for x in rng.integers(1, 110, 2))
        a, b = rng.random((n, 3)), rng.random((m, 3))
        if t % 3 == 0:
            a, b = np.round(a, 1), np.round(b, 1)
        if t % 5 == 0:
            a[:, 2], b[:, 2] = 1.0, 1.0
            a[: n // 2, :2] = a[0, :2]
        assert np.array_equal(dtw_path(a, b), _dtw_reference(a, b)), (seed, t, n, m)
    assert dtw_path(np.zeros((0, 3)), np.zeros((4, 3))).shape == (0, 2)

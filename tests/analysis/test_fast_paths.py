"""The annotate step's fast paths give the results of the plain ones.

- one feature / emission pass for both decodings (``predict_both``),
- the video analysed on a thread beside the kinematics (``vision_workers=1``),
- coarse-to-fine vision (``vision_mode="coarse"``): the same block track (so the same DTW
  failures) and the same SSIM failures, within one frame, as analysing every frame,
- the chunk copy on a thread: an analysis error leaves no output behind,
- the skewed-layout DTW: the textbook path, ties included,
- the HSMM recursions over the expanded chain (forward filter, smoother, Viterbi): the
  frame-by-frame loops, bit for bit.
"""

from __future__ import annotations

import copy
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from ctxlog.analysis import annotate_log
from ctxlog.analysis.features import load_track
from ctxlog.analysis.segment import ForwardFilter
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
    def broken(track, shared=None):  # type: ignore[no-untyped-def]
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


# --------------------------------------------------------------------------------------------
# The HSMM recursions (ctxlog.analysis.segment.Chain) against the textbook loops, frame by frame


def _plain_forward(logA, logs, lab, B):  # type: ignore[no-untyped-def]
    """The scaled forward recursion one frame at a time (the filtered sub-state distributions
    and the filter's labels, as ``ForwardFilter.step`` computed them before ``Chain``)."""
    A, N = np.exp(logA), len(lab)
    onehot = np.zeros((N, int(lab.max()) + 1))
    onehot[np.arange(N), lab] = 1
    alphas, labels = np.empty(B.shape), np.empty(len(B), np.int64)
    alpha = np.exp(logs) * B[0]
    for t in range(len(B)):
        if t:
            alpha = (alpha @ A) * B[t]
        tot = alpha.sum()
        alpha = alpha / tot if tot > 0 else np.full(N, 1 / N)
        alphas[t] = alpha
        labels[t] = int(np.argmax(alpha @ onehot))
    return alphas, labels, onehot


def _plain_smooth(logA, loge, alphas, B):  # type: ignore[no-untyped-def]
    A, (Tn, N) = np.exp(logA), B.shape
    post = np.empty((Tn, N))
    beta = np.exp(loge - loge.max())
    for t in range(Tn - 1, -1, -1):
        g = alphas[t] * beta
        tot = g.sum()
        post[t] = g / tot if tot > 0 else np.full(N, 1 / N)
        beta = A @ (B[t] * beta)
        tb = beta.sum()
        beta = beta / tb if tb > 0 else np.full(N, 1 / N)
    return post


def _plain_viterbi(logA, logs, loge, B):  # type: ignore[no-untyped-def]
    """The sparse Viterbi one frame at a time, as before ``Chain`` (predecessor lists)."""
    Tn, N = B.shape
    fin = np.isfinite(logA)
    K = max(int(fin.sum(axis=0).max()), 1)
    P, W = np.full((N, K), N, np.int64), np.full((N, K), -np.inf)
    for j in range(N):
        pj = np.flatnonzero(fin[:, j])
        P[j, : len(pj)], W[j, : len(pj)] = pj, logA[pj, j]
    psi, d, rows = np.empty((Tn, N), np.int64), np.full(N + 1, -np.inf), np.arange(N)
    d[:N] = logs + B[0]
    for t in range(1, Tn):
        cand = d[P] + W
        k = cand.argmax(axis=1)
        best = cand[rows, k]
        p = P[rows, k]
        p[best == -np.inf] = 0
        psi[t] = p
        d[:N] = best + B[t]
    path = np.empty(Tn, np.int64)
    path[-1] = int(np.argmax(d[:N] + loge))
    for t in range(Tn - 1, 0, -1):
        path[t - 1] = psi[t, path[t]]
    return path


def test_hsmm_recursions_equal_the_frame_by_frame_loops(model, tracks) -> None:  # type: ignore[no-untyped-def]
    """The chain's forward filter, smoother and Viterbi give the plain loops' numbers bit for bit
    on every fault-free sample log (both stages of the grasper gate, both decodings' emissions)
    and on emissions built to tie or to be impossible (rounded, all equal, blocks of -inf); the
    live filter stepped in uneven blocks gives the one-pass labels; ``predict_both_posterior``
    equals the separate decodings."""
    rng = np.random.default_rng(0)
    segs = [model.segmenter, model.segmenter.gate_.stage1]
    for tr in tracks:
        _, lls = model.segmenter.decoding_loglik(tr)
        for seg in segs:
            ch = seg._chain()
            logA, logs, loge, lab = seg._expanded()
            assert all(np.array_equal(a, b) for a, b in zip((ch.logA, ch.logs, ch.loge, ch.lab),
                                                            (logA, logs, loge, lab), strict=True))
            ll = lls[True] if seg is model.segmenter else seg.frame_loglik(tr)[1]
            blocked = ll.copy()
            blocked[:40, 2:] = -np.inf
            for v in (ll, np.round(ll), np.zeros_like(ll), rng.normal(size=ll.shape) * 50, blocked):
                B = ch.emissions(v)
                np.testing.assert_array_equal(B, np.exp(v[:, lab] - v.max(axis=1, keepdims=True)))
                alphas, labels = ch.forward(B, labels=True)
                ref_a, ref_l, onehot = _plain_forward(logA, logs, lab, B)
                assert np.array_equal(alphas, ref_a) and np.array_equal(labels, ref_l)
                np.testing.assert_array_equal(seg._posterior(v, True), ref_a @ onehot)
                post = _plain_smooth(logA, loge, ref_a, B)
                np.testing.assert_array_equal(ch.smooth(alphas, B), post)
                np.testing.assert_array_equal(seg._posterior(v, False), post @ onehot)
                assert np.array_equal(seg._viterbi(v), lab[_plain_viterbi(logA, logs, loge, v[:, lab])])
                filt = ForwardFilter(seg)
                cuts = np.sort(rng.choice(np.arange(1, len(v)), 5, replace=False))
                stepped = np.concatenate([filt.step(part) for part in np.split(v, cuts)] + [filt.step(v[:0])])
                assert np.array_equal(stepped, ref_l) and np.array_equal(seg._filter(v), ref_l)
        off, cau, p_off, p_cau = model.segmenter.predict_both_posterior(tr)
        assert np.array_equal(off, model.segmenter.predict(tr))
        assert np.array_equal(cau, model.segmenter.predict_causal(tr))
        np.testing.assert_array_equal(p_off, model.segmenter.posterior(tr, False))
        np.testing.assert_array_equal(p_cau, model.segmenter.posterior(tr, True))


def test_the_chain_is_rebuilt_when_the_fitted_chain_changes(model, tracks) -> None:  # type: ignore[no-untyped-def]
    """The memoised chain is the one of the segmenter's current transitions and floors: a new
    floor (``set_params``) or a new transition array gives a new chain, and its decoding."""
    seg = copy.deepcopy(model.segmenter)
    ch = seg._chain()
    assert seg._chain() is ch
    _, ll = seg.frame_loglik(tracks[0])
    seg.set_params(transition_floor=seg.transition_floor * 1e3)
    ch2 = seg._chain()
    assert ch2 is not ch and not np.array_equal(ch2.logA, ch.logA)
    assert np.array_equal(ch2.logA, seg._expanded()[0])
    fresh = copy.deepcopy(seg)
    fresh.__dict__.pop("_chain_memo")
    assert np.array_equal(seg._viterbi(ll), fresh._viterbi(ll))
    seg.trans_ = seg.trans_ * 2.0
    assert seg._chain() is not ch2


@pytest.mark.parametrize("n_per_label", [1, 3, 20])
def test_chain_recursions_equal_the_loops_on_long_chains(n_per_label) -> None:  # type: ignore[no-untyped-def]
    """The same equality on chains longer than numpy's pairwise-summation block (128 sub-states):
    10 labels of ``n_per_label`` sub-states, a random sparse transition matrix, peaked emissions."""
    from ctxlog.analysis.segment import Chain

    rng = np.random.default_rng(n_per_label)
    lab = np.repeat(np.arange(10), n_per_label)
    N = len(lab)
    A = rng.random((N, N)) * (rng.random((N, N)) < 0.1) + np.eye(N)
    with np.errstate(divide="ignore"):
        logA = np.log(A / A.sum(axis=1, keepdims=True))
        logs, loge = np.log(rng.random(N)), np.log(rng.random(N))
    ch = Chain(logA, logs, loge, lab, 10)
    ll = rng.normal(size=(300, 10)) * 20
    B = ch.emissions(ll)
    alphas, labels = ch.forward(B, labels=True)
    ref_a, ref_l, _ = _plain_forward(logA, logs, lab, B)
    assert np.array_equal(alphas, ref_a) and np.array_equal(labels, ref_l)
    np.testing.assert_array_equal(ch.smooth(alphas, B), _plain_smooth(logA, loge, ref_a, B))

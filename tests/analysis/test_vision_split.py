"""The video analysis shared between the vision worker and the caller equals the serial one,
wherever the split falls, when the worker does all of it, and when the worker dies."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis import vision as V
from ctxlog.analysis import worker as W
from ctxlog.log import LogReader

CAM = "/camera/endoscope"
MODES = [{"mode": "full"}, {"mode": "full", "stride": 3}, {"mode": "coarse"},
         {"mode": "coarse", "ssim_thresholds": (12.0, 0.05)}]


def _same(a: V.VideoAnalysis, b: V.VideoAnalysis) -> None:
    assert np.array_equal(a.frame_index, b.frame_index) and np.array_equal(a.t_ns, b.t_ns)
    assert np.array_equal(a.ssim, b.ssim) and np.array_equal(a.block, b.block, equal_nan=True)
    assert a.frames_total == b.frames_total and a.mode == b.mode
    assert (a.ssim_baseline is None) == (b.ssim_baseline is None)
    if a.ssim_baseline is not None:
        assert np.array_equal(a.ssim_baseline, b.ssim_baseline)


def _split_at(path: Path, starts: list[int], block: int, **kw: object) -> V.VideoAnalysis:
    """The caller's share from ``starts[0]`` on, then (stealing) from ``starts[1]``, ... up to the
    previous start; positions [0, starts[-1]) analysed on their own, as the worker does (``block``
    at a time); joined."""
    mode, stride = str(kw.get("mode", "full")), int(kw.get("stride", 1))  # type: ignore[call-overload]
    th = kw.get("ssim_thresholds")
    steals = iter(starts[1:])
    with LogReader(path) as r:
        src = V._FrameSource(r, CAM)
        plan = V._plan(src, mode, stride, 10.0, th, None)  # type: ignore[arg-type]
        c, floor, flag = plan

        def head() -> V._Part:
            return V._head(V._Frames(src, flag, None), c, floor, mode, th, V._blocks(0, starts[-1], block))  # type: ignore[arg-type]

        return V._analyse_parts(src, CAM, plan, mode, th, starts[0], head, None,  # type: ignore[arg-type]
                                lambda: next(steals, starts[-1]))


@pytest.mark.parametrize("kw", MODES, ids=lambda k: "-".join(f"{a}={b}" for a, b in k.items()))
@pytest.mark.parametrize("log", ["F3_jump", "S3_T2"])
def test_any_split_point_gives_the_serial_analysis(sample_logs: Path, log: str, kw: dict) -> None:  # type: ignore[type-arg]
    path = sample_logs / f"{log}.mcap"
    serial = V.analyse_video(str(path), CAM, **kw)
    with LogReader(path) as r:
        t = V._FrameSource(r, CAM).t
    n = len(range(0, len(t), int(kw.get("stride", 1)))) if kw["mode"] == "full" else len(V.track_frames(t, 10.0))
    for start in sorted({1, 2, 3, 5, 17, n // 2, n - 2, n - 1, n}):
        for block in (1, 4):
            _same(_split_at(path, [start], block, **kw), serial)
    for starts in ([n - 1, n - 3, n - 4, 9, 1], [n // 2, n // 4, n // 8], [n, n - 1]):  # repeated steals
        _same(_split_at(path, starts, 4, **kw), serial)


@pytest.mark.skipif(not W.can_fork_worker(), reason="the vision worker process needs Linux (fork)")
@pytest.mark.parametrize("wait", [False, True], ids=["caller-takes-half", "worker-does-all"])
def test_the_worker_job_gives_the_serial_analysis(sample_logs: Path, wait: bool) -> None:
    path = str(sample_logs / "S3_T2.mcap")
    kw = {"mode": "coarse", "ssim_thresholds": (12.0, 0.05)}
    serial = V.analyse_video(path, CAM, **kw)  # type: ignore[arg-type]
    job = V.VideoJob(path, CAM, **kw)  # type: ignore[arg-type]
    assert job.split is not None
    claims, jid = job.split.claims, job.split.job
    if wait:  # the worker claims every position before the caller asks
        deadline = time.monotonic() + 60
        while claims.worker_next(jid) < len(V.track_frames(serial.t_ns, 10.0)) and time.monotonic() < deadline:
            time.sleep(0.01)
    va = job.result()
    _same(va, serial)
    assert job.worker_positions is not None and job.worker_positions > 0
    assert job.split is None


@pytest.mark.skipif(not W.can_fork_worker(), reason="the vision worker process needs Linux (fork)")
def test_a_worker_that_dies_mid_job_is_replaced_by_the_caller(sample_logs: Path) -> None:
    path = str(sample_logs / "F3_jump.mcap")
    serial = V.analyse_video(path, CAM, mode="full")
    W.run_in_worker(os.getpid).result()  # the worker is up
    pid = next(iter(W._POOL._processes))  # type: ignore[union-attr]
    job = V.VideoJob(path, CAM, mode="full")
    os.kill(pid, signal.SIGKILL)
    va = job.result()
    _same(va, serial)
    assert job.worker_positions is None  # nothing came back from the worker
    # the next job forks a new worker (which may start too late to take a share: the caller
    # steals what the worker has not reached)
    job = V.VideoJob(path, CAM, mode="full")
    _same(job.result(), serial)
    assert W.run_in_worker(os.getpid).result() not in (pid, os.getpid())


def test_claims_split_the_rest_in_half() -> None:
    claims = W.Claims(multiprocessing.get_context("fork" if W.can_fork_worker() else "spawn"))
    job = claims.start(100)
    assert claims.claim(job, 4) == (0, 4) and claims.claim(job, 4) == (4, 8)
    start = claims.take_tail(job, worker_lead=6)  # 92 left, plus 6 in flight: the caller takes 49
    assert start == 51
    assert claims.claim(job, 40) == (8, 48) and claims.claim(job, 40) == (48, 51)
    assert claims.claim(job, 4) is None
    assert claims.take_tail(job) == 51  # nothing left to take
    old, job2 = job, claims.start(10)
    assert claims.claim(old, 4) is None  # a superseded job gets nothing
    assert claims.take_tail(job2, min_items=6) == 10  # half of 10 is below min_items: the worker keeps it
    assert claims.claim(job2, 20) == (0, 10)


@pytest.mark.skipif(not W.can_fork_worker(), reason="the vision worker process needs Linux (fork)")
def test_an_error_before_the_split_frees_the_slot_and_stops_the_worker(sample_logs: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    path = str(sample_logs / "F3_jump.mcap")
    job = V.VideoJob(path, CAM, mode="full")
    split = job.split
    assert split is not None

    def broken(*a, **k):  # type: ignore[no-untyped-def]
        raise OSError("frame 0 unreadable")

    monkeypatch.setattr(V, "_plan", broken)
    with pytest.raises(OSError, match="frame 0 unreadable"):
        job.result()
    assert W._SPLIT_LOCK.acquire(blocking=False)  # the slot is free again
    W._SPLIT_LOCK.release()
    assert split.claims.take_tail(split.job) == split.claims.worker_next(split.job)  # the worker was stopped


@pytest.mark.skipif(not W.can_fork_worker(), reason="the vision worker process needs Linux (fork)")
def test_a_worker_that_stops_answering_is_replaced(sample_logs: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    path = str(sample_logs / "F3_jump.mcap")
    serial = V.analyse_video(path, CAM, mode="full")
    W.run_in_worker(os.getpid).result()
    pid = next(iter(W._POOL._processes))  # type: ignore[union-attr]
    monkeypatch.setattr(V, "WORKER_WAIT_MIN_S", 0.5)
    monkeypatch.setattr(V, "WORKER_WAIT_FACTOR", 0.0)
    job = V.VideoJob(path, CAM, mode="full")
    assert job.split is not None
    deadline = time.monotonic() + 30
    while job.split.claims.worker_next(job.split.job) < 8 and time.monotonic() < deadline:
        time.sleep(0.001)  # until the worker holds a share
    os.kill(pid, signal.SIGSTOP)  # alive, holding its share, never answering
    try:
        va = job.result()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    _same(va, serial)
    assert job.worker_positions is None
    for _ in range(50):  # the stuck worker was terminated
        try:
            os.kill(pid, 0)
            with open(f"/proc/{pid}/status") as f:
                if "\nState:\tZ" in f.read():
                    break
        except (ProcessLookupError, FileNotFoundError):
            break
        time.sleep(0.1)
    else:
        raise AssertionError("the stuck worker is still running")
    assert W.run_in_worker(os.getpid).result() not in (pid, os.getpid())

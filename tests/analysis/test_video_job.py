"""The video analysis gives one result however it is run: on a thread beside the caller
(``VideoJob``), with one or two decoding threads, in batches of any size; a cancelled job stops
and lets go of the log; a damaged video raises the reader's error through the job."""

from __future__ import annotations

import threading
from concurrent.futures import CancelledError
from pathlib import Path

import cv2
import numpy as np
import pytest

from ctxlog.analysis import annotate_log
from ctxlog.analysis import vision as V
from ctxlog.analysis.vision import plan
from ctxlog.log import LogWriter, Topic
from ctxlog.log.errors import DamagedChunkError
from tests.damaged.mutate import chunks, flip

CAM = Topic.camera("endoscope")
MODES = [{"mode": "full"}, {"mode": "full", "stride": 3}, {"mode": "coarse"},
         {"mode": "coarse", "ssim_thresholds": (12.0, 0.05)}, {"mode": "coarse", "ssim_thresholds": (2.0, 0.01)}]
T0 = 1_767_225_600_000_000_000


def _same(a: V.VideoAnalysis, b: V.VideoAnalysis) -> None:
    assert np.array_equal(a.frame_index, b.frame_index) and np.array_equal(a.t_ns, b.t_ns)
    assert np.array_equal(a.ssim, b.ssim) and np.array_equal(a.block, b.block, equal_nan=True)
    assert a.frames_total == b.frames_total and a.mode == b.mode
    assert (a.ssim_baseline is None) == (b.ssim_baseline is None)
    if a.ssim_baseline is not None:
        assert np.array_equal(a.ssim_baseline, b.ssim_baseline)


def _video_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith(("ctxlog-video", "ctxlog-decode"))]


@pytest.mark.parametrize("kw", MODES, ids=lambda k: "-".join(f"{a}={b}" for a, b in k.items()))
@pytest.mark.parametrize("log", ["F3_jump", "S3_T2"])
def test_threaded_job_and_any_batch_size_give_the_serial_analysis(sample_logs: Path, log: str,
                                                                  kw: dict, monkeypatch) -> None:  # type: ignore[no-untyped-def,type-arg]
    path = str(sample_logs / f"{log}.mcap")
    serial = V.analyse_video(path, CAM, threads=1, **kw)
    assert len(serial.t_ns) > 10 and serial.block[:, 2].any()  # the block is seen: the track is real
    _same(V.analyse_video(path, CAM, threads=2, **kw), serial)
    _same(V.VideoJob(path, CAM, **kw).result(), serial)
    # the first pass's keep / drop and early-refinement decisions change the work, never the result
    for batch in (1, 3, 17):
        monkeypatch.setattr(plan, "BATCH", batch)
        _same(V.analyse_video(path, CAM, threads=1, **kw), serial)


def test_coarse_mode_analyses_fewer_frames_with_the_same_track(sample_logs: Path) -> None:
    path = str(sample_logs / "F1_grasper_open.mcap")
    full = V.VideoJob(path, CAM, mode="full").result()
    coarse = V.VideoJob(path, CAM, mode="coarse", ssim_thresholds=(12.0, 0.05)).result()
    assert len(coarse.t_ns) < len(full.t_ns) == full.frames_total
    assert np.array_equal(V.resample_track(full), V.resample_track(coarse))
    assert np.array_equal(full.block[coarse.frame_index], coarse.block)


def _long_video(path: Path, n: int) -> None:
    rng = np.random.default_rng(3)
    with LogWriter(path) as w:
        for i in range(n):
            img = rng.integers(60, 120, (240, 320, 3), dtype=np.uint8)
            x = 10 + (i % 280)
            cv2.rectangle(img, (x, 100), (x + 24, 124), (20, 20, 220), -1)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
            assert ok
            w.add_frame(CAM, T0 + int(i * 1e9 / 30), buf.tobytes(), frame_id="endoscope")


def test_a_cancelled_job_stops_and_lets_go_of_the_log(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    log = tmp_path / "long.mcap"
    _long_video(log, 1500)
    decoded: list[int] = []
    started = threading.Event()
    real = V.frames.DecodedFrames.decode

    def counting(self, idx):  # type: ignore[no-untyped-def]
        started.set()
        real(self, idx)
        decoded.extend(idx)

    monkeypatch.setattr(V.frames.DecodedFrames, "decode", counting)
    monkeypatch.setattr(plan, "BATCH", 8)
    job = V.VideoJob(str(log), CAM, mode="full", threads=1)
    assert started.wait(60)
    job.cancel()
    assert job.future.done() and not _video_threads()
    with pytest.raises(CancelledError, match=r"long\.mcap: /camera/endoscope: video analysis cancelled"):
        job.result()
    assert 0 < len(decoded) < 1500  # it stopped part way
    log.unlink()  # nothing holds the file



def test_cancelling_a_finished_job_keeps_its_result(sample_logs: Path) -> None:
    job = V.VideoJob(str(sample_logs / "F3_jump.mcap"), CAM)
    va = job.result()
    job.cancel()
    assert job.result() is va


def test_a_bad_mode_fails_before_any_thread_starts(sample_logs: Path) -> None:
    with pytest.raises(ValueError, match="'full' or 'coarse', got 'fine'"):
        V.VideoJob(str(sample_logs / "F3_jump.mcap"), CAM, mode="fine")
    assert not _video_threads()


def test_a_damaged_video_raises_the_readers_error_through_the_job(sample_logs: Path, model, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    src = sample_logs / "F3_jump.mcap"
    c = next(c for c in chunks(src) if CAM in c.topics)
    bad = flip(src, tmp_path / "bad.mcap", c.data_at + c.data_len // 2)
    with pytest.raises(DamagedChunkError, match=rf"bad\.mcap: damaged chunk at byte offset {c.offset}"):
        V.VideoJob(str(bad), CAM).result()
    out = tmp_path / "out.mcap"
    with pytest.raises(DamagedChunkError, match=r"bad\.mcap: damaged chunk"):
        annotate_log(bad, out, model)
    assert not out.exists() and not list(tmp_path.glob("out.mcap*"))  # no output, no .part
    assert not _video_threads()


def _job_in_child(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    va = V.VideoJob(path, CAM, mode="coarse", ssim_thresholds=(12.0, 0.05)).result()
    return va.frame_index, va.ssim, va.block  # type: ignore[return-value]


def test_a_job_inside_a_process_pool_worker_gives_the_same_analysis(sample_logs: Path) -> None:
    """Audit and campaign workers are forked pool processes: the job's threads work there too."""
    from concurrent.futures import ProcessPoolExecutor

    path = str(sample_logs / "S3_T2.mcap")
    here = V.analyse_video(path, CAM, mode="coarse", ssim_thresholds=(12.0, 0.05))
    with ProcessPoolExecutor(1) as ex:
        idx, ss, block = ex.submit(_job_in_child, path).result(timeout=300)
    assert np.array_equal(idx, here.frame_index) and np.array_equal(ss, here.ssim)
    assert np.array_equal(block, here.block, equal_nan=True)

"""Fits side by side on threads: the same model and scores as one fit at a time."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ctxlog.analysis import learn
from ctxlog.analysis.features import labels_of, load_track
from ctxlog.analysis.loso import loso
from ctxlog.analysis.segment import make_segmenter, segment_overlap
from ctxlog.analysis.threads import map_threads, resolve_workers, run_beside
from ctxlog.errors import InputError


def test_map_threads_keeps_the_order_and_runs_side_by_side() -> None:
    seen: set[str] = set()
    finished: list[int] = []

    def slow(x: int) -> int:
        seen.add(threading.current_thread().name)
        time.sleep(0.05 * (4 - x))  # the first items end last
        finished.append(x)
        return x * x

    done: list[tuple[int, int]] = []

    def on_done(k: int, n: int) -> None:
        assert set(range(k)) <= set(finished)  # the first k items have returned
        assert threading.current_thread() is threading.main_thread()
        done.append((k, n))

    assert map_threads(slow, [0, 1, 2, 3], workers=2, on_done=on_done) == [0, 1, 4, 9]
    assert finished != [0, 1, 2, 3]  # they did end out of order
    assert done == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert len(seen) == 2 and all(n.startswith("ctxlog-fit") for n in seen)
    # one worker: in the calling thread
    seen.clear()
    assert map_threads(slow, [3, 2], workers=1) == [9, 4]
    assert seen == {threading.current_thread().name}


def test_map_threads_stops_at_the_first_error() -> None:
    started: list[int] = []

    def fit(x: int) -> int:
        started.append(x)
        if x == 1:
            time.sleep(0.05)
            raise ValueError("fold 1 has no labels")
        if x == 2:
            raise ValueError("fold 2 too")
        time.sleep(0.3)
        return x

    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="fold 1"):  # the earliest item that failed
        map_threads(fit, list(range(8)), workers=2)
    # item 0 runs to its end; nothing starts after item 1 failed
    assert sorted(started) == [0, 1] and time.perf_counter() - t0 < 1.0


def test_run_beside() -> None:
    names: list[str] = []
    got = run_beside(lambda: names.append(threading.current_thread().name) or "side",
                     lambda: names.append(threading.current_thread().name) or "main", workers=2)
    assert got == ("side", "main")
    assert sorted(n.startswith("ctxlog-fit") for n in names) == [False, True]
    with pytest.raises(KeyError):
        run_beside(lambda: {}["x"], lambda: 1, workers=2)


def test_resolve_workers() -> None:
    assert resolve_workers(3) == 3
    assert resolve_workers(0) == resolve_workers(None) >= 1
    with pytest.raises(ValueError, match=">= 1"):
        resolve_workers(-2)


def test_one_per_cpu_counts_the_cpus_this_process_may_use(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from ctxlog.audit.runner import Audit

    monkeypatch.setenv("LOKY_MAX_CPU_COUNT", "1")  # as a cgroup quota of one CPU caps it
    assert resolve_workers(None) == resolve_workers(0) == 1
    assert Audit(tmp_path, tmp_path / "m.json", tmp_path / "out").workers == 1  # the audit's processes too
    assert Audit(tmp_path, tmp_path / "m.json", tmp_path / "out", workers=3).workers == 3
    monkeypatch.setenv("LOKY_MAX_CPU_COUNT", "1.5")
    with pytest.raises(InputError, match=r"LOKY_MAX_CPU_COUNT='1\.5': expected a whole number of CPUs"):
        resolve_workers(None)


def _model_doc(path: Path) -> dict:  # type: ignore[type-arg]
    doc = json.loads(path.read_text())
    doc["provenance"].pop("created_utc")
    return doc


def test_learn_on_threads_gives_the_serial_model(fault_free_logs: list[Path], tmp_path: Path) -> None:
    # one log of each of three subjects: leave-one-subject-out calibration, boosted trees, the gate
    logs = [p for p in fault_free_logs if p.stem.endswith("_T1")][:3]
    assert len({p.stem.split("_T")[0] for p in logs}) == 3
    msgs: list[str] = []
    serial = learn(logs, vision=False, workers=1)
    serial.save(tmp_path / "serial.json")
    learn(logs, vision=False, workers=2, on_progress=msgs.append).save(tmp_path / "threads.json")
    assert _model_doc(tmp_path / "serial.json") == _model_doc(tmp_path / "threads.json")
    # 3 calibration training sets x (monitor + every-signal segmenter) + the final one; 3 logs scored
    assert sum("fitted" in m for m in msgs) == 7 and sum(m.endswith("scored") for m in msgs) == 3
    # the calibration scored each log with the monitor's segmenter fitted on the other subjects
    tracks = [load_track(p) for p in logs]
    params = serial.segmenter.get_params()
    want = []
    for i, held in enumerate(tracks):
        train = [t for j, t in enumerate(tracks) if j != i]
        seg = make_segmenter("hmm", **params).fit(train, labels_of(train))
        want.append(segment_overlap(seg.predict(held), held.labels))
    assert serial.calibration.loo_overlap == pytest.approx(float(np.mean(want)), abs=1e-12)


def test_loso_on_threads_gives_the_serial_scores(tracks) -> None:  # type: ignore[no-untyped-def]
    subset = [t for t in tracks if t.subject in {"1", "2", "3"}]
    params = {"exclude": ["grasper"]}  # the Gaussian emissions: quick; the trees are in the learn test
    one, two = loso(subset, "hmm", params, workers=1), loso(subset, "hmm", params, workers=2)
    assert one["logs"] == two["logs"] and [r["subject"] for r in two["logs"]] == sorted(t.subject for t in subset)

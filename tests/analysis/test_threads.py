"""Fits side by side on threads: the same model and scores as one fit at a time."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from ctxlog.analysis import learn
from ctxlog.analysis.loso import loso
from ctxlog.analysis.threads import map_threads, resolve_workers


def test_map_threads_keeps_the_order_and_runs_side_by_side() -> None:
    seen: set[str] = set()

    def slow(x: int) -> int:
        seen.add(threading.current_thread().name)
        time.sleep(0.05 * (4 - x))  # the first items end last
        return x * x

    done: list[tuple[int, int]] = []
    assert map_threads(slow, [0, 1, 2, 3], workers=2, on_done=lambda d, n: done.append((d, n))) == [0, 1, 4, 9]
    assert done == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert len(seen) == 2 and all(n.startswith("ctxlog-fit") for n in seen)
    # one job: in the calling thread
    seen.clear()
    assert map_threads(slow, [3, 2], workers=1) == [9, 4]
    assert seen == {threading.current_thread().name}


def test_map_threads_raises_the_first_error_and_starts_no_more() -> None:
    started: list[int] = []

    def fit(x: int) -> int:
        started.append(x)
        if x == 1:
            raise ValueError("fold 1 has no labels")
        time.sleep(0.2)
        return x

    with pytest.raises(ValueError, match="fold 1"):
        map_threads(fit, list(range(8)), workers=2)
    assert len(started) < 8  # the calls not yet started were cancelled


def test_resolve_workers() -> None:
    assert resolve_workers(3) == 3
    assert resolve_workers(0) == resolve_workers(None) >= 1
    with pytest.raises(ValueError, match=">= 1"):
        resolve_workers(-2)


def _model_doc(path: Path) -> dict:  # type: ignore[type-arg]
    doc = json.loads(path.read_text())
    doc["provenance"].pop("created_utc")
    return doc


def test_learn_on_threads_gives_the_serial_model(fault_free_logs: list[Path], tmp_path: Path) -> None:
    # one log of each of three subjects: leave-one-subject-out calibration, boosted trees, the gate
    logs = [p for p in fault_free_logs if p.stem.endswith("_T1")][:3]
    assert len({p.stem.split("_T")[0] for p in logs}) == 3
    msgs: list[str] = []
    learn(logs, vision=False, workers=1).save(tmp_path / "serial.json")
    learn(logs, vision=False, workers=2, on_progress=msgs.append).save(tmp_path / "threads.json")
    assert _model_doc(tmp_path / "serial.json") == _model_doc(tmp_path / "threads.json")
    # 3 calibration training sets x (monitor + every-signal segmenter) + the final one; 3 logs scored
    assert sum("fitted" in m for m in msgs) == 7 and sum(m.endswith("scored") for m in msgs) == 3


def test_loso_on_threads_gives_the_serial_scores(tracks) -> None:  # type: ignore[no-untyped-def]
    subset = [t for t in tracks if t.subject in {"1", "2", "3"}]
    params = {"emission": "boosted", "grasper_gate": True, "relative": True}
    one, two = loso(subset, "hmm", params, workers=1), loso(subset, "hmm", params, workers=2)
    assert one["logs"] == two["logs"] and [r["subject"] for r in two["logs"]] == sorted(t.subject for t in subset)

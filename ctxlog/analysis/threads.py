"""Independent fits side by side, on threads.

``learn``'s calibration and ``python -m ctxlog.analysis.loso`` fit one segmenter per training
set (per held-out subject); those fits share nothing. scikit-learn's tree builders and numpy's
kernels release the GIL, so fits on separate threads use the machine's cores (two
gradient-boosting fits on 2 vCPUs: 1.66x faster than one after the other, bench in
docs/analysis.md). Every fit is deterministic (fixed seeds, no global random state, no state
shared between estimators), so the results equal a serial run's bit for bit, whatever order the
threads finish in; ``tests/analysis/test_threads.py`` checks that on a learned model.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")


def cpu_count() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def resolve_workers(workers: int | None) -> int:
    """``workers`` threads; None or 0: one per CPU (:func:`cpu_count`).

    Raises:
        ValueError: a negative ``workers``.
    """
    if workers is None or workers == 0:
        return cpu_count()
    if workers < 0:
        raise ValueError(f"workers: expected a number of threads >= 1 (0 = one per CPU), got {workers}")
    return int(workers)


def map_threads(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None,
             on_done: Callable[[int, int], None] | None = None) -> list[R]:
    """``[fn(x) for x in items]``, up to ``workers`` calls at a time (see :func:`resolve_workers`).

    The results are in the order of ``items``. ``on_done(done, total)`` is called in the
    calling thread as results arrive in that order. The first exception is raised once the
    calls already running have ended; calls not yet started are cancelled.
    """
    n = min(resolve_workers(workers), len(items))
    if n <= 1:
        out = []
        for i, x in enumerate(items):
            out.append(fn(x))
            if on_done:
                on_done(i + 1, len(items))
        return out
    ex = ThreadPoolExecutor(n, thread_name_prefix="ctxlog-fit")
    try:
        futs = [ex.submit(fn, x) for x in items]
        res = []
        for i, f in enumerate(futs):
            res.append(f.result())
            if on_done:
                on_done(i + 1, len(items))
        return res
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


__all__ = ["cpu_count", "map_threads", "resolve_workers"]

"""Independent fits side by side, on threads.

``learn``'s calibration, ``python -m ctxlog.analysis.loso``, the evaluation's segmentation
folds and ``evaluate --errors`` fit one segmenter per training set (per held-out subject);
those fits share nothing. scikit-learn's tree builders and numpy's kernels release the GIL, so
fits on separate threads use the machine's cores (``bench/learn.py``: ``learn`` on the 10
sample logs 1.43-1.69x faster on 2 vCPUs). Every fit is deterministic (fixed seeds, no global random
state, no state shared between estimators), so the results equal a serial run's bit for bit,
whatever order the threads finish in; ``tests/analysis/test_threads.py`` checks that on
learned models.

The callbacks run in the calling thread. On an error or Ctrl-C the calls not yet started are
cancelled at once and the error reaches the caller; a fit already running cannot be stopped
from outside and ends on its own thread (the interpreter waits for it before it exits).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed, wait
from typing import TypeVar

from ..errors import InputError

T = TypeVar("T")
R = TypeVar("R")
A = TypeVar("A")
B = TypeVar("B")


def cpu_count() -> int:
    """CPUs this process may use: the fewest of the machine's, its affinity mask's and its cgroup
    CPU quota's (a container's ``--cpus``), capped by ``LOKY_MAX_CPU_COUNT`` where set, as joblib
    counts them (imported here: scikit-learn imports it with every fit in any case).

    Raises:
        InputError: ``LOKY_MAX_CPU_COUNT`` is not a whole number.
    """
    from joblib import cpu_count as joblib_cpu_count

    try:
        return max(1, int(joblib_cpu_count()))
    except ValueError:
        raise InputError(f"LOKY_MAX_CPU_COUNT={os.environ.get('LOKY_MAX_CPU_COUNT')!r}: expected a whole number "
                         "of CPUs (it caps the threads and processes started one per CPU)") from None


def resolve_workers(workers: int | None) -> int:
    """``workers`` threads; None or 0: one per CPU (:func:`cpu_count`).

    Raises:
        ValueError: a negative ``workers``.
    """
    if workers is None or workers == 0:
        return cpu_count()
    if workers < 0:
        raise ValueError(f"expected a number of threads >= 1 (0 = one per CPU), got {workers}")
    return int(workers)


def map_threads(fn: Callable[[T], R], items: Sequence[T], workers: int | None = None,
                on_done: Callable[[int, int], None] | None = None) -> list[R]:
    """``[fn(x) for x in items]``, up to ``workers`` calls at a time (see :func:`resolve_workers`).

    The results are in the order of ``items``; ``on_done(k, total)`` is called in the calling
    thread once the first ``k`` items' calls have returned. When a call raises, the calls not
    yet started are cancelled and, once the running ones have ended, the error of the earliest
    item that failed is raised.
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
    stop = threading.Event()

    def call(x: T) -> R:
        if stop.is_set():  # a call failed: start nothing more
            raise _Skipped
        try:
            return fn(x)
        except BaseException:
            stop.set()  # here, before this thread takes the next item
            raise

    futs = {ex.submit(call, x): i for i, x in enumerate(items)}
    res: dict[int, R] = {}
    reported = 0
    try:
        for f in as_completed(futs):
            if f.exception() is not None:
                stop.set()
                ex.shutdown(wait=False, cancel_futures=True)
                # the running calls end on their own (a cancelled future never counts as done)
                wait([g for g in futs if not g.cancelled()])
                errors = {i: g.exception() for g, i in futs.items() if not g.cancelled()}
                raise next(e for _, e in sorted(errors.items()) if e is not None and not isinstance(e, _Skipped))
            res[futs[f]] = f.result()
            while reported in res:
                reported += 1
                if on_done:
                    on_done(reported, len(items))
        return [res[i] for i in range(len(items))]
    finally:  # on Ctrl-C too: nothing more starts, and the caller does not wait
        stop.set()
        ex.shutdown(wait=False, cancel_futures=True)


def run_beside(side: Callable[[], A], main: Callable[[], B], workers: int | None = None) -> tuple[A, B]:
    """``(side(), main())`` with ``side`` on a thread of its own while ``main`` runs in the
    calling thread (so Ctrl-C reaches ``main``'s own work); one after the other when
    ``workers`` resolves to 1."""
    if resolve_workers(workers) == 1:
        return side(), main()
    ex = ThreadPoolExecutor(1, thread_name_prefix="ctxlog-fit")
    try:
        fut = ex.submit(side)
        b = main()
        return fut.result(), b
    finally:  # on an error in main or Ctrl-C, a side call not yet started is cancelled
        ex.shutdown(wait=False, cancel_futures=True)


class _Skipped(Exception):
    """A call skipped because an earlier one failed (never raised to the caller)."""


__all__ = ["cpu_count", "map_threads", "resolve_workers", "run_beside"]

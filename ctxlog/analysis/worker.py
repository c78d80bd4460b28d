"""The vision worker process, and the claim counter it shares with the caller.

``annotate`` analyses a log's video in one worker process beside the kinematic pipeline. The
worker is forked once (it starts in milliseconds with numpy, OpenCV and ctxlog already
imported; spawn / forkserver would re-import them, ~0.3 s) and kept for later calls. It leaves
as soon as the process that forked it is gone, even when that process ends with ``os._exit``.

:class:`Claims` splits a job between the worker and the caller without a round trip: the worker
claims the job's items from the front, a block at a time; the caller, once its own work is
done, takes half of what is left from the back (:meth:`Claims.take_tail`). Both then finish at
about the same time, whatever the machine's load, and the result does not depend on where the
split fell (the callers make sure of that).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any, NamedTuple, TypeVar

T = TypeVar("T")

_POOL: ProcessPoolExecutor | None = None
_CLAIMS: Claims | None = None  # the pool's claim counter (in the worker: the inherited one)
_POOL_LOCK = threading.Lock()
_SPLIT_LOCK = threading.Lock()  # one split job at a time per process (the counter is shared)


class Claims:
    """A job's items ``0 .. n - 1`` shared between the worker (from the front) and the caller
    (from the back): a lock and three int64 in shared memory (job id, next item of the worker,
    first item of the caller). Created before the worker is forked, which inherits it."""

    # how long the caller waits for the lock: a worker killed while holding it (SIGKILL, OOM)
    # would otherwise block the caller for good; on a timeout the caller takes nothing
    CALLER_LOCK_TIMEOUT_S = 5.0

    def __init__(self, ctx: Any) -> None:
        self._lock = ctx.Lock()
        self._a = ctx.RawArray("q", 3)

    def start(self, n: int) -> int:
        """A new job of ``n`` items; returns its id (the worker ignores claims of other ids)."""
        with self._lock:
            self._a[0] += 1
            self._a[1], self._a[2] = 0, int(n)
            return int(self._a[0])

    def claim(self, job: int, block: int) -> tuple[int, int] | None:
        """Worker side: the next ``block`` items ``[a, b)``, or None once the job is done (or
        superseded)."""
        with self._lock:
            if self._a[0] != job:
                return None
            a = int(self._a[1])
            b = min(a + block, int(self._a[2]))
            if a >= b:
                return None
            self._a[1] = b
            return a, b

    def take_tail(self, job: int, min_items: int = 1, worker_lead: int = 0) -> int:
        """Caller side: take half of the worker's remaining work, counting ``worker_lead`` items
        it has still to do besides those it has not claimed (its block in flight, the hand-over),
        when that half is at least ``min_items``; returns the first item the caller processes
        (``n``: none; -1: the lock could not be had, the worker is presumed dead). The worker
        stops there."""
        with self._caller_lock() as held:
            if not held:
                return -1  # the worker holds the lock and does not let go: treat it as dead
            a, lim = int(self._a[1]), int(self._a[2])
            if self._a[0] != job:
                return lim
            take = min(lim - a, (lim - a + worker_lead) // 2)
            if take < min_items:
                return lim
            self._a[2] = lim - take
            return lim - take

    def stop(self, job: int) -> None:
        """Caller side: the worker claims nothing more of ``job`` (an abandoned job)."""
        with self._caller_lock() as held:
            if held and self._a[0] == job:
                self._a[2] = self._a[1]

    @contextmanager
    def _caller_lock(self) -> Iterator[bool]:
        """The lock on the caller's side: held (True), or not had within CALLER_LOCK_TIMEOUT_S."""
        held = self._lock.acquire(timeout=self.CALLER_LOCK_TIMEOUT_S)
        try:
            yield held
        finally:
            if held:
                self._lock.release()

    def worker_next(self, job: int) -> int:
        """How far the worker has claimed (for diagnostics and tests)."""
        with self._lock:
            return int(self._a[1]) if self._a[0] == job else -1


def can_fork_worker() -> bool:
    """True where the vision worker process is used: Linux, and only from a top-level process
    (inside a worker of a process pool, e.g. an evaluate campaign's, the cores are already busy
    and such workers leave with ``os._exit``, without shutting pools down)."""
    return sys.platform.startswith("linux") and multiprocessing.parent_process() is None


def _init_worker(parent: int, claims: Claims) -> None:
    """Worker initializer: keep the inherited claim counter, and leave as soon as the process
    that forked this one is gone."""
    global _CLAIMS
    _CLAIMS = claims

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(0)

    threading.Thread(target=watch, name="ctxlog-vision-parent-watch", daemon=True).start()


def _worker_pool() -> tuple[ProcessPoolExecutor, Claims]:
    """The worker pool and its claim counter (created together, returned together)."""
    global _POOL, _CLAIMS
    with _POOL_LOCK:
        if _POOL is None or _CLAIMS is None:
            ctx = multiprocessing.get_context("fork")
            _CLAIMS = Claims(ctx)
            _POOL = ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_worker,
                                        initargs=(os.getpid(), _CLAIMS))
        return _POOL, _CLAIMS


def worker_claims() -> Claims | None:
    """Inside the worker: the claim counter shared with the process that forked it."""
    return _CLAIMS


def reset_worker_pool(broken: ProcessPoolExecutor | None = None, *, terminate: bool = False) -> None:
    """Forget the worker process (after it died); the next call forks a new one. ``broken``:
    only if that is still the current pool (another thread may have replaced it already).
    ``terminate``: kill its process too (a worker that stopped answering)."""
    global _POOL
    with _POOL_LOCK:
        if broken is not None and _POOL is not broken:
            return
        pool, _POOL = _POOL, None
    if pool is not None:
        if terminate:
            for p in list(getattr(pool, "_processes", {}).values()):  # the executor has no public kill
                p.terminate()
        pool.shutdown(wait=False, cancel_futures=True)


def run_in_worker(fn: Callable[..., T], *args: Any, **kw: Any) -> Future[T]:
    """``fn(*args, **kw)`` in the vision worker process (a module-level function; arguments and
    result are pickled); the result comes back as a Future. Falls back to a finished Future
    computed here when no worker can run."""
    if can_fork_worker():
        pool, _ = _worker_pool()
        try:
            return pool.submit(fn, *args, **kw)
        except (RuntimeError, OSError):  # broken / shut-down pool: start afresh next time, run here
            reset_worker_pool(pool)
    f: Future[T] = Future()
    f.set_result(fn(*args, **kw))
    return f


class Split(NamedTuple):
    """A job shared with the worker (:func:`start_split`)."""

    future: Future[Any]
    claims: Claims
    job: int
    pool: ProcessPoolExecutor


def start_split(fn: Callable[..., Any], n: int, *args: Any, **kw: Any) -> Split | None:
    """Submit ``fn(*args, job=<id>, **kw)`` to the worker as a job of ``n`` items shared through
    :class:`Claims`; returns the :class:`Split`, or None where no worker can run or another
    split job of this process is in flight (then the caller does it all itself).
    :func:`end_split` must follow."""
    if not can_fork_worker() or not _SPLIT_LOCK.acquire(blocking=False):
        return None
    pool, claims = _worker_pool()
    try:
        job = claims.start(n)
        return Split(pool.submit(fn, *args, job=job, **kw), claims, job, pool)
    except (RuntimeError, OSError):
        _SPLIT_LOCK.release()
        reset_worker_pool(pool)
        return None


def end_split() -> None:
    """Release the split-job slot taken by :func:`start_split`."""
    _SPLIT_LOCK.release()


def _after_fork_in_child() -> None:
    # a lock another thread held at the fork stays held in the child for good: start afresh
    global _POOL_LOCK, _SPLIT_LOCK, _POOL
    _POOL_LOCK, _SPLIT_LOCK, _POOL = threading.Lock(), threading.Lock(), None


if hasattr(os, "register_at_fork"):  # Unix only
    os.register_at_fork(after_in_child=_after_fork_in_child)


__all__ = ["Claims", "Split", "can_fork_worker", "end_split", "reset_worker_pool", "run_in_worker", "start_split",
           "worker_claims"]

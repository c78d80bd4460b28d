"""The small LRU map behind the reader's and the model's caches."""

from __future__ import annotations

import os
import signal
import sys

import pytest

from ctxlog.log.lru import LRU


def test_least_recently_used_goes_first() -> None:
    c: LRU[str, int] = LRU(2)
    c.put("a", 1)
    c.put("b", 2)
    assert c.get("a") == 1  # "b" is now the oldest
    c.put("c", 3)
    assert (c.get("a"), c.get("b"), c.get("c"), len(c)) == (1, None, 3, 2)


@pytest.mark.skipif(not hasattr(os, "fork") or not sys.platform.startswith("linux"), reason="needs fork")
def test_a_forked_child_gets_a_free_lock() -> None:
    c: LRU[str, int] = LRU(2)
    c.put("a", 1)
    c._lock.acquire()  # as if another thread held it at the fork
    try:
        pid = os.fork()
        if pid == 0:  # the child: the lock must not be held (SIGALRM ends a child that would hang)
            signal.alarm(5)
            os._exit(0 if c.get("a") == 1 else 1)
        _, status = os.waitpid(pid, 0)
    finally:
        c._lock.release()
    assert os.waitstatus_to_exitcode(status) == 0

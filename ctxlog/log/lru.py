"""A small least-recently-used map, shared by the reader's caches and the model's JSON cache."""

from __future__ import annotations

import os
import threading
import weakref
from collections import OrderedDict
from collections.abc import Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

_ALL: weakref.WeakSet[LRU] = weakref.WeakSet()  # type: ignore[type-arg]


class LRU(Generic[K, V]):
    """At most ``size`` entries, the least recently used dropped first. Safe across threads, and
    across ``fork``: a forked child gets fresh locks (a lock held by another thread at the fork
    would otherwise stay held in the child for good)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._d: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()
        _ALL.add(self)

    def get(self, key: K) -> V | None:
        with self._lock:
            value = self._d.get(key)
            if value is not None:
                self._d.move_to_end(key)
            return value

    def put(self, key: K, value: V) -> None:
        with self._lock:
            self._d[key] = value
            self._d.move_to_end(key)
            while len(self._d) > self.size:
                self._d.popitem(last=False)

    def __len__(self) -> int:
        return len(self._d)


def _after_fork_in_child() -> None:
    for cache in list(_ALL):
        cache._lock = threading.Lock()


if hasattr(os, "register_at_fork"):  # Unix only
    os.register_at_fork(after_in_child=_after_fork_in_child)


__all__ = ["LRU"]

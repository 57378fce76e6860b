"""A value computed once per change: :class:`ChangeCache` keeps, per key, the last value with the
fingerprint of what it was computed from; asking again with the same fingerprint returns the
same object, a new fingerprint (a job finished, a choice was made) computes it anew.

The fingerprint is a cheap query of what the value depends on (ids, statuses, counts, times);
the value is whatever is expensive (re-reading every report, the statistics). The cache lives in
the process: each API process computes a value at most once per change.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

T = TypeVar("T")


class ChangeCache(Generic[T]):
    """``cache.get(key, fingerprint, compute)``; at most ``size`` keys, the least recent dropped."""

    def __init__(self, size: int = 64) -> None:
        if size < 1:
            raise ValueError(f"a cache holds at least one value, got size {size}")
        self.size = size
        self._values: OrderedDict[Hashable, tuple[Hashable, T]] = OrderedDict()
        self._lock = threading.Lock()
        self.computed = 0  # how many times a value was computed (for the tests and the logs)

    def get(self, key: Hashable, fingerprint: Hashable, compute: Callable[[], T]) -> T:
        with self._lock:
            found = self._values.get(key)
            if found is not None and found[0] == fingerprint:
                self._values.move_to_end(key)
                return found[1]
        value = compute()
        with self._lock:
            self.computed += 1
            self._values[key] = (fingerprint, value)
            self._values.move_to_end(key)
            while len(self._values) > self.size:
                self._values.popitem(last=False)
        return value

    def clear(self) -> None:
        with self._lock:
            self._values.clear()

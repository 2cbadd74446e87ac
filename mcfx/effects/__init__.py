"""Depth-based video effects: defocus, stereo, people removal, insertion."""

from __future__ import annotations

from collections import OrderedDict
from typing import Callable, Generic, TypeVar

T = TypeVar("T")


class LazySequence(Generic[T]):
    """A read-only sequence whose items are loaded on demand by `load(i)` and kept in a small LRU cache, so
    effects can look at frames far apart (remove-people) without holding the whole clip in memory."""

    def __init__(self, n: int, load: Callable[[int], T], cache: int = 8):
        self._n, self._load, self._cache_size = int(n), load, int(cache)
        self._cache: OrderedDict[int, T] = OrderedDict()

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int) -> T:
        if not -self._n <= i < self._n:
            raise IndexError(i)
        i %= self._n
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        item = self._load(i)
        if self._cache_size > 0:
            self._cache[i] = item
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return item

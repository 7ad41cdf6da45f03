"""Values kept by key, the least recently used dropped beyond a size (no dependency)."""

import collections
from typing import Any, Callable, Hashable, Optional


class RecentCache:
    """
    A bounded cache, the least recently used key dropped first.

    Each use of a key (:meth:`get`, :meth:`put`) makes it the most recent; beyond ``size``
    keys the least recent goes.

    :param size: keys kept, >= 1
    """

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError('a cache keeps at least 1 value (got {!r})'.format(size))
        self.size = size
        self._values: 'collections.OrderedDict[Hashable, Any]' = collections.OrderedDict()

    def __contains__(self, key: Hashable) -> bool:
        """Tell whether a value is kept under ``key`` (not a use)."""
        return key in self._values

    def __len__(self) -> int:
        """Return the number of values kept."""
        return len(self._values)

    def put(self, key: Hashable, value: Any) -> None:
        """
        Keep a value under ``key``, the most recent.

        :param key: the key
        :param value: the value
        """
        self._values[key] = value
        self._values.move_to_end(key)
        while len(self._values) > self.size:
            self._values.popitem(last=False)

    def get(self, key: Hashable, build: Optional[Callable[[], Any]] = None) -> Any:
        """
        Return the value under ``key``, built and kept when missing; a use of it.

        :param key: the key
        :param build: makes the value when none is kept
        :returns: the value
        :raises KeyError: none is kept and no ``build`` is given
        """
        if key not in self._values:
            if build is None:
                raise KeyError(key)
            self.put(key, build())
        self._values.move_to_end(key)
        return self._values[key]

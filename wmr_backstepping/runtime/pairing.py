"""
Stamp pairing: inputs kept by instant, and inputs held until their partner arrives.

Two inputs of one instant travel on separate topics (``odom`` and ``reference``, ``odom``
and ``velocity_reference``) and their callbacks do not run in arrival order. A controller
keeps the partner stream by instant (:class:`StampedSeries`) and holds an input whose
partner has not reached its instant yet (:class:`Held`), so the answer to one instant never
depends on process scheduling.
"""

import bisect
from typing import Callable, Generic, List, Optional, Tuple, TypeVar

#: Two instants closer than this are the same instant [s] (message stamps are in ns).
SAME_INSTANT = 1e-9

Item = TypeVar('Item')


class StampedSeries(Generic[Item]):
    """
    The most recent values of one input, kept in order of their instants.

    :param keep: how many instants are kept (the oldest go first)
    """

    def __init__(self, keep: int = 200) -> None:
        self._keep = keep
        self._times: List[float] = []
        self._items: List[Item] = []

    def __len__(self) -> int:
        """Return the number of kept instants."""
        return len(self._times)

    def add(self, time: float, item: Item) -> None:
        """
        Keep a value; a value of an instant already kept replaces it.

        :param time: its instant [s]
        :param item: the value
        """
        index = bisect.bisect_left(self._times, time - SAME_INSTANT)
        if index < len(self._times) and abs(self._times[index] - time) <= SAME_INSTANT:
            self._items[index] = item
        else:
            self._times.insert(index, time)
            self._items.insert(index, item)
        if len(self._times) > self._keep:
            del self._times[:-self._keep], self._items[:-self._keep]

    def latest(self) -> Optional[float]:
        """Return the newest kept instant [s], None when empty."""
        return self._times[-1] if self._times else None

    def reaches(self, time: float) -> bool:
        """
        Tell whether the series holds ``time`` or a later instant.

        :param time: the instant [s]
        :returns: True when a value at or after it is kept
        """
        return bool(self._times) and self._times[-1] >= time - SAME_INSTANT

    def at(self, time: float) -> Optional[Tuple[float, Item]]:
        """
        Return the newest value at or before ``time``.

        :param time: the instant [s]
        :returns: (its instant, value), or None when every kept value is later or none is
        """
        index = bisect.bisect_right(self._times, time + SAME_INSTANT) - 1
        if index < 0:
            return None
        return self._times[index], self._items[index]


class Held(Generic[Item]):
    """Inputs held until the partner input reaches their instant, oldest first."""

    def __init__(self) -> None:
        self._held: List[Tuple[float, Item]] = []

    def __len__(self) -> int:
        """Return how many inputs are held."""
        return len(self._held)

    def hold(self, time: float, item: Item) -> None:
        """
        Hold an input.

        :param time: its instant [s]
        :param item: the input
        """
        self._held.append((time, item))

    def release(self, ready: Callable[[float], bool]) -> List[Tuple[float, Item]]:
        """
        Let go of the inputs whose partner has arrived.

        :param ready: tells whether the partner of an instant is there
        :returns: the released (instant, input), oldest first
        """
        return self._take(ready)

    def expire(self, now: float, timeout: float) -> List[Tuple[float, Item]]:
        """
        Let go of the inputs older than ``timeout`` at ``now``.

        :param now: the current time [s] (the node clock: sim time stands still in
            lock-step while the plant waits, so nothing held there expires)
        :param timeout: largest age [s]
        :returns: the expired (instant, input), oldest first
        """
        return self._take(lambda time: now - time > timeout)

    def _take(self, due) -> List[Tuple[float, Item]]:
        taken = [entry for entry in self._held if due(entry[0])]
        if taken:
            self._held = [entry for entry in self._held if not due(entry[0])]
        return taken

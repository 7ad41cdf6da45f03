"""
Clocks as inputs, and MCU sample times onto the host's clock.

Code that waits, times out or measures a rate reads time from a :class:`Clock` it is given
(:class:`MonotonicClock` when it runs for real, a node's rclpy clock in a node,
:class:`ManualClock` in a test, which only moves when told), never from ``time`` itself.

The MCU stamps each encoder sample with its own clock; the host sees the sample some time
later, after the UART, the USB-serial adapter and its own scheduling. :class:`StampMapper`
gives each sample a host time without that delivery jitter: the offset (host time - MCU
time) is the smallest seen, i.e. the fastest delivery, allowed to grow by
:data:`CLOCK_DRIFT` per second so that a slow MCU crystal is followed. Stamps are then as
regular as the MCU's clock and never later than the arrival, with one exception: when a
faster delivery than any before lowers the offset (samples that waited in a buffer at the
start, and then one that did not), the stamps do not fall back onto stamps already given
but advance at least :data:`MIN_ADVANCE` times as fast as the MCU's clock until they meet
the new offset, so no two samples share a stamp and none goes back in time.
"""

import time
from typing import Optional, Protocol

#: Largest MCU clock drift against the host's tracked by the mapping (1000 ppm).
CLOCK_DRIFT = 1e-3
#: Stamps advance by at least this share of the MCU time between two samples.
MIN_ADVANCE = 0.5


class Clock(Protocol):
    """A source of time: seconds on a clock that never goes back."""

    def now(self) -> float:
        """Return the time [s]."""


class MonotonicClock:
    """The host's steady clock (``time.monotonic``)."""

    def now(self) -> float:
        """Return the time [s]."""
        return time.monotonic()


class ManualClock:
    """
    A clock that moves only when told: the time of a stepped test or emulation.

    :param start: its time at creation [s]
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    def now(self) -> float:
        """Return the time [s]."""
        return self._now

    def advance(self, seconds: float) -> float:
        """
        Move the clock on.

        :param seconds: how far [s], >= 0
        :returns: the new time [s]
        :raises ValueError: on a negative step (the clock never goes back)
        """
        if not seconds >= 0.0:
            raise ValueError(f'a clock never goes back: step {seconds!r} s')
        self._now += seconds
        return self._now


class TokenBucket:
    """
    A rate limit: ``rate`` events per second on average, bursts of up to ``capacity``.

    :param rate: tokens added per second
    :param capacity: most tokens held (the longest burst)
    :param clock: the time the tokens are refilled by
    """

    def __init__(self, rate: float, capacity: float, clock: Clock) -> None:
        if not rate > 0.0 or not capacity >= 1.0:
            raise ValueError(f'a token bucket needs rate > 0 and capacity >= 1, got {rate!r}, '
                             f'{capacity!r}')
        self.rate = float(rate)
        self.capacity = float(capacity)
        self._clock = clock
        self._tokens = self.capacity
        self._refilled = clock.now()

    def take(self) -> bool:
        """
        Take a token if one is there.

        :returns: whether the event may go ahead
        """
        now = self._clock.now()
        self._tokens = min(self.capacity, self._tokens + (now - self._refilled) * self.rate)
        self._refilled = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


class StampMapper:
    """Map continuous MCU sample times onto the host's clock (see the module)."""

    def __init__(self) -> None:
        self._offset: Optional[float] = None
        self._mcu_time = 0.0
        self._stamp = 0.0

    def stamp(self, mcu_time: float, host_time: float) -> float:
        """
        Return the host time of a sample.

        :param mcu_time: the sample's MCU time [s], continuous (non-decreasing)
        :param host_time: the host clock at its arrival [s]
        :returns: its stamp [s]
        """
        measured = host_time - mcu_time
        if self._offset is None:
            self._offset = measured
            stamp = host_time
        else:
            elapsed = max(0.0, mcu_time - self._mcu_time)
            self._offset = min(self._offset + CLOCK_DRIFT * elapsed, measured)
            stamp = max(mcu_time + self._offset, self._stamp + MIN_ADVANCE * elapsed)
        self._mcu_time = mcu_time
        self._stamp = stamp
        return stamp

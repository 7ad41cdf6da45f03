"""
MCU sample times onto the host's clock.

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

from typing import Optional

#: Largest MCU clock drift against the host's tracked by the mapping (1000 ppm).
CLOCK_DRIFT = 1e-3
#: Stamps advance by at least this share of the MCU time between two samples.
MIN_ADVANCE = 0.5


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

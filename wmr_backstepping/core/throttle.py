"""
A publication rate below the sample rate, kept on the samples' own time.

The bridge publishes ``/tf`` and ``joint_states`` with its odometry; over a thin link they
may go less often (``odom_tf_rate``, ``joint_states_rate``). :class:`StampThrottle` lets a
sample through when it reaches the next instant due, then moves that instant on by one
period: the rate is kept on average whatever the samples' jitter, and a sample late by
more than a period (a gap in the reports) starts the schedule again from itself.
"""

import math


class StampThrottle:
    """
    Pass at most ``rate`` samples per second of their own stamps.

    :param rate: largest rate [Hz]; 0 passes every sample
    :raises ValueError: a negative or non-finite rate
    """

    def __init__(self, rate: float) -> None:
        if not (math.isfinite(rate) and rate >= 0.0):
            raise ValueError('rate must be a finite number >= 0 Hz (got {!r})'.format(rate))
        self.period = 1.0 / rate if rate > 0.0 else 0.0
        self._due = -math.inf

    def due(self, stamp: float) -> bool:
        """
        Tell whether the sample of this stamp goes out.

        :param stamp: the sample's time [s], non-decreasing from call to call
        :returns: True for the first sample and for each one that reaches the next instant due
        """
        if self.period == 0.0:
            return True
        if stamp < self._due:
            return False
        self._due += self.period
        if self._due <= stamp:  # the first sample, or a gap of more than a period
            self._due = stamp + self.period
        return True

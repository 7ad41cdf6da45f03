"""
The reference the trajectory generator sends, and the buffer a controller reads it from.

At each clock value the generator sends the reference of that instant and ``preview``
more, one control period apart (:func:`reference_points`), so that a clock coarser than
the control period still gives every control instant its own reference. The kinematic
controller and the analysis keep the points by instant (:class:`ReferenceBuffer`) and take
the one of each odometry instant, carried forward with its derivatives when the instant
falls between points.
"""

from typing import List, Optional, Sequence, Tuple

from wmr_backstepping.core.trajectory import extrapolate, Trajectory, TrajectorySample
from wmr_backstepping.messages.fields import nanoseconds_to_seconds
from wmr_backstepping.runtime.pairing import SAME_INSTANT, StampedSeries

#: (instant [s], the reference at that instant).
ReferencePoint = Tuple[float, TrajectorySample]


def reference_points(trajectory: Trajectory, now_ns: int, start_time: float, period: float,
                     preview: int) -> List[ReferencePoint]:
    """
    Return the points of one reference message.

    The instants lie on the integer-nanosecond grid of the clock, so an instant previewed by
    one message and sent again by the next gives the very same sample.

    :param trajectory: the reference trajectory (its time is clock time - ``start_time``)
    :param now_ns: clock time of the message [ns]
    :param start_time: clock time at which the trajectory starts [s]
    :param period: control period between the points [s]
    :param preview: number of points after the first one
    :returns: [(instant [s], sample)] for ``now``, ``now + period``, ... (``preview`` + 1)
    """
    step_ns = int(round(period * 1e9))
    instants = [nanoseconds_to_seconds(now_ns + i * step_ns) for i in range(preview + 1)]
    return [(time, trajectory.sample(time - start_time)) for time in instants]


class ReferenceBuffer:
    """
    Reference points kept by instant.

    :param keep: how many instants are kept
    """

    def __init__(self, keep: int = 200) -> None:
        self._points: StampedSeries[TrajectorySample] = StampedSeries(keep)

    def add(self, points: Sequence[ReferencePoint]) -> None:
        """
        Keep the points of one message.

        :param points: [(instant, sample)]
        """
        for time, sample in points:
            self._points.add(time, sample)

    def has(self, time: float) -> bool:
        """
        Tell whether a point of exactly this instant is kept.

        :param time: the instant [s]
        :returns: True when the reference of ``time`` itself is there (nothing carried)
        """
        found = self._points.at(time)
        return found is not None and abs(found[0] - time) <= SAME_INSTANT

    def desired(self, time: float) -> Optional[Tuple[float, TrajectorySample]]:
        """
        Return the reference at ``time``: the newest point at or before it, carried forward.

        :param time: the instant [s]
        :returns: (instant of the point used, the sample at ``time``), or None when no point
            is at or before ``time``
        """
        found = self._points.at(time)
        if found is None:
            return None
        instant, sample = found
        if abs(time - instant) <= SAME_INSTANT:
            return instant, sample  # the point of this instant itself, bit for bit
        return instant, extrapolate(sample, time - instant)

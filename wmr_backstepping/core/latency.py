"""
How long after each odometry its command comes back, and how many never do.

The controllers stamp ``cmd_vel`` with the ``odom`` it answers (``docs/topics.md``), so the
robot side can time the whole loop over the network on its own clock: the odometry's
publish time to the command's arrival. :class:`AnswerLatency` keeps the publish times of
the recent stamps and the latencies of the recent answers; a stamp answered twice counts
once, and one never answered (lost either way, or too late) is a gap. The figures are of
the loop once it runs: odometry published before the first answer plus a warm-up (while
the PC's nodes discover the robot's and match one by one) does not count. Stamps are matched
within :data:`TOLERANCE`: a controller carries the stamp as float seconds, which at
wall-clock magnitudes keeps it only to a quarter of a microsecond.
"""

from collections import deque, OrderedDict
import math
from typing import Deque, Dict, Optional, Tuple

import numpy as np

#: Largest difference between an odom stamp and the stamp of its answer [s].
TOLERANCE = 1e-6
#: Stamps are filed in buckets of this width [s] (wider than TOLERANCE).
_BUCKET = 1e-5


class AnswerLatency:
    """
    The odom -> cmd_vel round trip of one robot, over a rolling window.

    :param window: answers kept for the statistics (a minute at 50 Hz by default)
    :param pending: stamps awaiting an answer kept at most (older ones count as missed)
    :param warmup: odometry published within this long of the first answer is not counted
        [s]
    """

    def __init__(self, window: int = 3000, pending: int = 500, warmup: float = 2.0) -> None:
        if window < 1 or pending < 1 or warmup < 0.0:
            raise ValueError('window and pending must be at least 1, warmup not negative')
        self._warmup = warmup
        self._counted_from: Optional[float] = None
        self._sent: 'OrderedDict[int, Tuple[float, float]]' = OrderedDict()
        self._pending = pending
        self._first_stamp: Optional[float] = None
        # Answered stamps, for the publish time of a repeated answer.
        self._answered: 'OrderedDict[int, Tuple[float, float]]' = OrderedDict()
        #: Publish time of the odometry the last :meth:`answered_at` answers, a repeat too;
        #: for a stamp older than every one kept, the oldest kept's (it was published before:
        #: a bound on its age); None for a stamp of no odometry [s].
        self.last_published: Optional[float] = None
        self._latencies: Deque[float] = deque(maxlen=window)
        self.sent = 0
        self.answered = 0
        self.unknown = 0

    def published(self, stamp: float, time: float) -> None:
        """
        Note an odometry publish.

        :param stamp: its stamp [s]
        :param time: when it was published [s] (a monotonic clock)
        """
        self._sent[int(round(stamp / _BUCKET))] = (stamp, time)
        if self._first_stamp is None:
            self._first_stamp = stamp
        if self._counts(time):
            self.sent += 1
        while len(self._sent) > self._pending:
            self._sent.popitem(last=False)

    def answered_at(self, stamp: float, time: float) -> Optional[float]:
        """
        Note a command's arrival.

        :param stamp: the stamp it carries [s]
        :param time: its arrival [s] (the same clock as :meth:`published`)
        :returns: the latency [s], or None for a stamp not awaiting an answer (answered
            already, too old, or not one of ours: a zero command of a stopped controller)
        """
        key = int(round(stamp / _BUCKET))
        found = self._find(self._sent, key, stamp)
        if found is None:
            again = self._find(self._answered, key, stamp)
            self.last_published = (self._older_than_kept(stamp) if again is None
                                   else self._answered[again][1])
            self.unknown += 1
            return None
        self._answered[found] = self._sent.pop(found)
        while len(self._answered) > self._pending:
            self._answered.popitem(last=False)
        sent = self.last_published = self._answered[found][1]
        if self._counted_from is None:
            self._counted_from = time + self._warmup
        latency = time - sent
        if self._counts(sent):
            self._latencies.append(latency)
            self.answered += 1
        return latency

    def _older_than_kept(self, stamp: float) -> Optional[float]:
        """
        Return the oldest kept publish time when ``stamp`` is an odometry's older than those.

        An answer to an odometry that fell out of the windows is as old as they are at least:
        late, not a command of no odometry (open loop). A stamp from before the first
        odometry is nobody's answer: None.
        """
        if self._first_stamp is None or stamp < self._first_stamp - TOLERANCE:
            return None
        oldest = [next(iter(kept.values())) for kept in (self._sent, self._answered) if kept]
        if not oldest:
            return None
        stamp_kept, published = min(oldest)
        return published if stamp < stamp_kept - TOLERANCE else None

    @staticmethod
    def _find(stamps: 'OrderedDict[int, Tuple[float, float]]', key: int,
              stamp: float) -> Optional[int]:
        return next((k for k in (key, key - 1, key + 1) if k in stamps
                     and abs(stamps[k][0] - stamp) <= TOLERANCE), None)

    def _counts(self, published: float) -> bool:
        return self._counted_from is not None and published >= self._counted_from

    def summary(self) -> Dict[str, float]:
        """
        Return the statistics: p50, p99, max [s] of the window, and the answered fraction.

        :returns: ``{'p50', 'p99', 'max', 'answered_fraction', 'sent', 'answered'}``; the
            latencies are NaN before the first answer
        """
        values = np.asarray(self._latencies, dtype=float)
        if len(values):
            p50, p99 = (float(v) for v in np.percentile(values, [50.0, 99.0]))
            largest = float(values.max())
        else:
            p50 = p99 = largest = math.nan
        fraction = self.answered / self.sent if self.sent else math.nan
        return {'p50': p50, 'p99': p99, 'max': largest, 'answered_fraction': fraction,
                'sent': float(self.sent), 'answered': float(self.answered)}

    def describe(self) -> str:
        """Return the statistics as one line for a log."""
        values = self.summary()
        if not self.answered:
            return 'no odom answered by a cmd_vel of its stamp after the warm-up'
        return ('odom -> cmd_vel latency p50 {:.1f} ms, p99 {:.1f} ms, max {:.1f} ms; '
                '{} of {} odom answered ({:.1f} %)'.format(
                    values['p50'] * 1e3, values['p99'] * 1e3, values['max'] * 1e3,
                    self.answered, self.sent, 100.0 * values['answered_fraction']))

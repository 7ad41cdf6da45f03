"""
The plant's side of the lock-step handshake, matched on stamps.

The plant publishes ``odom`` stamped ``t`` and advances only once the ``cmd_vel`` stamped
``t`` has arrived: a command of another instant (a late answer to an earlier one) never
moves it. The plant alone has a timeout, on the wall clock: when the answer does not come
within it (a message lost while the graph is still connecting), the plant sends the same
``odom`` (and ``/clock``) again and waits anew; every expiry is counted and reported. The
controllers answer a repeated instant with the same answer, so a lost message changes
nothing but the wall time.
"""

from typing import Any, Dict, List, Optional

import numpy as np

#: Stamps are compared in integer nanoseconds.
_NS = 1e9


class LockStep:
    """
    Which instant the plant waits for, and the timing of the answers.

    :param timeout: wall time the plant waits for an answer before it sends the odometry
        again [s]
    :param first_timeout: the same until the first answer has come (while the graph is
        still connecting, a first message is often lost: retry sooner) [s]
    """

    def __init__(self, timeout: float, first_timeout: float = 0.1) -> None:
        self.timeout = timeout
        self.first_timeout = min(first_timeout, timeout)
        self.answered = False  # an answer has come once
        self._awaited: Optional[int] = None  # stamp [ns] of the odom awaiting its cmd_vel
        self._sent_wall = 0.0
        self.latencies: List[float] = []  # odom -> answering cmd_vel [s, wall]
        self.expiries: List[float] = []  # instants whose answer did not come in time [s]
        self.stale = 0  # commands of other instants (ignored)

    @property
    def waiting(self) -> bool:
        """Return whether an answer is awaited."""
        return self._awaited is not None

    def sent(self, stamp: float, wall: float) -> None:
        """
        Record that the odometry of ``stamp`` went out.

        :param stamp: its stamp [s]
        :param wall: wall time of the publication [s]
        """
        self._awaited = int(round(stamp * _NS))
        self._sent_wall = wall

    def answers(self, stamp: float, wall: float) -> bool:
        """
        Tell whether a command answers the awaited odometry (and record its latency).

        :param stamp: the command's stamp [s]
        :param wall: wall time of its arrival [s]
        :returns: True for the awaited instant's command: the plant advances
        """
        if self._awaited is None or int(round(stamp * _NS)) != self._awaited:
            self.stale += 1
            return False
        self._awaited = None
        self.answered = True
        self.latencies.append(wall - self._sent_wall)
        return True

    def expired(self, wall: float) -> Optional[float]:
        """
        Tell whether the awaited answer is overdue.

        :param wall: the wall time now [s]
        :returns: the awaited instant [s] when it has waited longer than the timeout (the
            wait starts anew from ``wall``: the plant sends the odometry again), else None
        """
        timeout = self.timeout if self.answered else self.first_timeout
        if self._awaited is None or wall - self._sent_wall <= timeout:
            return None
        instant = self._awaited / _NS
        self._sent_wall = wall
        self.expiries.append(instant)
        return instant


def crossed(step: int, period: float, every: float) -> bool:
    """
    Tell whether control instant ``step`` is the first at or past a multiple of ``every``.

    :param step: control instant (index)
    :param period: control period [s]
    :param every: publication period [s]; <= 0 means every instant
    :returns: True at instant 0, at every instant when ``every`` <= 0, else once a period
    """
    if every <= 0.0 or step == 0:
        return True
    return int(step * period / every + 1e-9) > int((step - 1) * period / every + 1e-9)


def percentiles(samples: List[float]) -> Dict[str, Any]:
    """
    Summarize latencies (the handshake's odom -> cmd_vel times).

    :param samples: latencies [s]
    :returns: p50, p99 and max [ms] and the count
    """
    if not samples:
        return {'count': 0}
    data = np.array(samples) * 1e3
    return {'count': len(samples), 'p50_ms': float(np.percentile(data, 50)),
            'p99_ms': float(np.percentile(data, 99)), 'max_ms': float(data.max())}

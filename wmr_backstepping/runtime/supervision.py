"""
Run-time supervision of the loop against the latency its gain/rate check accepted.

The start-up check (:mod:`wmr_backstepping.core.stability`) accepts the gains for a sampled
loop whose command, computed from the measurement of instant ``t_k``, acts on the wheels
from ``t_k + L`` until the next one takes over a period later: in the loop it proves stable
no command acts later than ``L`` after its measurement, and the measurement behind the
command acting is never older than ``L + T`` (``L`` the checked command latency, ``T`` the
period). A link that delays the commands or loses them breaks that.

:class:`LoopSupervisor` holds the loop to it on the robot's clock, where it is measured
(the controllers stamp each command with the odometry it answers): a command that arrives
more than ``L`` after the publish of its odometry is not applied (a late repair, or every
command of a slow link), and once the command acting answers an odometry older than
``L + T`` (late ones or lost ones did not replace it) the robot makes a controlled stop:
its wheel targets zero, commands not applied, until they have come within ``L`` for
``recover_time`` without a break. Zero commands are always applied (a stop is safe whatever
its age) and leave nothing to age; so are, while the loop is within its envelope, commands
that answer no odometry (open loop: the excitation, a teleop). The robot's side decides:
there the figures are measured and the wheels are, and the PC would hear of a slow link
over that link. The PC's trajectory generator holds the reference meanwhile
(``core/plan.ReferenceHold``), so that the robot, stopped on its path, does not cut across
it to catch up.
"""

from dataclasses import dataclass
import math
from typing import Iterable, List, Optional, Tuple

#: Ages within this much of a limit are within it [s]: stamps travel as float seconds, which
#: at wall-clock magnitudes keep a quarter of a microsecond (core/latency.py).
TOLERANCE = 1e-6

#: How the lines of a stop and of a return begin (``Transition.describe``): what their
#: readers match.
OUT_OF_ENVELOPE = 'loop out of its checked envelope'
BACK_WITHIN = 'loop back within its checked envelope'


def _ms(seconds: Optional[float]) -> str:
    if seconds is None or math.isinf(seconds):
        return 'none'
    return '{:.0f} ms'.format(seconds * 1e3)


@dataclass(frozen=True)
class Transition:
    """
    The loop leaving its envelope or coming back.

    :param within: the state entered: True back within the envelope, False out of it
    :param age: out: the age of the measurement behind the command acting, beyond
        ``L + T``; back: the newest command's latency [s]
    :param newest: the latency of the newest command that arrived [s] (``inf`` for one
        answering no odometry kept; None before any)
    :param latency: ``L`` [s]
    :param period: ``T`` [s]
    """

    within: bool
    age: float
    newest: Optional[float]
    latency: float
    period: float

    def describe(self) -> str:
        """Return one line naming the measured and the checked figures."""
        checked = 'the gain/rate check accepted a command latency of {} at a {} period'.format(
            _ms(self.latency), _ms(self.period))
        if self.within:
            return ('{}: commands came within {} of their '
                    'odometry for the recovery time, the newest after {} ({}): driving'.format(
                        BACK_WITHIN, _ms(self.latency), _ms(self.age), checked))
        if self.age == self.newest:  # from rest: no command came in time to act at all
            return ('{}: commands come {} after their odometry > {} ({}): controlled stop, '
                    'wheel targets zero'.format(
                        OUT_OF_ENVELOPE, _ms(self.newest), _ms(self.latency), checked))
        return ('{}: the command acting answers an odometry {} old > {}, the newest command '
                'came {} after its odometry ({}): controlled stop, wheel targets zero'.format(
                    OUT_OF_ENVELOPE, _ms(self.age), _ms(self.latency + self.period),
                    _ms(self.newest), checked))


class LoopSupervisor:
    """
    The loop held to ``L`` and ``L + T`` (see the module docstring).

    All times are on one monotonic clock of the robot's side, passed in [s].

    :param checked_latency: ``L``, the command latency the gain/rate check accepted [s]
    :param period: ``T``, the control period [s]
    :param recover_time: commands within ``L`` for this long, without a break, end a stop
        [s]
    """

    def __init__(self, checked_latency: float, period: float, recover_time: float) -> None:
        if not (math.isfinite(checked_latency) and checked_latency >= 0.0):
            raise ValueError('checked latency must be a finite number >= 0 s')
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError('period must be a finite number > 0 s')
        if not (math.isfinite(recover_time) and recover_time >= 0.0):
            raise ValueError('recover time must be a finite number >= 0 s')
        self.latency = checked_latency
        self.period = period
        #: The oldest measurement the checked loop acts on, ``L + T`` [s].
        self.envelope = checked_latency + period
        self.recover_time = recover_time
        #: True while the loop runs within its envelope (or before its first command).
        self.within = True
        #: Latency of the newest command [s] and age of the command acting at the newest
        #: check [s] (None before any).
        self.newest: Optional[float] = None
        self.age: Optional[float] = None
        #: Commands not applied because late, and stops made.
        self.late = 0
        self.stops = 0
        self._acting: Optional[float] = None  # publish time of the odometry behind the wheels
        self._good_since: Optional[float] = None  # first of the unbroken timely arrivals
        self._last_good: Optional[float] = None
        self._pending: Optional[Transition] = None

    def answered(self, published: Optional[float], now: float, zero: bool = False) -> bool:
        """
        Decide on a command that arrives now.

        :param published: publish time of the odometry it answers, None when it answers
            none kept (too old to be known, or a stopped controller's)
        :param now: its arrival
        :param zero: it commands zero speed
        :returns: whether to apply it
        """
        self.newest = math.inf if published is None else now - published
        timely = self.newest <= self.latency + TOLERANCE
        if self.within:
            if zero or published is None:
                # At rest nothing ages (a stopped controller's zeros), and a command of no
                # odometry is open loop (the excitation, a teleop): nothing to hold it to.
                self._acting = None
                return True
            if not timely:
                self.late += 1
                if self._acting is None:  # none came in time since the last rest: say so
                    self._leave(self.newest)
                return False
            self._acting = published
            return True
        if not timely:
            self._good_since = None
            return zero
        if self._good_since is None or now - self._last_good > self.envelope + TOLERANCE:
            self._good_since = now  # a break in the timely arrivals starts the count again
        self._last_good = now
        if now - self._good_since < self.recover_time - TOLERANCE:
            return zero
        self.within = True
        self._acting = None if zero else published
        self._pending = Transition(True, self.newest, self.newest, self.latency, self.period)
        return True

    def check(self, now: float) -> Optional[Transition]:
        """
        Age the command acting and return the transition since the last check, if any.

        Call it at every odometry and command: the age of the acting command grows between
        arrivals, and a command that never comes is seen here.

        :param now: the time of the check
        :returns: the transition, or None
        """
        if self.within and self._acting is not None:
            self.age = now - self._acting
            if self.age > self.envelope + TOLERANCE:
                self._leave(self.age)
        pending, self._pending = self._pending, None
        return pending

    def _leave(self, age: float) -> None:
        """Leave the envelope: a stop, said at the next :meth:`check`."""
        self.within = False
        self._acting = self._good_since = None
        self.age = age
        self.stops += 1
        self._pending = Transition(False, age, self.newest, self.latency, self.period)


def stop_intervals(lines: Iterable[Tuple[float, str]],
                   end: float) -> List[Tuple[float, float]]:
    """
    Return the supervision's stops said in a log: (from, to) of each [s].

    A stop lasts from its :data:`OUT_OF_ENVELOPE` line to the next :data:`BACK_WITHIN`
    line, or to ``end``; lines repeating a stop already open (a second reader's echo) add
    nothing.

    :param lines: (time, text) of each line, in time order, all from one supervisor
    :param end: the end of the run, on the lines' clock [s]
    """
    intervals, since = [], None
    for at, line in lines:
        if OUT_OF_ENVELOPE in line and since is None:
            since = at
        elif BACK_WITHIN in line and since is not None:
            intervals.append((since, at))
            since = None
    if since is not None:
        intervals.append((since, max(since, end)))
    return intervals

"""
A controller's safety stop on stale inputs: input ages and the stop/resume log.

ROS-free: time is the node clock's, passed in; the log lines go to the logger given (a
node's, whose ``warning`` takes rclpy's ``throttle_duration_sec``).
"""

import math
from typing import Any, Dict, Optional, Sequence


class InputWatchdog:
    """
    Safety-stop bookkeeping of a controller: input ages and the stop/resume log.

    An input's age is the node clock (wall time on a robot, sim time in lock-step, where a
    paused plant is not a fault) minus the stamp of its newest message: the hot path reads
    no clock. :meth:`check`, run by the controller's watchdog timer, sets
    :attr:`stale_reason`, which a fresh input clears. The running <-> stopped transitions
    are logged once each; repeated stops while stopped are throttled.

    :param logger: where the stops and resumes are said (a node's ``get_logger()``)
    :param inputs: names of the watched inputs
    :param stop_text: log prefix of a stop, e.g. 'sending zero'
    :param resume_text: log line of a resume
    :param stopped: initial state
    :param timeout: largest age of an input [s]
    """

    def __init__(self, logger: Any, inputs: Sequence[str], stop_text: str, resume_text: str,
                 stopped: bool, timeout: float) -> None:
        self._logger = logger
        self._last: Dict[str, Optional[float]] = dict.fromkeys(inputs)
        self._stop_text = stop_text
        self._resume_text = resume_text
        self.stopped = stopped
        self.timeout = timeout
        self.stale_reason: Optional[str] = None
        self._checked = -math.inf  # the node clock at the last check [s]

    def seen(self, name: str, stamp: float) -> None:
        """
        Record a message of an input.

        :param name: the input
        :param stamp: its stamp [s]
        """
        last = self._last[name]
        self._last[name] = stamp if last is None else max(last, stamp)  # a late one is older
        if self.stale_reason is not None:
            # Judged at the last check's clock or later: a message stamped before the stop,
            # delivered late, must not make another input look fresh again.
            self.stale_reason = self._stale(max(self._checked, stamp))

    def check(self, now: float) -> Optional[str]:
        """
        Name the first input that arrived once and is now older than the timeout.

        :param now: the node clock [s]
        :returns: the reason to stop (also kept in :attr:`stale_reason`), or None
        """
        self._checked = now
        self.stale_reason = self._stale(now)
        return self.stale_reason

    def _stale(self, now: float) -> Optional[str]:
        for name, last in self._last.items():
            if last is not None and now - last > self.timeout:
                return '{} stale for more than {:.2f} s'.format(name, self.timeout)
        return None

    def stop(self, reason: str) -> None:
        """
        Log a stop.

        :param reason: why
        """
        logger = self._logger
        if not self.stopped:
            logger.warning('{}: {}'.format(self._stop_text, reason))
            self.stopped = True
        else:
            logger.warning('stopped: {}'.format(reason), throttle_duration_sec=5.0)

    def account(self, stopped_for: str) -> None:
        """
        Log what one published answer means: a stop with its reason, or running.

        :param stopped_for: the reason the answer is a stop, empty when it controls
        """
        if stopped_for:
            self.stop(stopped_for)
        else:
            self.resume()

    def resume(self) -> None:
        """Log the return of the inputs, once."""
        if self.stopped:
            self._logger.info(self._resume_text)
            self.stopped = False

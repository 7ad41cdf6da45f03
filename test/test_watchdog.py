"""A controller's safety stop on stale inputs (runtime/watchdog.py), on given times."""

from wmr_backstepping.runtime.watchdog import InputWatchdog


class Logger:
    """The lines a watchdog says, as a node's logger takes them."""

    def __init__(self) -> None:
        self.lines = []

    def warning(self, text: str, throttle_duration_sec: float = 0.0) -> None:
        self.lines.append(('WARN', text))

    def info(self, text: str) -> None:
        self.lines.append(('INFO', text))


def test_a_late_message_of_one_input_does_not_revive_another():
    # Under load a velocity_reference stamped before odom went stale can arrive after the
    # watchdog said so: taken as the time to judge odom at, it would clear the stop, and the
    # held references would pair with the old odom until the next check (a nonzero command
    # among the zeros of a stale input).
    watchdog = InputWatchdog(Logger(), ['velocity_reference', 'odom'], 'sending zero', 'resumed',
                             stopped=False, timeout=0.2)
    watchdog.seen('odom', 10.0)
    watchdog.seen('velocity_reference', 10.24)
    assert watchdog.check(10.25) == 'odom stale for more than 0.20 s'
    watchdog.seen('velocity_reference', 10.1)  # late delivery
    assert watchdog.stale_reason == 'odom stale for more than 0.20 s'
    watchdog.seen('velocity_reference', 10.27)
    assert watchdog.stale_reason == 'odom stale for more than 0.20 s'
    watchdog.seen('odom', 10.28)  # odom is back
    assert watchdog.stale_reason is None
    # The late reference did not make the references look older than they are.
    assert watchdog.check(10.46) is None


def test_a_stop_and_a_resume_are_said_once_each():
    logger = Logger()
    watchdog = InputWatchdog(logger, ['odom'], 'stopping', 'inputs present: tracking',
                             stopped=False, timeout=0.2)
    watchdog.seen('odom', 1.0)
    watchdog.account(watchdog.check(1.3) or '')
    watchdog.account(watchdog.check(1.4) or '')  # still stale: throttled, not a new stop
    assert watchdog.stopped and logger.lines[0] == (
        'WARN', 'stopping: odom stale for more than 0.20 s')
    assert all(line[1].startswith('stopped: ') for line in logger.lines[1:])
    watchdog.seen('odom', 1.45)
    watchdog.account(watchdog.check(1.5) or '')
    watchdog.account(watchdog.check(1.55) or '')
    assert not watchdog.stopped
    assert logger.lines.count(('INFO', 'inputs present: tracking')) == 1

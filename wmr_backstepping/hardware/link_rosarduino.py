"""
ROSArduinoBridge's side of the serial link: polled ASCII commands, no sequence numbers.

:class:`RosArduinoSession` polls the encoders at the link's sample rate,
sends the wheel targets as counts per PID frame, and answers for every
command with its ``OK``; an unanswered or malformed poll is counted, never
turned into zero counts.  That firmware has no clock: a sample's time is the
middle of its poll's round trip on the host clock, and polls are at least half
a period apart.  It cannot tell a reset either, and those boards reset when the
port is opened: the first reading of each connection rebases the counters, so
the samples continue where the last connection left them (the motion while the
link was away is lost, never turned into a jump); so does a reading after a
silence of :data:`RESET_SILENCE` (a bootloader's) with both counters nearer zero
than before, a reset while connected.  One command is in flight at a time: it is
answered, malformed or timed out before the next goes.
"""

import collections
import dataclasses
import math
from typing import Deque, Optional, Tuple

from wmr_backstepping.core.odometry import CounterUnwrapper
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware import rosarduino
from wmr_backstepping.hardware.link_types import (
    Command, EncoderSample, LinkLost, LinkSession, LinkState, PidGains, SessionHost)

#: No reading for this long, then counters back near zero: the board restarted [s].
RESET_SILENCE = 0.25


@dataclasses.dataclass
class _Exchange:
    """A command sent, awaiting its reply line."""

    kind: str  # 'command', 'target', 'poll' or 'stop'
    data: bytes
    sent_at: float
    deadline: float
    command: Optional[Command] = None
    frame_target: Optional[Tuple[int, int]] = None


@dataclasses.dataclass
class _Connection:
    """State of one connection (a reconnect starts a new one)."""

    start: float
    replay_pid: Optional[Command] = None  # the gains to send once the board answers
    reader: rosarduino.LineReader = dataclasses.field(default_factory=rosarduino.LineReader)
    last_valid: float = 0.0
    last_sample: Optional[float] = None
    sent_target: Optional[Tuple[int, int]] = None
    target_sent: float = -math.inf
    next_poll: float = 0.0
    connected: bool = False
    commands: Deque[Command] = dataclasses.field(default_factory=collections.deque)
    pending: Optional[_Exchange] = None
    stray: bytearray = dataclasses.field(default_factory=bytearray)
    closing: bool = False
    stop_sent: bool = False
    closed: bool = False

    def __post_init__(self) -> None:
        self.last_valid = self.start
        self.next_poll = self.start


class RosArduinoSession(LinkSession):
    """
    Speaks ROSArduinoBridge's protocol for a :class:`~wmr_backstepping.hardware.link.SerialLink`.

    The counters' continuity (their unwrapping) carries over a reconnect, rebased
    on each connection's first reading.
    """

    def __init__(self, host: SessionHost) -> None:
        """Create the session of a link: no counter read yet."""
        super().__init__(host)
        self._compat_left = CounterUnwrapper(self.settings.counter_bits)
        self._compat_right = CounterUnwrapper(self.settings.counter_bits)
        self._last_counts: Optional[Tuple[int, int]] = None  # raw, on any connection
        self._last_counts_at = -math.inf
        self.restarts = 0  # restarts seen while connected (after a silence)
        self._connection = _Connection(start=0.0, closed=True)

    def _restarted(self, counts: Tuple[int, int], now: float) -> bool:
        # A reset while connected: a silence (its bootloader), then both counters
        # nearer zero than the last readings.
        if self._last_counts is None or now - self._last_counts_at < RESET_SILENCE:
            return False
        signed = self._compat_left.signed
        return counts != self._last_counts and all(
            abs(signed(raw)) < abs(signed(raw - last))
            for raw, last in zip(counts, self._last_counts))

    def _continue(self, counts: Tuple[int, int], first: bool, now: float) -> Tuple[int, int]:
        # The board may have restarted since the last reading (they reset on open):
        # the first reading of a connection, or of a restart, continues from the
        # last value rather than jumping.
        if self._last_counts is not None and (first or self._restarted(counts, now)):
            if not first:
                self.restarts += 1
                with self._host.counters() as counts_now:
                    counts_now.mcu_resets += 1
                self._host.report_error('MCU reset detected; odometry continued')
            self._compat_left.rebase(counts[0])
            self._compat_right.rebase(counts[1])
        self._last_counts = counts
        self._last_counts_at = now
        return self._compat_left.update(counts[0]), self._compat_right.update(counts[1])

    def pid_message(self, gains: PidGains) -> Tuple[str, bytes]:
        """
        Build the ``u`` command for ``gains``, rounded to that firmware's integers.

        :param gains: the gains (``kf`` is not used)
        :returns: ``('pid', command line)``
        """
        return ('pid', rosarduino.encode_pid(int(round(gains.kp)), int(round(gains.kd)),
                                             int(round(gains.ki)), int(round(gains.ko))))

    # -- the link's steps --------------------------------------------------------
    def connect(self, now: float) -> None:
        """
        Begin a connection: the first poll goes at the next step.

        :param now: the link's clock [s]
        """
        pid = self._host.begin_connection()
        self._connection = _Connection(
            start=now, replay_pid=None if pid is None else self.pid_message(pid))

    def begin_close(self, now: float) -> None:
        """
        Send ``m 0 0`` (when the board ever answered) once the exchange in flight ends.

        :param now: the link's clock [s]
        """
        self._connection.closing = True

    def closed(self) -> bool:
        """Return whether the close is complete."""
        return self._connection.closed

    def step(self, now: float, data: bytes) -> None:
        """
        Take the reply in flight, then send the next command, target or poll that is due.

        :param now: the link's clock [s]
        :param data: the bytes read since the last step
        :raises LinkLost: no valid reply for ``reconnect_timeout``
        """
        connection = self._connection
        if connection.closed:
            return
        if data:
            if connection.pending is None:
                connection.stray += data  # unsolicited: counted before the next command
            else:
                self._take_reply(now, data)
        pending = connection.pending
        if pending is not None and now >= pending.deadline:
            with self._host.counters() as counts:
                counts.timeouts += 1
            self._host.report_error(
                f'no reply to {pending.data!r} within {self.settings.reply_timeout} s')
            self._complete(now, None)
        if connection.pending is None:
            self._start_next(now)
        if connection.closing:
            return
        if now - connection.last_valid > self.settings.reconnect_timeout:
            raise LinkLost(f'no valid reply for {now - connection.last_valid:.2f} s')
        if connection.connected and \
                now - (connection.last_sample or connection.start) > self.settings.stale_timeout:
            self._host.set_state(LinkState.STALE)

    def next_event(self, now: float) -> float:
        """
        Return when the reply in flight times out, or the next poll or target is due.

        :param now: the link's clock [s]
        :returns: that time [s]
        """
        connection = self._connection
        if connection.pending is not None:
            return connection.pending.deadline
        if connection.connected and not connection.closing:
            return min(connection.next_poll,
                       connection.target_sent + self.settings.tx_period)
        return connection.next_poll

    # -- exchanges ---------------------------------------------------------------
    def _send(self, now: float, kind: str, data: bytes, **extra) -> None:
        connection = self._connection
        # No sequence numbers: anything unsolicited since the last reply is discarded so
        # that it cannot be taken for the reply to this command.
        if connection.stray:
            lines = sum(1 for _ in connection.reader.feed(bytes(connection.stray)))
            with self._host.counters() as counts:
                counts.frames_bad += lines or 1
            connection.stray.clear()
        connection.reader.clear()
        self._host.write(data)
        connection.pending = _Exchange(kind, data, now, now + self.settings.reply_timeout,
                                       **extra)

    def _take_reply(self, now: float, data: bytes) -> None:
        connection = self._connection
        for line in connection.reader.feed(data):
            if line is None or line == '':
                with self._host.counters() as counts:
                    counts.frames_bad += 1
                self._host.report_error(
                    f'bad or empty reply to {connection.pending.data!r}')
                self._complete(now, None)
            else:
                self._complete(now, line)
            return  # what came with the reply is not for the next command

    def _start_next(self, now: float) -> None:
        connection = self._connection
        if connection.closing:
            if connection.connected and not connection.stop_sent:
                connection.stop_sent = True
                self._send(now, 'stop', rosarduino.encode_motor_speeds(0, 0))
            else:
                connection.closed = True
            return
        if connection.connected:
            if not connection.commands:
                commands, _ = self._host.take_commands()
                connection.commands.extend(commands)
                if connection.replay_pid is not None:
                    connection.commands.append(connection.replay_pid)
                    connection.replay_pid = None
            if connection.commands:
                command = connection.commands.popleft()
                if isinstance(command, protocol.Stop):
                    data = rosarduino.encode_motor_speeds(0, 0)
                elif isinstance(command, protocol.ResetCounters):
                    data = rosarduino.encode_reset_encoders()
                else:
                    data = command[1]
                    if command[0] == 'pid':
                        self._host.pid_result('sent')
                self._send(now, 'command', data, command=command)
                return
            target = self._host.current_target(now)
            pid_rate = self.settings.pid_rate
            frame_target = (rosarduino.counts_per_frame(target[0], pid_rate),
                            rosarduino.counts_per_frame(target[1], pid_rate))
            if frame_target != connection.sent_target or \
                    now - connection.target_sent >= self.settings.tx_period:
                connection.target_sent = now
                self._send(now, 'target', rosarduino.encode_motor_speeds(*frame_target),
                           frame_target=frame_target)
                return
        if now >= connection.next_poll:
            # Never two polls back to back (after a timeout): a tiny interval would turn
            # one count of quantisation into a velocity spike.
            period = 1.0 / self.settings.sample_rate
            connection.next_poll = max(connection.next_poll + period, now + 0.5 * period)
            self._send(now, 'poll', rosarduino.encode_read_encoders())

    def _ok(self, exchange: _Exchange, reply: Optional[str]) -> bool:
        if reply is None:
            return False
        if reply != rosarduino.OK_REPLY:
            with self._host.counters() as counts:
                counts.frames_bad += 1
            self._host.report_error(f'unexpected reply {reply!r} to {exchange.data!r}')
            return False
        with self._host.counters() as counts:
            counts.frames_ok += 1
        return True

    def _complete(self, now: float, reply: Optional[str]) -> None:
        connection = self._connection
        exchange, connection.pending = connection.pending, None
        if exchange.kind == 'poll':
            self._on_reading(exchange, now, reply)
            return
        ok = self._ok(exchange, reply)
        if exchange.kind == 'stop':
            connection.closed = True
        elif exchange.kind == 'target':
            if ok:
                connection.last_valid = now
                connection.sent_target = exchange.frame_target
        else:
            command = exchange.command
            is_pid = isinstance(command, tuple) and command[0] == 'pid'
            if ok:
                connection.last_valid = now
                if is_pid:
                    self._host.pid_result('acknowledged')
                if isinstance(command, protocol.ResetCounters):
                    # Counted from zero again: keep the samples continuous.
                    self._compat_left.rebase(0)
                    self._compat_right.rebase(0)
                    self._last_counts = (0, 0)
            elif is_pid:
                self._host.pid_result('refused: no OK')

    def _on_reading(self, exchange: _Exchange, now: float, reply: Optional[str]) -> None:
        connection = self._connection
        counts = None if reply is None else rosarduino.parse_encoder_reply(reply)
        if reply is not None and counts is None:
            with self._host.counters() as counters:
                counters.frames_bad += 1
            self._host.report_error(f'malformed encoder reply {reply!r}')
        if counts is None:
            return
        with self._host.counters() as counters:
            counters.frames_ok += 1
        connection.last_valid = now
        connection.last_sample = now
        left, right = self._continue(counts, not connection.connected, now)
        if not connection.connected:
            connection.connected = True
            self._host.reached_ok()
            self._host.identify('ROSArduinoBridge', None)
        self._host.set_state(LinkState.OK)
        self._host.deliver(EncoderSample(
            host_time=now, time=0.5 * (exchange.sent_at + now), left=left, right=right,
            raw_time_us=0, raw_left=counts[0], raw_right=counts[1], seq=-1, status=0,
            epoch=0, gap=0))

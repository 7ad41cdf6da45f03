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
than before, a reset while connected.
"""

import math
import time
from typing import Optional, Tuple, TYPE_CHECKING

import serial

from wmr_backstepping.core.odometry import CounterUnwrapper
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware import rosarduino
from wmr_backstepping.hardware.link_types import (
    EncoderSample, LinkLost, LinkSession, LinkState, PidGains, READ_TIMEOUT)

if TYPE_CHECKING:  # link imports this module: no import at run time
    from wmr_backstepping.hardware.link import SerialLink

#: No reading for this long, then counters back near zero: the board restarted [s].
RESET_SILENCE = 0.25


class RosArduinoSession(LinkSession):
    """
    Speaks ROSArduinoBridge's protocol for a :class:`~wmr_backstepping.hardware.link.SerialLink`.

    The counters' continuity (their unwrapping) carries over a reconnect, rebased
    on each connection's first reading.
    """

    def __init__(self, link: 'SerialLink') -> None:
        """Create the session of ``link``: no counter read yet."""
        super().__init__(link)
        self._compat_left = CounterUnwrapper(link.counter_bits)
        self._compat_right = CounterUnwrapper(link.counter_bits)
        self._last_counts: Optional[Tuple[int, int]] = None  # raw, on any connection
        self._last_counts_at = -math.inf
        self.restarts = 0  # restarts seen while connected (after a silence)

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
                with self._link._lock:
                    self._link._mcu_resets += 1
                    self._link._last_error = 'MCU reset detected; odometry continued'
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

    def _transact(self, port: serial.SerialBase, reader: rosarduino.LineReader,
                  command: bytes) -> Optional[str]:
        link = self._link
        # No sequence numbers: discard anything unsolicited so it cannot be
        # taken for the reply to this command.
        stray = link._read(port, 0.0)
        if stray:
            link._count('_frames_bad', sum(1 for _ in reader.feed(stray)) or 1)
        reader.clear()
        link._write(port, command)
        deadline = time.monotonic() + link.reply_timeout
        while time.monotonic() < deadline:
            for line in reader.feed(link._read(port)):
                if line is None or line == '':
                    link._count('_frames_bad')
                    link._error(f'bad or empty reply to {command!r}')
                    return None
                return line
        link._count('_timeouts')
        link._error(f'no reply to {command!r} within {link.reply_timeout} s')
        return None

    def _expect_ok(self, port: serial.SerialBase, reader: rosarduino.LineReader,
                   command: bytes) -> bool:
        link = self._link
        reply = self._transact(port, reader, command)
        if reply is None:
            return False
        if reply != rosarduino.OK_REPLY:
            link._count('_frames_bad')
            link._error(f'unexpected reply {reply!r} to {command!r}')
            return False
        link._count('_frames_ok')
        return True

    def serve(self, port: serial.SerialBase) -> None:
        """
        Send queued commands and targets, and poll the encoders, until closed.

        :param port: the port the link opened
        :raises LinkLost: no valid reply for ``reconnect_timeout``
        """
        link = self._link
        reader = rosarduino.LineReader()
        start = time.monotonic()
        last_valid = start
        last_sample: Optional[float] = None
        sent_target: Optional[Tuple[int, int]] = None
        target_sent = -math.inf
        poll_period = 1.0 / link.sample_rate
        next_poll = start
        connected = False
        pid = link._begin_session()
        if pid is not None:
            with link._lock:
                link._commands.append(self.pid_message(pid))
        while True:
            now = time.monotonic()
            if link._closing.is_set():
                if connected:
                    self._expect_ok(port, reader, rosarduino.encode_motor_speeds(0, 0))
                return
            if connected:
                commands, _ = link._take_commands()
                for command in commands:
                    if isinstance(command, protocol.Stop):
                        data = rosarduino.encode_motor_speeds(0, 0)
                    elif isinstance(command, protocol.ResetCounters):
                        data = rosarduino.encode_reset_encoders()
                    else:
                        data = command[1]
                    is_pid = isinstance(command, tuple) and command[0] == 'pid'
                    if is_pid:
                        link._pid_result('sent')
                    if self._expect_ok(port, reader, data):
                        last_valid = time.monotonic()
                        if is_pid:
                            link._pid_result('acknowledged')
                        if isinstance(command, protocol.ResetCounters):
                            # Counted from zero again: keep the samples continuous.
                            self._compat_left.rebase(0)
                            self._compat_right.rebase(0)
                            self._last_counts = (0, 0)
                    elif is_pid:
                        link._pid_result('refused: no OK')
                target = link._current_target(now)
                frame_target = (rosarduino.counts_per_frame(target[0], link.pid_rate),
                                rosarduino.counts_per_frame(target[1], link.pid_rate))
                if frame_target != sent_target or now - target_sent >= link.tx_period:
                    if self._expect_ok(port, reader, rosarduino.encode_motor_speeds(
                            *frame_target)):
                        last_valid = time.monotonic()
                        sent_target = frame_target
                    target_sent = now
            # The exchanges above may have blocked for a reply timeout: read the
            # clock again rather than reuse ``now``.
            if time.monotonic() >= next_poll:
                sent_at = time.monotonic()
                # Never two polls back to back (after a timeout): a tiny interval
                # would turn one count of quantisation into a velocity spike.
                next_poll = max(next_poll + poll_period, sent_at + 0.5 * poll_period)
                reply = self._transact(port, reader, rosarduino.encode_read_encoders())
                received_at = time.monotonic()
                counts = None if reply is None else rosarduino.parse_encoder_reply(reply)
                if reply is not None and counts is None:
                    link._count('_frames_bad')
                    link._error(f'malformed encoder reply {reply!r}')
                if counts is not None:
                    link._count('_frames_ok')
                    last_valid = received_at
                    last_sample = received_at
                    left, right = self._continue(counts, not connected, received_at)
                    if not connected:
                        connected = True
                        link._reached_ok = True
                        with link._lock:
                            link._firmware = 'ROSArduinoBridge'
                    link._set_state(LinkState.OK)
                    link._deliver(EncoderSample(
                        host_time=received_at, time=0.5 * (sent_at + received_at),
                        left=left, right=right,
                        raw_time_us=0, raw_left=counts[0], raw_right=counts[1], seq=-1,
                        status=0, epoch=0, gap=0))
            now = time.monotonic()
            if now - last_valid > link.reconnect_timeout:
                raise LinkLost(f'no valid reply for {now - last_valid:.2f} s')
            if connected and now - (last_sample or start) > link.stale_timeout:
                link._set_state(LinkState.STALE)
            link._closing.wait(max(0.0, min(next_poll - time.monotonic(), READ_TIMEOUT)))

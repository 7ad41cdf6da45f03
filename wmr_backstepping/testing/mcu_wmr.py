"""
The wmr firmware mirrored in Python: our COBS/CRC protocol and its PID speed loop.

Behaves as ``firmware/`` does (``docs/serial_protocol.md``): the version
handshake, wheel targets, STOP, counter zeroing, PID and configuration
commands with their ACKs, periodic encoder reports and the host-silence
watchdog.  It exchanges bytes, not a transport: ``emulator`` carries them.
"""

import math
import random
from typing import Callable, Dict, List, Set, Tuple

from wmr_backstepping.core.wheel_pid import WheelLoop
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware.protocol import AckResult, StatusFlag
from wmr_backstepping.testing.emulated_robot import EmulatedRobot
from wmr_backstepping.testing.mcu_common import wrap_int32

FIRMWARE_VERSION = (1, 0)


class WmrMcu:
    """The wmr firmware's behaviour, mirrored from ``firmware/``."""

    board = protocol.Board.EMULATOR

    def __init__(self, robot: EmulatedRobot, rng: random.Random, sample_period: float,
                 watchdog: float, pid_period: float, clock_start_us: int,
                 counter_start: int) -> None:
        """
        Boot the firmware over ``robot``.

        :param robot: the wheels it drives and counts
        :param rng: random source (boot ids)
        :param sample_period: encoder report period until the host sets it [s]
        :param watchdog: host-silence timeout until the host sets it [s]
        :param pid_period: PID loop period [s]
        :param clock_start_us: MCU clock at the first boot [us]
        :param counter_start: counters at the first boot
        """
        self.robot = robot
        self.rng = rng
        self.sample_period = sample_period
        self.watchdog = watchdog
        self.pid_period = pid_period
        self.gains = robot.params.default_gains()
        self.parser = protocol.FrameParser()
        self.pids = (WheelLoop(), WheelLoop())
        self._clock_start_us = clock_start_us
        self._counter_start = counter_start
        self.answer_hello = True  # fault injection: False ignores HELLO (not greeted)
        self.unsupported: Set[int] = set()  # fault injection: types answered UNSUPPORTED
        self.unanswered: Set[int] = set()  # fault injection: types read, dropped, unanswered
        self.dropped_commands: Dict[int, int] = {}  # type -> how many were dropped
        self.boot(0.0, first=True)

    # -- state ---------------------------------------------------------------
    def boot(self, now: float, first: bool = False) -> None:
        """
        (Re)boot: counters, clock, sequence and targets restart; motors off.

        :param now: emulation time [s]
        :param first: the power-on boot (clock and counters at their start values)
        """
        self.boot_time = now
        self.boot_id = self.rng.randrange(1, 0x10000)
        self.clock_offset_us = self._clock_start_us if first else 0
        left, right = self.robot.counts()
        start = self._counter_start if first else 0
        self.count_offset = (left - start, right - start)
        self.last_counts = (start, start)
        self.seq = 0
        self.targets = (0, 0)
        self.greeted = False
        self.watchdog_tripped = False
        self.last_rx = now
        self.saturated = False
        self.rx_errors = 0
        self.parser = protocol.FrameParser()
        for pid in self.pids:
            pid.reset()
        self.pwm = (0.0, 0.0)
        self.next_pid = now + self.pid_period
        self.next_sample = now + self.sample_period

    def counts(self) -> Tuple[int, int]:
        """Return the (left, right) counters, unwrapped, since the last boot or zeroing."""
        left, right = self.robot.counts()
        return (left - self.count_offset[0], right - self.count_offset[1])

    def time_us(self, now: float) -> int:
        """Return the MCU clock at emulation time ``now`` [us], wrapping at 2**32."""
        return (self.clock_offset_us + int(round((now - self.boot_time) * 1e6))) % (1 << 32)

    def status(self) -> int:
        """Return the :class:`~wmr_backstepping.hardware.protocol.StatusFlag` bits."""
        flags = StatusFlag.NONE
        if not self.greeted:
            flags |= StatusFlag.BOOT
        if self.watchdog_tripped:
            flags |= StatusFlag.WATCHDOG
        if self.saturated:
            flags |= StatusFlag.SATURATED
        return int(flags)

    def _frame(self, message: protocol.Message) -> Tuple[bytes, bool]:
        frame = protocol.encode(message, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        return frame, isinstance(message, protocol.EncoderReport)

    def sample(self, now: float, extra_flags: int = 0) -> Tuple[bytes, bool]:
        """
        Encode an encoder report.

        :param now: emulation time [s]
        :param extra_flags: status bits added to the report's
        :returns: (frame, True): the frame, flagged as a report
        """
        left, right = self.counts()
        report = protocol.EncoderReport(
            time_us=self.time_us(now), left=wrap_int32(left), right=wrap_int32(right),
            status=self.status() | extra_flags, rx_errors=self.rx_errors & 0xFF)
        return self._frame(report)

    # -- input ---------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> List[Tuple[bytes, bool]]:
        """
        Take bytes from the host and answer the frames they complete.

        :param data: bytes as received
        :param now: emulation time [s]
        :returns: (frame, is_report) pairs to send
        """
        out: List[Tuple[bytes, bool]] = []
        before = self.parser.stats.bad_frames
        for packet in self.parser.feed(data):
            out.extend(self._handle(packet, now))
        self.rx_errors += self.parser.stats.bad_frames - before
        return out

    def _ack(self, packet: protocol.Packet, result: AckResult) -> Tuple[bytes, bool]:
        return self._frame(protocol.Ack(cmd_type=int(packet.msg_type), cmd_seq=packet.seq,
                                        result=int(result)))

    def _handle(self, packet: protocol.Packet, now: float) -> List[Tuple[bytes, bool]]:
        message = packet.message
        if int(packet.msg_type) & 0x80:
            self.rx_errors += 1  # an MCU -> host type sent to the MCU
            return []
        self.last_rx = now
        if int(packet.msg_type) in self.unsupported:
            return [self._ack(packet, AckResult.UNSUPPORTED)]
        if int(packet.msg_type) in self.unanswered:
            kind = int(packet.msg_type)
            self.dropped_commands[kind] = self.dropped_commands.get(kind, 0) + 1
            return []
        if isinstance(message, protocol.Hello):
            if not self.answer_hello:
                return []
            if message.host_version == protocol.PROTOCOL_VERSION:
                self.greeted = True
            return [self._frame(protocol.HelloReply(
                protocol_version=protocol.PROTOCOL_VERSION, fw_major=FIRMWARE_VERSION[0],
                fw_minor=FIRMWARE_VERSION[1], board=int(self.board), boot_id=self.boot_id,
                sample_period_ms=int(round(self.sample_period * 1000)),
                watchdog_ms=int(round(self.watchdog * 1000)), time_us=self.time_us(now)))]
        if isinstance(message, protocol.SetSpeed):
            self.targets = (message.left, message.right)
            self.watchdog_tripped = False
            return []
        if isinstance(message, protocol.Stop):
            self._stop()
            return [self._ack(packet, AckResult.OK)]
        if isinstance(message, protocol.ResetCounters):
            sample = self.sample(now, int(StatusFlag.COUNTERS_ZEROED))
            left, right = self.robot.counts()
            self.count_offset = (left, right)
            self.last_counts = (0, 0)
            return [sample, self._ack(packet, AckResult.OK)]
        if isinstance(message, protocol.SetPid):
            gains = (message.kp, message.ki, message.kd, message.kf)
            if not all(math.isfinite(g) and g >= 0.0 for g in gains):
                return [self._ack(packet, AckResult.BAD_ARG)]
            self.gains = message
            return [self._ack(packet, AckResult.OK)]
        if isinstance(message, protocol.SetConfig):
            if not (5 <= message.sample_period_ms <= 1000 and 50 <= message.watchdog_ms <= 10000):
                return [self._ack(packet, AckResult.BAD_ARG)]
            self.sample_period = message.sample_period_ms / 1000.0
            self.watchdog = message.watchdog_ms / 1000.0
            self.next_sample = now + self.sample_period
            return [self._ack(packet, AckResult.OK)]
        return [self._ack(packet, AckResult.UNSUPPORTED)]

    def _stop(self) -> None:
        self.targets = (0, 0)
        for pid in self.pids:
            pid.reset()
        self.pwm = (0.0, 0.0)

    # -- periodic ------------------------------------------------------------
    def next_event(self) -> float:
        """Return the emulation time of the next PID tick or report [s]."""
        return min(self.next_pid, self.next_sample)

    def run_due(self, now: float, advance: Callable[[float], None]) -> List[Tuple[bytes, bool]]:
        """Run the PID ticks and samples due by ``now``; ``advance(t)`` moves physics to t."""
        out: List[Tuple[bytes, bool]] = []
        while self.next_event() <= now:
            if self.next_pid <= self.next_sample:
                advance(self.next_pid)
                self._pid_tick(self.next_pid)
                self.next_pid += self.pid_period
            else:
                advance(self.next_sample)
                out.append(self.sample(self.next_sample))
                self.next_sample += self.sample_period
        return out

    def _pid_tick(self, now: float) -> None:
        if now - self.last_rx > self.watchdog and not self.watchdog_tripped:
            self.watchdog_tripped = True
            self._stop()
        counts = self.counts()
        gains = self.gains
        pwm = []
        saturated = False
        for index, pid in enumerate(self.pids):
            measured = (counts[index] - self.last_counts[index]) / self.pid_period
            output, wheel_saturated = pid.step(float(self.targets[index]), measured,
                                               self.pid_period, gains)
            saturated = saturated or wheel_saturated
            pwm.append(output)
        self.last_counts = counts
        self.saturated = saturated
        self.pwm = (pwm[0], pwm[1])

"""
ROSArduinoBridge's firmware mirrored in Python: ASCII commands, 30 Hz incremental PID.

Answers the commands ``rosarduino`` encodes (read and reset encoders, motor
speeds and raw PWM, PID gains, baud), stops the motors when no motor command
came for ``AUTO_STOP_INTERVAL``, and can be told to lose, blank or corrupt its
replies.
It exchanges bytes, not a transport: ``emulator`` carries them.
"""

import math
import random
from typing import Callable, Dict, List, Optional, Tuple

from wmr_backstepping.core.wheel_pid import WheelLoop
from wmr_backstepping.hardware import rosarduino
from wmr_backstepping.testing.emulated_robot import EmulatedRobot, MAX_PWM
from wmr_backstepping.testing.mcu_common import wrap_int32

#: After a reboot (not the power-on one) the bootloader ignores the host this long [s].
BOOT_SILENCE = 0.5


class RosArduinoMcu:
    """ROSArduinoBridge's behaviour: ASCII commands, 30 Hz incremental PID."""

    def __init__(self, robot: EmulatedRobot, counter_start: int,
                 rng: Optional[random.Random] = None, corrupt_rate: float = 0.0) -> None:
        """
        Boot the firmware over ``robot``.

        :param robot: the wheels it drives and counts
        :param counter_start: counters at the first boot
        :param rng: random source of the corruption
        :param corrupt_rate: probability that a reply's line end is corrupted (the
            host waits for it until its reply timeout)
        """
        self.robot = robot
        self.pid_period = 1.0 / rosarduino.PID_RATE
        self.gains = (20, 12, 0, 50)  # Kp, Kd, Ki, Ko: that firmware's defaults
        # The wheels' memory; this firmware's own law below, not WheelLoop.step's.
        self.pids = (WheelLoop(), WheelLoop())
        self._counter_start = counter_start
        self.boot(0.0, first=True)
        self.drop_replies = 0
        self.empty_replies = 0
        # Fault injection: replies to lose, by command letter ('m', 'e', ...).
        self.drop_replies_to: Dict[str, int] = {}
        self.rng = rng or random.Random()
        self.corrupt_rate = corrupt_rate
        self.corrupted_replies = 0

    def boot(self, now: float, first: bool = False) -> None:
        """
        (Re)boot: counters and targets restart; motors off.

        :param now: emulation time [s]
        :param first: the power-on boot (counters at their start value)
        """
        left, right = self.robot.counts()
        start = self._counter_start if first else 0
        self.count_offset = (left - start, right - start)
        self.last_counts = (start, start)
        self.targets = (0, 0)
        self.moving = False
        self.last_motor_command = now
        self.buffer = bytearray()
        for pid in self.pids:
            pid.reset()
        self.pwm = (0.0, 0.0)
        self.next_pid = now + self.pid_period
        self.watchdog_tripped = False
        # A reboot runs the bootloader first: deaf for BOOT_SILENCE.
        self.deaf_until = now if first else now + BOOT_SILENCE

    def counts(self) -> Tuple[int, int]:
        """Return the (left, right) counters, unwrapped, since the last boot or reset."""
        left, right = self.robot.counts()
        return (left - self.count_offset[0], right - self.count_offset[1])

    def receive(self, data: bytes, now: float) -> List[Tuple[bytes, bool]]:
        """
        Take bytes from the host and answer each command line they complete.

        :param data: bytes as received
        :param now: emulation time [s]
        :returns: (reply line, is_report) pairs to send; a reply counts as a
            report when it is a reading (or an injected empty line)
        """
        out: List[Tuple[bytes, bool]] = []
        if now < self.deaf_until:
            return out
        for byte in data:
            if byte == 0x0D:
                line = bytes(self.buffer).decode('ascii', 'replace')
                reply = self._command(line, now)
                self.buffer.clear()
                letter = line.strip()[:1]
                if self.drop_replies_to.get(letter, 0) > 0:
                    self.drop_replies_to[letter] -= 1
                elif self.drop_replies > 0:
                    self.drop_replies -= 1
                elif self.empty_replies > 0:
                    self.empty_replies -= 1
                    out.append((b'\r\n', True))
                else:
                    ending = b'\r\n'
                    if self.corrupt_rate and self.rng.random() < self.corrupt_rate:
                        self.corrupted_replies += 1
                        ending = b'\r\x8a'  # the LF hit by a bit error: no line end
                    out.append((reply.encode('ascii') + ending, reply[:1] == '-'
                                or reply[:1].isdigit()))
            elif len(self.buffer) < 64:
                self.buffer.append(byte)
        return out

    def _command(self, line: str, now: float) -> str:
        parts = line.strip().split(' ')
        command, args = parts[0], [p for p in parts[1:] if p]
        try:
            if command == 'e':
                left, right = self.counts()
                return f'{wrap_int32(left)} {wrap_int32(right)}'
            if command == 'b':
                return str(rosarduino.DEFAULT_BAUD)
            if command == 'r':
                left, right = self.robot.counts()
                self.count_offset = (left, right)
                self.last_counts = (0, 0)
                return rosarduino.OK_REPLY
            if command == 'm':
                self.last_motor_command = now
                self.watchdog_tripped = False
                self.targets = (int(args[0]), int(args[1]))
                self.moving = self.targets != (0, 0)
                if not self.moving:
                    for pid in self.pids:
                        pid.reset()
                    self.pwm = (0.0, 0.0)
                return rosarduino.OK_REPLY
            if command == 'o':
                self.last_motor_command = now
                self.moving = False
                self.pwm = (float(int(args[0])), float(int(args[1])))
                return rosarduino.OK_REPLY
            if command == 'u':
                gains = tuple(int(v) for v in args[0].split(':'))
                if len(gains) != 4 or gains[3] == 0:
                    return 'Invalid Command'
                self.gains = gains
                return rosarduino.OK_REPLY
        except (IndexError, ValueError):
            pass
        return 'Invalid Command'

    def next_event(self) -> float:
        """Return the emulation time of the next PID tick [s]."""
        return self.next_pid

    def run_due(self, now: float, advance: Callable[[float], None]) -> List[Tuple[bytes, bool]]:
        """
        Run the PID ticks due by ``now``; ``advance(t)`` moves physics to t.

        :param now: emulation time [s]
        :param advance: moves the physics to a given time
        :returns: nothing to send (this firmware only answers)
        """
        while self.next_pid <= now:
            advance(self.next_pid)
            self._pid_tick(self.next_pid)
            self.next_pid += self.pid_period
        return []

    def _pid_tick(self, now: float) -> None:
        if now - self.last_motor_command > rosarduino.AUTO_STOP_INTERVAL:
            if not self.watchdog_tripped:
                self.watchdog_tripped = True
                self.moving = False
                self.pwm = (0.0, 0.0)
        counts = self.counts()
        if self.moving:
            kp, kd, ki, ko = self.gains
            pwm = []
            for index, pid in enumerate(self.pids):
                measured = counts[index] - self.last_counts[index]  # counts per frame
                error = self.targets[index] - measured
                step = (kp * error - kd * (measured - pid.last_measured) + pid.integral) / ko
                pid.last_measured = measured
                output = pid.output + step  # incremental form: P acts like I
                if abs(output) >= MAX_PWM:
                    output = math.copysign(MAX_PWM, output)
                else:
                    pid.integral += ki * error
                pid.output = output
                pwm.append(output)
            self.pwm = (pwm[0], pwm[1])
        else:
            for index, pid in enumerate(self.pids):
                pid.reset()
                pid.last_measured = counts[index] - self.last_counts[index]
        self.last_counts = counts

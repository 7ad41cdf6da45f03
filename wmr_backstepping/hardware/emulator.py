"""
Emulated Arduino: the robot's firmware and wheels, reachable over a pty or TCP.

It speaks the wmr protocol (``docs/serial_protocol.md``) or ROSArduinoBridge's,
behind a real serial device (a pty, optionally behind a stable symlink) or a
TCP listener on 127.0.0.1, so the host side is tested through the same
pyserial code paths as a real robot.  Each wheel is a first-order motor
driven by the firmware's PID speed loop, the body a unicycle.  Faults can be
injected: garbage bytes, dropped frames, an MCU reset, a disconnect followed
by a reconnect.

Run it as ``emulated_arduino`` or ``python -m wmr_backstepping.hardware.emulator``;
it prints ``emulated_arduino: url <url>`` and then reads commands from stdin
(``garbage N``, ``drop N``, ``reset``, ``disconnect SECONDS``, ``pose``, ``quit``).
"""

import argparse
import dataclasses
import errno
import math
import os
import pty
import random
import select
import signal
import socket
import sys
import threading
import time
import tty
from typing import Callable, List, Optional, Sequence, Tuple

from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware import rosarduino
from wmr_backstepping.hardware.protocol import AckResult, StatusFlag

PROTOCOLS = ('wmr', 'rosarduino')
FIRMWARE_VERSION = (1, 0)
MAX_PWM = 255.0
# Longest pose-integration substep inside one control interval [s].
POSE_SUBSTEP = 0.002
# Falling further behind the wall clock than this [s] skips time instead of catching up.
MAX_LAG = 0.5


@dataclasses.dataclass(frozen=True)
class RobotParams:
    """
    Physical parameters of the emulated robot.

    :param wheel_radius: [m]
    :param track: distance between wheels [m]
    :param ticks_per_turn: encoder pulses per wheel turn
    :param quadrature_factor: counts per pulse
    :param max_wheel_speed: steady wheel speed at full PWM [rad/s]
    :param motor_time_constant: first-order motor time constant [s]
    """

    wheel_radius: float = 0.035
    track: float = 0.20
    ticks_per_turn: int = 600
    quadrature_factor: int = 4
    max_wheel_speed: float = 25.0
    motor_time_constant: float = 0.08

    def __post_init__(self) -> None:
        """Validate."""
        for name in ('wheel_radius', 'track', 'max_wheel_speed', 'motor_time_constant'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be > 0, got {value!r}')
        if self.ticks_per_turn <= 0:
            raise ValueError(f'ticks_per_turn must be > 0, got {self.ticks_per_turn!r}')
        if self.quadrature_factor not in (1, 2, 4):
            raise ValueError('quadrature_factor must be 1, 2 or 4, '
                             f'got {self.quadrature_factor!r}')

    @property
    def counts_per_rad(self) -> float:
        """Return decoded encoder counts per wheel radian."""
        return self.ticks_per_turn * self.quadrature_factor / (2.0 * math.pi)

    def default_gains(self) -> protocol.SetPid:
        """
        Return PID gains suited to these motors (error in counts/s, output PWM).

        :returns: gains with a feed-forward matching the motor's static gain
        """
        static_gain = self.max_wheel_speed * self.counts_per_rad / MAX_PWM  # counts/s per PWM
        kf = 1.0 / static_gain
        return protocol.SetPid(kp=0.5 * kf, ki=0.5 * kf / self.motor_time_constant,
                               kd=0.0, kf=kf)


class WheelMotor:
    """First-order wheel motor: speed relaxes to max_speed * pwm / 255."""

    def __init__(self, max_speed: float, time_constant: float) -> None:
        """
        Create a motor at rest.

        :param max_speed: steady speed at full PWM [rad/s]
        :param time_constant: [s]
        """
        self.max_speed = max_speed
        self.time_constant = time_constant
        self.speed = 0.0  # [rad/s]
        self.angle = 0.0  # [rad]

    def advance(self, pwm: float, dt: float) -> None:
        """
        Advance exactly under a PWM held constant.

        :param pwm: -255..255
        :param dt: [s]
        """
        steady = self.max_speed * pwm / MAX_PWM
        decay = math.exp(-dt / self.time_constant)
        self.angle += steady * dt + (self.speed - steady) * self.time_constant * (1.0 - decay)
        self.speed = steady + (self.speed - steady) * decay


class EmulatedRobot:
    """Two wheel motors and the unicycle body they carry (ground truth)."""

    def __init__(self, params: RobotParams) -> None:
        """
        Create a robot at the origin.

        :param params: physical parameters
        """
        self.params = params
        self.left = WheelMotor(params.max_wheel_speed, params.motor_time_constant)
        self.right = WheelMotor(params.max_wheel_speed, params.motor_time_constant)
        self.x = 0.0
        self.y = 0.0
        self.yaw = 0.0

    def advance(self, pwm_left: float, pwm_right: float, dt: float) -> None:
        """
        Advance wheels and body under constant PWM.

        :param pwm_left: -255..255
        :param pwm_right: -255..255
        :param dt: [s]
        """
        steps = max(1, int(math.ceil(dt / POSE_SUBSTEP)))
        h = dt / steps
        radius = self.params.wheel_radius
        for _ in range(steps):
            left0, right0 = self.left.angle, self.right.angle
            self.left.advance(pwm_left, h)
            self.right.advance(pwm_right, h)
            distance = 0.5 * radius * ((self.right.angle - right0) + (self.left.angle - left0))
            dyaw = radius * ((self.right.angle - right0) - (self.left.angle - left0)) \
                / self.params.track
            mid = self.yaw + 0.5 * dyaw
            self.x += distance * math.cos(mid)
            self.y += distance * math.sin(mid)
            self.yaw += dyaw

    def counts(self) -> Tuple[int, int]:
        """
        Return the quadrature counts since the robot was built.

        :returns: (left, right), floor of angle times counts per radian
        """
        cpr = self.params.counts_per_rad
        return (math.floor(self.left.angle * cpr), math.floor(self.right.angle * cpr))

    def body_velocity(self) -> Tuple[float, float]:
        """
        Return the true body velocities.

        :returns: (u [m/s], w [rad/s])
        """
        radius = self.params.wheel_radius
        return (0.5 * radius * (self.right.speed + self.left.speed),
                radius * (self.right.speed - self.left.speed) / self.params.track)


def _wrap_int32(value: int) -> int:
    return ((value + (1 << 31)) % (1 << 32)) - (1 << 31)


class _Pid:
    """One wheel's speed loop; error in counts/s (wmr) or counts/frame (rosarduino)."""

    def __init__(self) -> None:
        self.integral = 0.0
        self.last_measured = 0.0
        self.output = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self.output = 0.0


class _WmrMcu:
    """The wmr firmware's behaviour, mirrored from ``firmware/``."""

    board = protocol.Board.EMULATOR

    def __init__(self, robot: EmulatedRobot, rng: random.Random, sample_period: float,
                 watchdog: float, pid_period: float, clock_start_us: int,
                 counter_start: int) -> None:
        self.robot = robot
        self.rng = rng
        self.sample_period = sample_period
        self.watchdog = watchdog
        self.pid_period = pid_period
        self.gains = robot.params.default_gains()
        self.parser = protocol.FrameParser()
        self.pids = (_Pid(), _Pid())
        self._clock_start_us = clock_start_us
        self._counter_start = counter_start
        self.boot(0.0, first=True)

    # -- state ---------------------------------------------------------------
    def boot(self, now: float, first: bool = False) -> None:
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
        left, right = self.robot.counts()
        return (left - self.count_offset[0], right - self.count_offset[1])

    def time_us(self, now: float) -> int:
        return (self.clock_offset_us + int(round((now - self.boot_time) * 1e6))) % (1 << 32)

    def status(self) -> int:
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
        left, right = self.counts()
        report = protocol.EncoderReport(
            time_us=self.time_us(now), left=_wrap_int32(left), right=_wrap_int32(right),
            status=self.status() | extra_flags, rx_errors=self.rx_errors & 0xFF)
        return self._frame(report)

    # -- input ---------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> List[Tuple[bytes, bool]]:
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
        if isinstance(message, protocol.Hello):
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
            target = float(self.targets[index])
            measured = (counts[index] - self.last_counts[index]) / self.pid_period
            if target == 0.0:
                pid.reset()
                pid.last_measured = measured
                pwm.append(0.0)
                continue
            error = target - measured
            derivative = (measured - pid.last_measured) / self.pid_period
            pid.last_measured = measured
            unclamped = (gains.kf * target + gains.kp * error + pid.integral
                         - gains.kd * derivative)
            output = max(-MAX_PWM, min(MAX_PWM, unclamped))
            if output == unclamped or (output > 0) != (error > 0):
                # Integrate only when not pushing further into saturation.
                integral = pid.integral + gains.ki * error * self.pid_period
                pid.integral = max(-MAX_PWM, min(MAX_PWM, integral))
            else:
                saturated = True
            pwm.append(output)
        self.last_counts = counts
        self.saturated = saturated
        self.pwm = (pwm[0], pwm[1])


class _RosArduinoMcu:
    """ROSArduinoBridge's behaviour: ASCII commands, 30 Hz incremental PID."""

    def __init__(self, robot: EmulatedRobot, counter_start: int) -> None:
        self.robot = robot
        self.pid_period = 1.0 / rosarduino.PID_RATE
        self.gains = (20, 12, 0, 50)  # Kp, Kd, Ki, Ko: that firmware's defaults
        self.pids = (_Pid(), _Pid())
        self._counter_start = counter_start
        self.boot(0.0, first=True)
        self.drop_replies = 0
        self.empty_replies = 0

    def boot(self, now: float, first: bool = False) -> None:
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

    def counts(self) -> Tuple[int, int]:
        left, right = self.robot.counts()
        return (left - self.count_offset[0], right - self.count_offset[1])

    def receive(self, data: bytes, now: float) -> List[Tuple[bytes, bool]]:
        out: List[Tuple[bytes, bool]] = []
        for byte in data:
            if byte == 0x0D:
                reply = self._command(bytes(self.buffer).decode('ascii', 'replace'), now)
                self.buffer.clear()
                if self.drop_replies > 0:
                    self.drop_replies -= 1
                elif self.empty_replies > 0:
                    self.empty_replies -= 1
                    out.append((b'\r\n', True))
                else:
                    out.append((reply.encode('ascii') + b'\r\n', reply[:1] == '-'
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
                return f'{_wrap_int32(left)} {_wrap_int32(right)}'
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
        return self.next_pid

    def run_due(self, now: float, advance: Callable[[float], None]) -> List[Tuple[bytes, bool]]:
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


class _PtyTransport:
    """A pty whose slave is the emulated serial device, optionally behind a symlink."""

    def __init__(self, link_path: Optional[str]) -> None:
        self.link_path = link_path
        self.master: Optional[int] = None
        self.slave: Optional[int] = None
        self.slave_name = ''

    @property
    def url(self) -> str:
        return self.link_path or self.slave_name

    def listen(self) -> None:
        master, slave = pty.openpty()
        # Raw now, before any host opens it: no echo of our output back to us.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave
        self.slave_name = os.ttyname(slave)
        if self.link_path:
            temporary = f'{self.link_path}.{os.getpid()}.tmp'
            if os.path.lexists(temporary):
                os.unlink(temporary)
            os.symlink(self.slave_name, temporary)
            os.replace(temporary, self.link_path)

    def close(self) -> None:
        if self.link_path and os.path.islink(self.link_path) \
                and os.readlink(self.link_path) == self.slave_name:
            os.unlink(self.link_path)
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)
        self.master = self.slave = None

    def fds(self) -> List[int]:
        return [] if self.master is None else [self.master]

    def on_readable(self, fd: int) -> bytes:
        try:
            return os.read(fd, 4096)
        except BlockingIOError:
            return b''
        except OSError as error:
            if error.errno == errno.EIO:  # no slave open: nothing to read
                return b''
            raise

    def write(self, data: bytes) -> bool:
        if self.master is None:
            return False
        try:
            return os.write(self.master, data) == len(data)
        except (BlockingIOError, OSError):
            return False  # nobody reading: a UART would drop it too


class _TcpTransport:
    """A TCP listener on 127.0.0.1 serving one client at a time (the newest)."""

    def __init__(self, host: str, port: int) -> None:
        self.host = host
        self.port = port
        self.listener: Optional[socket.socket] = None
        self.client: Optional[socket.socket] = None

    @property
    def url(self) -> str:
        return f'socket://{self.host}:{self.port}'

    def listen(self) -> None:
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((self.host, self.port))
        listener.listen(1)
        listener.setblocking(False)
        self.port = listener.getsockname()[1]
        self.listener = listener

    def close(self) -> None:
        self._drop_client()
        if self.listener is not None:
            self.listener.close()
            self.listener = None

    def _drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.client.close()
            self.client = None

    def fds(self) -> List[int]:
        fds = [] if self.listener is None else [self.listener.fileno()]
        if self.client is not None:
            fds.append(self.client.fileno())
        return fds

    def on_readable(self, fd: int) -> bytes:
        if self.listener is not None and fd == self.listener.fileno():
            try:
                client, _ = self.listener.accept()
            except OSError:
                return b''
            self._drop_client()
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = client
            return b''
        if self.client is None or fd != self.client.fileno():
            return b''
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b''
        except OSError:
            data = b''
        if not data:
            self._drop_client()
        return data

    def write(self, data: bytes) -> bool:
        if self.client is None:
            return False
        try:
            return self.client.send(data) == len(data)
        except (BlockingIOError, OSError):
            return False


class EmulatedArduino:
    """
    The emulated robot and its firmware, served over a pty or TCP by a thread.

    Ground truth (pose, wheel speeds) and fault injection are thread-safe.
    """

    def __init__(self, protocol_name: str = 'wmr', transport: str = 'pty',
                 link_path: Optional[str] = None, host: str = '127.0.0.1', port: int = 0,
                 params: Optional[RobotParams] = None, sample_rate: float = 50.0,
                 watchdog: float = 0.5, pid_rate: float = 100.0, seed: Optional[int] = None,
                 garbage_rate: float = 0.0, drop_rate: float = 0.0, clock_start_us: int = 0,
                 counter_start: int = 0) -> None:
        """
        Configure (nothing runs until :meth:`start`).

        :param protocol_name: 'wmr' or 'rosarduino'
        :param transport: 'pty' or 'tcp'
        :param link_path: for pty, a symlink path kept pointing at the current slave
        :param host: for tcp, the address to listen on (loopback)
        :param port: for tcp, the port; 0 picks a free one
        :param params: robot physics
        :param sample_rate: wmr encoder reports per second, until the host sets it
        :param watchdog: wmr host-silence timeout [s], until the host sets it
        :param pid_rate: wmr PID loop rate [Hz]
        :param seed: random seed (boot ids, garbage, random drops)
        :param garbage_rate: random garbage bursts per second
        :param drop_rate: probability of dropping each outgoing report
        :param clock_start_us: MCU clock at the first boot [us] (to exercise its wrap)
        :param counter_start: counters at the first boot (to exercise their wrap)
        :raises ValueError: on any invalid argument
        """
        if protocol_name not in PROTOCOLS:
            raise ValueError(f'protocol must be one of {PROTOCOLS}, got {protocol_name!r}')
        if transport not in ('pty', 'tcp'):
            raise ValueError(f"transport must be 'pty' or 'tcp', got {transport!r}")
        for name, value, low, high in (('sample_rate', sample_rate, 1.0, 200.0),
                                       ('watchdog', watchdog, 0.05, 10.0),
                                       ('pid_rate', pid_rate, 10.0, 1000.0),
                                       ('garbage_rate', garbage_rate, 0.0, 1000.0),
                                       ('drop_rate', drop_rate, 0.0, 1.0)):
            if not low <= value <= high:
                raise ValueError(f'{name} must be in [{low}, {high}], got {value!r}')
        if not 0 <= port <= 65535:
            raise ValueError(f'port must be in [0, 65535], got {port!r}')
        self.protocol_name = protocol_name
        self.params = params or RobotParams()
        self.robot = EmulatedRobot(self.params)
        self._rng = random.Random(seed)
        self._garbage_rate = garbage_rate
        self._drop_rate = drop_rate
        if protocol_name == 'wmr':
            self.mcu = _WmrMcu(self.robot, self._rng, 1.0 / sample_rate, watchdog,
                               1.0 / pid_rate, clock_start_us, counter_start)
        else:
            self.mcu = _RosArduinoMcu(self.robot, counter_start)
        if transport == 'pty':
            self._transport = _PtyTransport(link_path)
        else:
            self._transport = _TcpTransport(host, port)
        self._lock = threading.RLock()
        self._requests: List[Callable[[float], None]] = []
        self._stop_event = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._sim_time = 0.0
        self._start_wall = 0.0
        self._reopen_at: Optional[float] = None
        self._drop_next = 0
        self._next_garbage = 0.0
        self.sent_reports = 0
        self.dropped_reports = 0
        self.garbage_bytes = 0
        self.resets = 0
        self.disconnects = 0
        self.rx_bytes = 0

    # -- lifecycle -------------------------------------------------------------
    @property
    def url(self) -> str:
        """Return the address the host opens: the pty path or a socket:// address."""
        return self._transport.url

    def start(self) -> 'EmulatedArduino':
        """
        Open the transport and start the emulation thread.

        :returns: self
        """
        self._transport.listen()
        self._start_wall = time.monotonic()
        self._thread = threading.Thread(target=self._run, name='emulated_arduino',
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the transport (removing the symlink)."""
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._transport.close()

    def __enter__(self) -> 'EmulatedArduino':
        """Start."""
        return self.start()

    def __exit__(self, *exc_info) -> None:
        """Stop."""
        self.stop()

    # -- ground truth ----------------------------------------------------------
    def pose(self) -> Tuple[float, float, float]:
        """
        Return the true pose of the axle centre.

        :returns: (x [m], y [m], yaw [rad])
        """
        with self._lock:
            return (self.robot.x, self.robot.y, self.robot.yaw)

    def wheel_speeds(self) -> Tuple[float, float]:
        """
        Return the true wheel speeds.

        :returns: (left, right) [rad/s]
        """
        with self._lock:
            return (self.robot.left.speed, self.robot.right.speed)

    def targets(self) -> Tuple[int, int]:
        """
        Return the wheel targets the firmware holds (wmr: counts/s; rosarduino: per frame).

        :returns: (left, right)
        """
        with self._lock:
            return self.mcu.targets

    def watchdog_tripped(self) -> bool:
        """Return whether the firmware's host-silence watchdog has stopped the motors."""
        with self._lock:
            return self.mcu.watchdog_tripped

    def gains(self):
        """Return the firmware's current PID gains."""
        with self._lock:
            return self.mcu.gains

    # -- faults ----------------------------------------------------------------
    def _request(self, action: Callable[[float], None]) -> None:
        with self._lock:
            self._requests.append(action)

    def inject_garbage(self, count: int = 64) -> None:
        """
        Write random bytes into the stream between two frames.

        :param count: number of bytes
        """
        self._request(lambda now: self._send_garbage(count))

    def drop_frames(self, count: int = 1) -> None:
        """
        Silently drop the next outgoing encoder reports (rosarduino: replies).

        :param count: number of reports (their sequence numbers are consumed)
        """
        def action(now: float) -> None:
            if isinstance(self.mcu, _RosArduinoMcu):
                self.mcu.drop_replies += count
            else:
                self._drop_next += count
        self._request(action)

    def empty_replies(self, count: int = 1) -> None:
        """
        Answer the next commands with an empty line (rosarduino only).

        :param count: number of replies
        """
        def action(now: float) -> None:
            if isinstance(self.mcu, _RosArduinoMcu):
                self.mcu.empty_replies += count
        self._request(action)

    def reset_mcu(self) -> None:
        """Reboot the firmware: counters, clock and sequence restart; motors off."""
        def action(now: float) -> None:
            self.resets += 1
            self.mcu.boot(now)
        self._request(action)

    def disconnect(self, downtime: float = 0.5, reset: bool = False) -> None:
        """
        Drop the link, and bring it back after ``downtime`` at the same path or port.

        :param downtime: [s]
        :param reset: also reboot the MCU (a USB board unplugged loses power)
        """
        def action(now: float) -> None:
            self.disconnects += 1
            self._transport.close()
            self._reopen_at = now + downtime
            if reset:
                self.resets += 1
                self.mcu.boot(now)
        self._request(action)

    # -- loop ------------------------------------------------------------------
    def _advance(self, until: float) -> None:
        dt = until - self._sim_time
        if dt > 0.0:
            self.robot.advance(self.mcu.pwm[0], self.mcu.pwm[1], dt)
            self._sim_time = until

    def _send_garbage(self, count: int) -> None:
        garbage = bytes(self._rng.randrange(256) for _ in range(count))
        if self._transport.write(garbage):
            self.garbage_bytes += count

    def _emit(self, frames: Sequence[Tuple[bytes, bool]]) -> None:
        for data, is_report in frames:
            if is_report and isinstance(self.mcu, _WmrMcu):
                if self._drop_next > 0:
                    self._drop_next -= 1
                    self.dropped_reports += 1
                    continue
                if self._drop_rate and self._rng.random() < self._drop_rate:
                    self.dropped_reports += 1
                    continue
            if self._transport.write(data) and is_report:
                self.sent_reports += 1

    def _run(self) -> None:
        while not self._stop_event.is_set():
            now = time.monotonic() - self._start_wall
            with self._lock:
                requests, self._requests = self._requests, []
                if self._reopen_at is not None and now >= self._reopen_at:
                    try:
                        self._transport.listen()
                        self._reopen_at = None
                    except OSError:
                        self._reopen_at = now + 0.1
                for action in requests:
                    action(now)
                if self.mcu.next_event() < now - MAX_LAG:
                    # Suspended for a while: skip, rather than race through, the backlog.
                    self._advance(now)
                    self.mcu.next_pid = now
                    if isinstance(self.mcu, _WmrMcu):
                        self.mcu.next_sample = now
                self._emit(self.mcu.run_due(now, self._advance))
                if self._garbage_rate and now >= self._next_garbage:
                    self._send_garbage(self._rng.randrange(1, 32))
                    self._next_garbage = now + self._rng.expovariate(self._garbage_rate)
                fds = self._transport.fds()
                timeout = max(0.0, min(self.mcu.next_event() - now, 0.005))
            readable = []
            if fds:
                try:
                    readable, _, _ = select.select(fds, [], [], timeout)
                except (OSError, ValueError):
                    readable = []
            else:
                time.sleep(timeout)
            for fd in readable:
                with self._lock:
                    try:
                        data = self._transport.on_readable(fd)
                    except OSError:
                        data = b''
                    if data:
                        self.rx_bytes += len(data)
                        now = time.monotonic() - self._start_wall
                        # Commands see the wheels as they are now, not at the last tick.
                        self._emit(self.mcu.run_due(now, self._advance))
                        self._advance(now)
                        self._emit(self.mcu.receive(data, now))


def _handle_command(emulator: EmulatedArduino, line: str, done: threading.Event) -> None:
    parts = line.split()
    if not parts:
        return
    name, args = parts[0], parts[1:]
    try:
        if name == 'garbage':
            emulator.inject_garbage(int(args[0]) if args else 64)
        elif name == 'drop':
            emulator.drop_frames(int(args[0]) if args else 1)
        elif name == 'empty':
            emulator.empty_replies(int(args[0]) if args else 1)
        elif name == 'reset':
            emulator.reset_mcu()
        elif name == 'disconnect':
            emulator.disconnect(float(args[0]) if args else 0.5)
        elif name == 'pose':
            x, y, yaw = emulator.pose()
            print(f'pose {x:.6f} {y:.6f} {yaw:.6f}', flush=True)
        elif name in ('quit', 'exit'):
            done.set()
        else:
            print(f'emulated_arduino: unknown command {name!r}', file=sys.stderr, flush=True)
    except (IndexError, ValueError) as error:
        print(f'emulated_arduino: bad command {line!r}: {error}', file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """
    Build the command-line parser.

    :returns: the parser
    """
    parser = argparse.ArgumentParser(
        prog='emulated_arduino',
        description='Emulated Arduino robot speaking the wmr or ROSArduinoBridge protocol '
                    'over a pty or TCP.')
    parser.add_argument('--protocol', choices=PROTOCOLS, default='wmr')
    parser.add_argument('--tcp', type=int, metavar='PORT', default=None,
                        help='listen on 127.0.0.1:PORT (0 picks a free port) instead of a pty')
    parser.add_argument('--link', metavar='PATH', default=None,
                        help='pty: keep a symlink at PATH pointing at the slave device')
    parser.add_argument('--sample-rate', type=float, default=50.0, help='[Hz]')
    parser.add_argument('--watchdog', type=float, default=0.5, help='[s]')
    parser.add_argument('--pid-rate', type=float, default=100.0, help='[Hz]')
    parser.add_argument('--wheel-radius', type=float, default=RobotParams.wheel_radius)
    parser.add_argument('--track', type=float, default=RobotParams.track)
    parser.add_argument('--ticks-per-turn', type=int, default=RobotParams.ticks_per_turn)
    parser.add_argument('--quadrature-factor', type=int, default=RobotParams.quadrature_factor)
    parser.add_argument('--max-wheel-speed', type=float, default=RobotParams.max_wheel_speed,
                        help='wheel speed at full PWM [rad/s]')
    parser.add_argument('--motor-time-constant', type=float,
                        default=RobotParams.motor_time_constant, help='[s]')
    parser.add_argument('--garbage-rate', type=float, default=0.0, help='bursts per second')
    parser.add_argument('--drop-rate', type=float, default=0.0, help='fraction of reports')
    parser.add_argument('--seed', type=int, default=None)
    parser.add_argument('--clock-start-us', type=int, default=0)
    parser.add_argument('--counter-start', type=int, default=0)
    return parser


def main(args: Optional[Sequence[str]] = None) -> int:
    """
    Run the emulator until SIGINT/SIGTERM or ``quit`` on stdin.

    :param args: command-line arguments (default: sys.argv[1:])
    :returns: exit status
    """
    options = build_parser().parse_args(args)
    try:
        params = RobotParams(
            wheel_radius=options.wheel_radius, track=options.track,
            ticks_per_turn=options.ticks_per_turn, quadrature_factor=options.quadrature_factor,
            max_wheel_speed=options.max_wheel_speed,
            motor_time_constant=options.motor_time_constant)
        emulator = EmulatedArduino(
            protocol_name=options.protocol, transport='pty' if options.tcp is None else 'tcp',
            link_path=options.link, port=options.tcp or 0, params=params,
            sample_rate=options.sample_rate, watchdog=options.watchdog,
            pid_rate=options.pid_rate, seed=options.seed, garbage_rate=options.garbage_rate,
            drop_rate=options.drop_rate, clock_start_us=options.clock_start_us,
            counter_start=options.counter_start)
        emulator.start()
    except (ValueError, OSError) as error:
        print(f'emulated_arduino: {error}', file=sys.stderr)
        return 2
    done = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: done.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}

    def read_commands() -> None:
        for line in sys.stdin:
            _handle_command(emulator, line.strip(), done)
            if done.is_set():
                return

    print(f'emulated_arduino: url {emulator.url}', flush=True)
    threading.Thread(target=read_commands, name='commands', daemon=True).start()
    try:
        while not done.wait(0.2):
            pass
    finally:
        emulator.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""
Emulated Arduino: the robot's firmware and wheels, reachable over a pty or TCP.

It speaks the wmr protocol (``docs/serial_protocol.md``) or ROSArduinoBridge's,
behind a real serial device (a pty, optionally behind a stable symlink) or a
TCP listener on 127.0.0.1, so the host side is tested through the same
pyserial code paths as a real robot, or in memory, for a link stepped beside it
on the same :class:`~wmr_backstepping.core.clock.ManualClock`.  This module is the
front: :meth:`EmulatedArduino.step`, one non-blocking turn at the clock's time
that runs the firmware mirror (``mcu_wmr``, ``mcu_rosarduino``) over the physics
(``emulated_robot``) and a transport (``transports``), the thread that steps it
in real time (:meth:`EmulatedArduino.start`), the ground truth, and fault
injection: garbage bytes, dropped frames, empty or corrupted replies, an
unanswered HELLO, an MCU reset, a disconnect followed by a reconnect.

Its command line is ``emulated_arduino`` (``wmr_backstepping.tools.emulated_arduino``).
"""

import random
import select
import threading
from typing import Callable, List, Optional, Sequence, Tuple, Union

from wmr_backstepping.core.clock import Clock, MonotonicClock
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware.transports import (
    MemoryPort, MemoryTransport, PtyTransport, TcpTransport)
from wmr_backstepping.testing.emulated_robot import EmulatedRobot, RobotParams
from wmr_backstepping.testing.mcu_rosarduino import RosArduinoMcu
from wmr_backstepping.testing.mcu_wmr import WmrMcu

PROTOCOLS = ('wmr', 'rosarduino')
TRANSPORTS = ('pty', 'tcp', 'memory')
# Falling further behind the clock than this [s] skips time instead of catching up.
MAX_LAG = 0.5
# Longest wait of the thread between two steps [s].
TICK = 0.005


class EmulatedArduino:
    """
    The emulated robot and its firmware, served over a pty, TCP or memory, stepped on a clock.

    :meth:`start` opens the transport and steps it in a thread on the wall clock;
    :meth:`begin` only opens it, for an owner that calls :meth:`step` (the memory
    transport, on a :class:`~wmr_backstepping.core.clock.ManualClock`, is stepped so).
    Ground truth (pose, wheel speeds) and fault injection are thread-safe. An injected fault
    takes effect before the emulator handles any byte the host writes after the call returns.
    """

    def __init__(self, protocol_name: str = 'wmr', transport: str = 'pty',
                 link_path: Optional[str] = None, host: str = '127.0.0.1', port: int = 0,
                 params: Optional[RobotParams] = None, sample_rate: float = 50.0,
                 watchdog: float = 0.5, pid_rate: float = 100.0, seed: Optional[int] = None,
                 garbage_rate: float = 0.0, drop_rate: float = 0.0, clock_start_us: int = 0,
                 counter_start: int = 0, corrupt_rate: float = 0.0,
                 clock: Optional[Clock] = None) -> None:
        """
        Configure (nothing runs until :meth:`start`).

        :param protocol_name: 'wmr' or 'rosarduino'
        :param transport: 'pty', 'tcp' or 'memory'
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
        :param corrupt_rate: rosarduino: probability that a reply's line end is
            corrupted, so the host waits for its reply timeout
        :param clock: the emulation's time (default: the host's steady clock)
        :raises ValueError: on any invalid argument
        """
        if protocol_name not in PROTOCOLS:
            raise ValueError(f'protocol must be one of {PROTOCOLS}, got {protocol_name!r}')
        if transport not in TRANSPORTS:
            raise ValueError(f'transport must be one of {TRANSPORTS}, got {transport!r}')
        for name, value, low, high in (('sample_rate', sample_rate, 1.0, 200.0),
                                       ('watchdog', watchdog, 0.05, 10.0),
                                       ('pid_rate', pid_rate, 10.0, 1000.0),
                                       ('garbage_rate', garbage_rate, 0.0, 1000.0),
                                       ('drop_rate', drop_rate, 0.0, 1.0),
                                       ('corrupt_rate', corrupt_rate, 0.0, 1.0)):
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
        self.mcu: Union[WmrMcu, RosArduinoMcu]
        if protocol_name == 'wmr':
            self.mcu = WmrMcu(self.robot, self._rng, 1.0 / sample_rate, watchdog,
                              1.0 / pid_rate, clock_start_us, counter_start)
        else:
            self.mcu = RosArduinoMcu(self.robot, counter_start, self._rng, corrupt_rate)
        self._transport: Union[PtyTransport, TcpTransport, MemoryTransport]
        if transport == 'pty':
            self._transport = PtyTransport(link_path)
        elif transport == 'tcp':
            self._transport = TcpTransport(host, port)
        else:
            self._transport = MemoryTransport()
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self._lock = threading.RLock()
        self._requests: List[Callable[[float], None]] = []
        self._stop_event = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._sim_time = 0.0
        self._start_time = 0.0
        self._opened = False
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

    def begin(self) -> 'EmulatedArduino':
        """
        Open the transport; emulation time starts now (the owner calls :meth:`step`).

        :returns: self
        """
        self._transport.listen()
        self._start_time = self.clock.now()
        self._opened = True
        return self

    def start(self) -> 'EmulatedArduino':
        """
        Open the transport and start the thread that steps the emulation.

        :returns: self
        :raises ValueError: on the memory transport, which is stepped by its owner
        """
        if isinstance(self._transport, MemoryTransport):
            raise ValueError('the memory transport is stepped: use begin() and step()')
        self.begin()
        self._thread = threading.Thread(target=self._run, name='emulated_arduino',
                                        daemon=True)
        self._thread.start()
        return self

    def open_port(self) -> MemoryPort:
        """
        Open the host's end of the memory transport (a link's ``open_port``).

        :returns: the port
        :raises serial.SerialException: while the emulator is disconnected
        :raises ValueError: on another transport (the host opens :attr:`url`)
        """
        if not isinstance(self._transport, MemoryTransport):
            raise ValueError(f'open {self.url} with pyserial: only memory has open_port')
        return self._transport.open_port()

    @property
    def connected(self) -> bool:
        """Return whether the device is plugged in (opened, and not disconnected)."""
        with self._lock:
            return self._opened and self._reopen_at is None

    @property
    def time(self) -> float:
        """Return the emulation time: the clock's since :meth:`begin` [s]."""
        return self.clock.now() - self._start_time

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

    def gains(self) -> Union[protocol.SetPid, Tuple[int, ...]]:
        """Return the firmware's current PID gains."""
        with self._lock:
            return self.mcu.gains

    def dropped_commands(self, msg_type: protocol.MsgType) -> int:
        """Return how many commands of a type were read and left unanswered (wmr only)."""
        with self._lock:
            if isinstance(self.mcu, WmrMcu):
                return self.mcu.dropped_commands.get(int(msg_type), 0)
            return 0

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

    def drop_frames(self, count: int = 1, command: Optional[str] = None) -> None:
        """
        Silently drop the next outgoing encoder reports (rosarduino: replies).

        :param count: number of reports (their sequence numbers are consumed)
        :param command: rosarduino: only the replies to this command (``'m'``, ``'e'``)
        """
        def action(now: float) -> None:
            if isinstance(self.mcu, RosArduinoMcu):
                if command is None:
                    self.mcu.drop_replies += count
                else:
                    drops = self.mcu.drop_replies_to
                    drops[command] = drops.get(command, 0) + count
            else:
                self._drop_next += count
        self._request(action)

    def unsupported(self, msg_type: protocol.MsgType) -> None:
        """
        Answer a command type with ACK UNSUPPORTED, as an older firmware would (wmr only).

        :param msg_type: the host -> MCU message type (SET_PID, SET_CONFIG, ...)
        """
        def action(now: float) -> None:
            if isinstance(self.mcu, WmrMcu):
                self.mcu.unsupported.add(int(msg_type))
        self._request(action)

    def leave_unanswered(self, msg_type: protocol.MsgType) -> None:
        """
        Read commands of a type and drop them without an ACK, as if lost (wmr only).

        :param msg_type: the host -> MCU message type (SET_PID, SET_CONFIG, ...)
        """
        def action(now: float) -> None:
            if isinstance(self.mcu, WmrMcu):
                self.mcu.unanswered.add(int(msg_type))
        self._request(action)

    def answer_hello(self, answer: bool = True) -> None:
        """
        Answer HELLO, or ignore it (wmr only): reports flow, the host is never greeted.

        :param answer: whether HELLO is answered from now on
        """
        def action(now: float) -> None:
            if isinstance(self.mcu, WmrMcu):
                self.mcu.answer_hello = answer
        self._request(action)

    def empty_replies(self, count: int = 1) -> None:
        """
        Answer the next commands with an empty line (rosarduino only).

        :param count: number of replies
        """
        def action(now: float) -> None:
            if isinstance(self.mcu, RosArduinoMcu):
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
            if is_report and isinstance(self.mcu, WmrMcu):
                if self._drop_next > 0:
                    self._drop_next -= 1
                    self.dropped_reports += 1
                    continue
                if self._drop_rate and self._rng.random() < self._drop_rate:
                    self.dropped_reports += 1
                    continue
            if self._transport.write(data) and is_report:
                self.sent_reports += 1

    def _apply_requests(self, now: float) -> None:
        # Called with the lock held.
        requests, self._requests = self._requests, []
        for action in requests:
            action(now)

    def step(self) -> None:
        """
        Take one turn at the clock's time, without waiting.

        Injected faults first, then a due reconnect, the firmware's ticks and reports due
        by now, random garbage, and what the host wrote since the last turn (the wheels
        advanced to now before the firmware reads it).
        """
        now = self.time
        with self._lock:
            self._apply_requests(now)
            if self._reopen_at is not None and now >= self._reopen_at:
                try:
                    self._transport.listen()
                    self._reopen_at = None
                except OSError:
                    self._reopen_at = now + 0.1
            if self.mcu.next_event() < now - MAX_LAG:
                # Suspended for a while: skip, rather than race through, the backlog.
                self._advance(now)
                self.mcu.next_pid = now
                if isinstance(self.mcu, WmrMcu):
                    self.mcu.next_sample = now
            self._emit(self.mcu.run_due(now, self._advance))
            if self._garbage_rate and now >= self._next_garbage:
                self._send_garbage(self._rng.randrange(1, 32))
                self._next_garbage = now + self._rng.expovariate(self._garbage_rate)
            data = self._transport.receive()
            if data:
                self.rx_bytes += len(data)
                # Commands see the wheels as they are now, not at the last tick.
                self._advance(now)
                self._emit(self.mcu.receive(data, now))

    def next_event(self) -> float:
        """Return the emulation time of the firmware's next tick or report [s]."""
        with self._lock:
            return self.mcu.next_event()

    def _run(self) -> None:
        while not self._stop_event.is_set():
            self.step()
            with self._lock:
                fds = self._transport.fds()
                timeout = max(0.0, min(self.mcu.next_event() - self.time, TICK))
            if fds:
                try:
                    select.select(fds, [], [], timeout)
                except (OSError, ValueError):
                    pass  # closed by a disconnect meanwhile: the next step says so
            else:
                self._stop_event.wait(timeout)

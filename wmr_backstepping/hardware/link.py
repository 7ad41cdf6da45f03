"""
Serial link to the robot's MCU, free of ROS: the part common to both protocols.

:class:`SerialLink` opens the transport with pyserial's ``serial_for_url``
(``/dev/ttyACM0`` with a baud rate, ``socket://host:port`` with TCP_NODELAY,
``loop://``, a pty path) or a port factory it is given, hands each connection to
its protocol's session, keeps the wheel targets (expiring after
``command_timeout``), the link state and the statistics, delivers the
session's continuous :class:`EncoderSample` objects through a callback or a
bounded queue, and reconnects with exponential back-off (capped at
``backoff_max``, 0.5 s, so a device that comes back is found within a second)
when the device goes away or falls silent.  Its work is :meth:`SerialLink.step`,
one non-blocking turn at the time of its clock: :meth:`SerialLink.start` runs the
steps in an I/O thread that waits for the port between them, and a test or a
stepped emulation calls it directly with a :class:`~wmr_backstepping.core.clock.ManualClock`.
No public method blocks for long: commands are queued for the next step.

Two protocols, each a :class:`~wmr_backstepping.hardware.link_types.LinkSession`:
``'wmr'`` (ours, ``docs/serial_protocol.md``; ``link_wmr``) and
``'rosarduino'`` (ROSArduinoBridge, polled; ``link_rosarduino``).  The types
of the public API (``LinkState``, ``PidGains``, ``EncoderSample``,
``LinkStats``, ``LinkLost``) live in ``link_types`` and are importable from here.
"""

import collections
import contextlib
import enum
import math
import queue
import select
import socket
import threading
from typing import Any, Callable, Deque, List, Optional, Tuple

import serial

from wmr_backstepping.core.clock import Clock, MonotonicClock
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware import rosarduino
from wmr_backstepping.hardware.link_rosarduino import RosArduinoSession
from wmr_backstepping.hardware.link_types import (  # re-exported: the link's public API
    Command, EncoderSample, LinkCounters, LinkLost, LinkSession, LinkSettings, LinkState,
    LinkStats, locked, PidGains, READ_TIMEOUT, SessionHost)
from wmr_backstepping.hardware.link_wmr import WmrSession

PROTOCOLS = ('wmr', 'rosarduino')
WRITE_TIMEOUT = 0.1
DEFAULT_BAUD = 115200
RATE_WINDOW = 2.0  # [s] of samples used for the frame rate


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0.0:
        raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
    return float(value)


def _check_speed(name: str, value: float) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f'{name} must be a finite number [counts/s], got {value!r}')
    return int(round(max(-(2.0 ** 31) + 1, min(2.0 ** 31 - 1, value))))


class _Phase(enum.Enum):
    """Where the link is between two steps."""

    WAITING = 'waiting'    # no port: opening at ``_reopen_at``
    SERVING = 'serving'    # a port open, the session speaking
    STOPPING = 'stopping'  # closing: the session stops the motors before the port closes
    CLOSED = 'closed'      # closed for good


class SerialLink(SessionHost):
    """The port, reconnect, targets and statistics, stepped on a clock; its session speaks."""

    def __init__(self, url: str, protocol_name: str = 'wmr', baud: Optional[int] = None,
                 on_sample: Optional[Callable[[EncoderSample], None]] = None,
                 on_state: Optional[Callable[[LinkState], None]] = None,
                 sample_rate: float = 50.0, watchdog_timeout: float = 0.5,
                 command_timeout: float = 0.5, tx_period: float = 0.1,
                 stale_timeout: Optional[float] = None, reconnect_timeout: float = 3.0,
                 backoff_initial: float = 0.2, backoff_max: float = 0.5,
                 handshake_timeout: float = 0.25, stop_timeout: float = 0.3,
                 reply_timeout: float = 0.1, pid_rate: float = rosarduino.PID_RATE,
                 counter_bits: int = 32, queue_size: int = 256,
                 clock: Optional[Clock] = None,
                 open_port: Optional[Callable[[], Any]] = None) -> None:
        """
        Check the parameters (nothing is opened until :meth:`start` or :meth:`step`).

        :param url: serial_for_url target: a device path, ``socket://host:port``, ``loop://``
        :param protocol_name: ``'wmr'`` or ``'rosarduino'``
        :param baud: baud rate for real serial devices (default 115200 for wmr,
            57600 for rosarduino)
        :param on_sample: called in the stepping thread with each sample; if None,
            samples go to a bounded queue read with :meth:`get_sample`
        :param on_state: called in the stepping thread with each new state
        :param sample_rate: encoder reports (wmr) or polls (rosarduino) per second
        :param watchdog_timeout: firmware host-silence timeout to configure (wmr) [s]
        :param command_timeout: wheel targets older than this are replaced by zero [s]
        :param tx_period: targets are re-sent at least this often [s]
        :param stale_timeout: no report for this long -> STALE [s] (default 5 periods)
        :param reconnect_timeout: no valid frame for this long -> reconnect [s]
        :param backoff_initial: first wait before reconnecting [s]
        :param backoff_max: longest wait before reconnecting [s]
        :param handshake_timeout: HELLO is repeated this often until answered [s]
        :param stop_timeout: on close, how long to wait for the stop's ACK [s]
        :param reply_timeout: rosarduino: how long to wait for a reply [s]
        :param pid_rate: rosarduino: the firmware's PID rate [Hz]
        :param counter_bits: width of the MCU's wheel counters
        :param queue_size: capacity of the sample queue (oldest dropped when full)
        :param clock: the time of every timeout, stamp and rate (default: the host's
            steady clock)
        :param open_port: opens the device instead of ``serial_for_url(url)``: a
            pyserial-like port (``read``, ``write``, ``close``, ``reset_input_buffer``)
            that reads without blocking and raises ``serial.SerialException`` when the
            device is gone
        :raises ValueError: on any invalid parameter
        """
        if not isinstance(url, str) or not url.strip():
            raise ValueError(f'url must be a non-empty string, got {url!r}')
        if protocol_name not in PROTOCOLS:
            raise ValueError(f'protocol must be one of {PROTOCOLS}, got {protocol_name!r}')
        if baud is None:
            baud = DEFAULT_BAUD if protocol_name == 'wmr' else rosarduino.DEFAULT_BAUD
        if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
            raise ValueError(f'baud must be an integer > 0, got {baud!r}')
        self.url = url
        self.protocol_name = protocol_name
        self.baud = baud
        sample_rate = _check_positive('sample_rate', sample_rate)
        if protocol_name == 'wmr' and not 1.0 <= sample_rate <= 200.0:
            raise ValueError(f'sample_rate must be in [1, 200] Hz, got {sample_rate!r}')
        watchdog = _check_positive('watchdog_timeout', watchdog_timeout)
        if not 0.05 <= watchdog <= 10.0:
            raise ValueError(f'watchdog_timeout must be in [0.05, 10] s, got {watchdog_timeout!r}')
        tx = _check_positive('tx_period', tx_period)
        if protocol_name == 'wmr' and tx >= watchdog:
            raise ValueError(f'tx_period ({tx_period}) must be shorter than watchdog_timeout '
                             f'({watchdog_timeout}) or the firmware stops the motors')
        self.backoff_initial = _check_positive('backoff_initial', backoff_initial)
        self.backoff_max = _check_positive('backoff_max', backoff_max)
        if self.backoff_max < self.backoff_initial:
            raise ValueError('backoff_max must be >= backoff_initial')
        if isinstance(counter_bits, bool) or counter_bits not in (16, 32):
            raise ValueError(f'counter_bits must be 16 or 32, got {counter_bits!r}')
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise ValueError(f'queue_size must be an integer >= 1, got {queue_size!r}')
        self.settings = LinkSettings(
            sample_rate=sample_rate, watchdog_timeout=watchdog,
            command_timeout=_check_positive('command_timeout', command_timeout),
            tx_period=tx,
            stale_timeout=_check_positive(
                'stale_timeout', stale_timeout if stale_timeout is not None
                else max(0.2, 5.0 / sample_rate)),
            reconnect_timeout=_check_positive('reconnect_timeout', reconnect_timeout),
            handshake_timeout=_check_positive('handshake_timeout', handshake_timeout),
            stop_timeout=_check_positive('stop_timeout', stop_timeout),
            reply_timeout=_check_positive('reply_timeout', reply_timeout),
            pid_rate=_check_positive('pid_rate', pid_rate), counter_bits=counter_bits)
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self._open_port_with = open_port
        self._on_sample = on_sample
        self._on_state = on_state
        self._queue: 'queue.Queue[EncoderSample]' = queue.Queue(maxsize=queue_size)

        self._lock = threading.Lock()
        self._state_changed = threading.Condition(self._lock)
        self._close_requested = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._state = LinkState.DISCONNECTED
        self._target = (0, 0)
        self._target_time = -math.inf
        self._target_dirty = False
        self._commands: Deque[Command] = collections.deque()
        self._pid: Optional[PidGains] = None
        # Statistics (changed under the lock).
        self._counters = LinkCounters()
        self._last_error = ''
        self._firmware = ''
        self._boot_id: Optional[int] = None
        self._last_sample_time: Optional[float] = None
        self._sample_times: Deque[float] = collections.deque()
        self._pid_status = ''
        # The connection (the stepping thread's alone).
        self._phase = _Phase.WAITING
        self._port: Any = None
        self._fd: Optional[int] = None
        self._reopen_at = -math.inf
        self._backoff = self.backoff_initial
        self._connections = 0
        self._reached_ok = False
        # The protocol, and the continuity it keeps across connections (a
        # reconnect without MCU reset continues).
        self._session: LinkSession = (WmrSession(self) if protocol_name == 'wmr'
                                      else RosArduinoSession(self))

    # -- public API --------------------------------------------------------------
    @property
    def max_wheel_speed(self) -> float:
        """Return the largest wheel target the protocol can carry [counts/s]."""
        if self.protocol_name == 'wmr':
            return float(2 ** 31 - 1)  # SET_SPEED: signed 32-bit counts/s
        return 32767.0 * self.settings.pid_rate  # ``m``: signed 16-bit counts per PID frame

    def start(self) -> 'SerialLink':
        """
        Start the I/O thread (returns at once; the link connects in the background).

        :returns: self
        """
        if self._thread is not None:
            raise RuntimeError('link already started')
        self._thread = threading.Thread(target=self._run, name=f'serial_link {self.url}',
                                        daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """
        Send stop to the MCU (if connected), close the device and end the thread.

        Without a thread (a stepped link) the close is begun here and completed by the
        steps that follow, within ``stop_timeout``: :attr:`finished` says when.
        """
        self._close_requested.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout=self.settings.stop_timeout + 2.0)
        self._thread = None

    @property
    def finished(self) -> bool:
        """Return whether the link has closed for good."""
        return self._phase is _Phase.CLOSED

    def __enter__(self) -> 'SerialLink':
        """Start."""
        return self.start()

    def __exit__(self, *exc_info) -> None:
        """Close."""
        self.close()

    @property
    def state(self) -> LinkState:
        """Return the current link state."""
        with self._lock:
            return self._state

    def wait_for_state(self, state: LinkState, timeout: float) -> bool:
        """
        Block until the link (started, so in its own thread) reaches ``state``.

        :param state: the state waited for
        :param timeout: [s] of the host's steady clock
        :returns: whether it was reached in time
        """
        with self._state_changed:
            return self._state_changed.wait_for(lambda: self._state == state, timeout)

    def set_wheel_speeds(self, left: float, right: float) -> None:
        """
        Set the wheel speed targets; they expire after ``command_timeout``.

        :param left: left wheel target [counts/s]
        :param right: right wheel target [counts/s]
        :raises ValueError: on a non-finite target
        """
        target = (_check_speed('left', left), _check_speed('right', right))
        now = self.clock.now()
        with self._lock:
            self._target_dirty = self._target_dirty or target != self._target
            self._target = target
            self._target_time = now

    def stop(self) -> None:
        """Zero the targets and send STOP (motors off at once)."""
        with self._lock:
            self._target = (0, 0)
            self._target_time = -math.inf
            self._commands.append(protocol.Stop())

    def reset_counters(self) -> None:
        """Zero the MCU's counters; samples stay continuous."""
        with self._lock:
            self._commands.append(protocol.ResetCounters())

    def set_pid(self, gains: PidGains) -> None:
        """
        Send wheel PID gains now and after every reconnect.

        The MCU's answer is in :meth:`stats` (``pid_status``): wmr checks the
        SET_PID's ACK (re-sent up to 3 times), rosarduino the ``u`` command's ``OK``.

        :param gains: the gains (see :class:`PidGains` for each protocol's use)
        :raises ValueError: on negative or non-finite gains
        """
        for name in ('kp', 'ki', 'kd', 'kf', 'ko'):
            value = getattr(gains, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f'PID gain {name} must be finite and >= 0, got {value!r}')
        if self.protocol_name == 'rosarduino' and gains.ko < 1.0:
            raise ValueError(f'PID gain ko must be >= 1 for rosarduino, got {gains.ko!r}')
        with self._lock:
            self._pid = gains
            self._commands.append(self._session.pid_message(gains))

    def get_sample(self, timeout: Optional[float] = None) -> Optional[EncoderSample]:
        """
        Take the oldest queued sample (only when no ``on_sample`` callback was given).

        :param timeout: [s] of the host's steady clock; None blocks until one arrives
        :returns: the sample, or None on timeout
        """
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def stats(self) -> LinkStats:
        """
        Return a snapshot of the counters.

        :returns: the statistics
        """
        now = self.clock.now()
        with self._lock:
            times = [t for t in self._sample_times if t >= now - RATE_WINDOW]
            rate = 0.0
            if len(times) >= 2 and times[-1] > times[0]:
                rate = (len(times) - 1) / (times[-1] - times[0])
            age = None if self._last_sample_time is None else now - self._last_sample_time
            counts = self._counters
            return LinkStats(
                state=self._state, protocol=self.protocol_name, url=self.url,
                samples=counts.samples, frames_ok=counts.frames_ok,
                frames_bad=counts.frames_bad, frames_dropped=counts.frames_dropped,
                timeouts=counts.timeouts, reconnects=counts.reconnects,
                mcu_resets=counts.mcu_resets, mcu_rx_errors=counts.mcu_rx_errors,
                frame_rate=rate, last_error=self._last_error, bytes_rx=counts.bytes_rx,
                bytes_tx=counts.bytes_tx, firmware=self._firmware, boot_id=self._boot_id,
                last_sample_age=age, pid_status=self._pid_status)

    # -- what the session uses (SessionHost) --------------------------------------
    def write(self, data: bytes) -> None:
        """
        Send bytes over the open port (a write timeout is recorded, not raised).

        :param data: the bytes
        """
        try:
            self._port.write(data)
        except serial.SerialTimeoutException:
            self.report_error('write timeout')
            return
        with self.counters() as counts:
            counts.bytes_tx += len(data)

    def counters(self) -> 'contextlib.AbstractContextManager[LinkCounters]':
        """
        Hold the lock and give the counters to change.

        :returns: a context manager yielding the counters
        """
        return locked(self._lock, self._counters)

    def report_error(self, message: str) -> None:
        """
        Record the last error.

        :param message: one line
        """
        with self._lock:
            self._last_error = message

    def set_state(self, state: LinkState) -> None:
        """
        Move to a state; the ``on_state`` callback hears of a change.

        :param state: the new state
        """
        with self._state_changed:
            if state == self._state:
                return
            self._state = state
            self._state_changed.notify_all()
        if self._on_state is not None:
            self._call_user('on_state', self._on_state, state)

    def reached_ok(self) -> None:
        """Say the connection came up (the next reconnect backs off from the start)."""
        self._reached_ok = True

    def identify(self, firmware: str, boot_id: Optional[int]) -> Optional[int]:
        """
        Record who answered.

        :param firmware: its name and version
        :param boot_id: its boot id, or None
        :returns: the boot id known before
        """
        with self._lock:
            known = self._boot_id
            self._boot_id = boot_id
            self._firmware = firmware
        return known

    def deliver(self, sample: EncoderSample) -> None:
        """
        Hand a sample on: the ``on_sample`` callback, else the queue (oldest dropped).

        :param sample: the sample
        """
        with self._lock:
            self._counters.samples += 1
            self._last_sample_time = sample.host_time
            self._sample_times.append(sample.host_time)
            while self._sample_times and self._sample_times[0] < sample.host_time - RATE_WINDOW:
                self._sample_times.popleft()
        if self._on_sample is not None:
            self._call_user('on_sample', self._on_sample, sample)
            return
        while True:
            try:
                self._queue.put_nowait(sample)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    pass

    def pid_result(self, status: str) -> None:
        """
        Record the session's word on the gains: sent, acknowledged, refused, no ACK.

        :param status: the status
        """
        with self._lock:
            self._pid_status = status
            if status.startswith('refused') or status == 'no ACK':
                self._last_error = f'PID gains {status}'

    def begin_connection(self) -> Optional[PidGains]:
        """
        Drop the commands queued for the last connection but STOP.

        :returns: the PID gains to replay
        """
        with self._lock:
            self._commands = collections.deque(
                c for c in self._commands if isinstance(c, protocol.Stop))
            return self._pid

    def take_commands(self) -> Tuple[List[Command], bool]:
        """
        Take the queued commands.

        :returns: them, and whether the targets changed since last taken
        """
        with self._lock:
            commands = list(self._commands)
            self._commands.clear()
            dirty = self._target_dirty
            self._target_dirty = False
        return commands, dirty

    def current_target(self, now: float) -> Tuple[int, int]:
        """
        Return the targets, zero once older than ``command_timeout``.

        :param now: the link's clock [s]
        :returns: (left, right) [counts/s]
        """
        with self._lock:
            if now - self._target_time > self.settings.command_timeout:
                return (0, 0)
            return self._target

    def _call_user(self, name: str, callback, argument) -> None:
        try:
            callback(argument)
        except Exception as error:  # noqa: B902 - a user callback must not kill I/O
            self.report_error(f'{name} callback failed: {error!r}')

    # -- steps -------------------------------------------------------------------
    def step(self) -> None:
        """
        Take one non-blocking turn at the clock's time: open, read, speak, close.

        The I/O thread calls it in a loop; a stepped link (never started) is stepped by
        its owner. Nothing here waits: bytes not there yet are read at a later step.
        """
        if self._phase is _Phase.CLOSED:
            return
        now = self.clock.now()
        if self._phase is _Phase.WAITING:
            if self._close_requested.is_set():
                self._finish()
                return
            if now < self._reopen_at:
                return
            self._open(now)
            if self._phase is not _Phase.SERVING:
                return
        try:
            if self._phase is _Phase.SERVING and self._close_requested.is_set():
                self._phase = _Phase.STOPPING
                self._session.begin_close(now)
            data = self._read()
            self._session.step(self.clock.now(), data)
        except LinkLost as error:
            self._lose(str(error))
            return
        except (serial.SerialException, OSError, ValueError) as error:
            if self._phase is _Phase.STOPPING:
                self.report_error(f'stop on close failed: {error}')
                self._finish()
            else:
                self._lose(f'{type(error).__name__}: {error}')
            return
        if self._phase is _Phase.STOPPING and self._session.closed():
            self._finish()

    def _open(self, now: float) -> None:
        self.set_state(LinkState.CONNECTING)
        self._reached_ok = False
        try:
            self._port = self._open_port()
        except (serial.SerialException, OSError, ValueError) as error:
            self.report_error(f'{type(error).__name__}: {error}')
            self._wait_to_reopen(now)
            return
        if self._connections:
            with self.counters() as counts:
                counts.reconnects += 1
        self._connections += 1
        self._phase = _Phase.SERVING
        self._session.connect(now)

    def _lose(self, reason: str) -> None:
        # The device went away or fell silent: close the port, back off, open again.
        self.report_error(reason)
        self._close_port()
        self._wait_to_reopen(self.clock.now())

    def _wait_to_reopen(self, now: float) -> None:
        self._phase = _Phase.WAITING
        self.set_state(LinkState.DISCONNECTED)
        if self._reached_ok:
            self._backoff = self.backoff_initial
        self._reopen_at = now + self._backoff
        self._backoff = min(2.0 * self._backoff, self.backoff_max)

    def _finish(self) -> None:
        self._close_port()
        self._phase = _Phase.CLOSED
        self.set_state(LinkState.DISCONNECTED)

    def _close_port(self) -> None:
        port, self._port, self._fd = self._port, None, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _open_port(self) -> Any:
        # Non-blocking reads; the I/O thread's wait is a select() on the port's descriptor.
        if self._open_port_with is not None:
            port = self._open_port_with()
        else:
            port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0,
                                         write_timeout=WRITE_TIMEOUT)
        self._fd = None
        sock = getattr(port, '_socket', None)
        if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
            # Small frames must not wait for Nagle's algorithm.
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if type(port).__module__.endswith('protocol_socket'):
                self._fd = sock.fileno()
        elif sock is None and isinstance(getattr(port, 'fd', None), int):
            self._fd = port.fd  # a POSIX serial device or pty
        try:
            port.reset_input_buffer()  # drop what queued up while nobody listened
        except (serial.SerialException, OSError):
            pass
        return port

    def _read(self) -> bytes:
        data = self._port.read(4096)  # the port reads without blocking (timeout 0)
        if data:
            with self.counters() as counts:
                counts.bytes_rx += len(data)
        return data

    # -- thread ------------------------------------------------------------------
    def _run(self) -> None:
        while self._phase is not _Phase.CLOSED:
            self.step()
            self._wait()

    def _wait(self) -> None:
        # Until the port has bytes or the session's next event, at most READ_TIMEOUT; while
        # no port is open, until the next attempt or a close.
        now = self.clock.now()
        if self._phase is _Phase.CLOSED:
            return
        if self._phase is _Phase.WAITING:
            self._close_requested.wait(max(0.0, self._reopen_at - now))
            return
        timeout = max(0.0, min(READ_TIMEOUT, self._session.next_event(now) - now))
        if self._fd is not None:
            try:
                select.select([self._fd], [], [], timeout)
            except (OSError, ValueError):
                pass  # the descriptor is gone: the next read says so
        else:
            self._close_requested.wait(timeout)

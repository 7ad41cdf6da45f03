"""
Serial link to the robot's MCU, free of ROS.

:class:`SerialLink` owns one I/O thread that opens the transport with pyserial's
``serial_for_url`` (``/dev/ttyACM0`` with a baud rate, ``socket://host:port``
with TCP_NODELAY, ``loop://``, a pty path), runs the version handshake, keeps
the firmware's watchdog fed with the latest wheel targets, decodes encoder
reports into continuous :class:`EncoderSample` objects delivered through a
callback or a bounded queue, and reconnects with exponential back-off when the
device goes away or falls silent.  No public method blocks for long: commands
are queued for the I/O thread.

Two protocols: ``'wmr'`` (ours, ``docs/serial_protocol.md``) and
``'rosarduino'`` (ROSArduinoBridge, polled; an unanswered or malformed poll is
counted, never turned into zero counts).
"""

import collections
import dataclasses
import enum
import math
import queue
import select
import socket
import threading
import time
from typing import Callable, Deque, List, Optional, Tuple

import serial

from wmr_backstepping.core.odometry import CounterUnwrapper, EncoderTracker
from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware import rosarduino
from wmr_backstepping.hardware.protocol import AckResult, StatusFlag

PROTOCOLS = ('wmr', 'rosarduino')
# Read timeout of the port: the I/O loop's tick [s].
READ_TIMEOUT = 0.01
WRITE_TIMEOUT = 0.1
DEFAULT_BAUD = 115200
RATE_WINDOW = 2.0  # [s] of samples used for the frame rate


class LinkState(enum.Enum):
    """State of the link, as reported in diagnostics."""

    DISCONNECTED = 'DISCONNECTED'  # no device open (or it just failed): ERROR
    CONNECTING = 'CONNECTING'      # device open, handshake not done yet
    OK = 'OK'                      # handshake done, reports flowing
    STALE = 'STALE'                # handshake done, reports late


@dataclasses.dataclass(frozen=True)
class PidGains:
    """
    Wheel PID gains.

    wmr firmware: error in counts/s, output PWM; ``kf`` feed-forward on the
    target.  ROSArduinoBridge: integers Kp, Kd, Ki and the divisor ``ko``.
    """

    kp: float
    ki: float
    kd: float
    kf: float = 0.0
    ko: float = 1.0


@dataclasses.dataclass(frozen=True)
class EncoderSample:
    """
    One encoder reading, made continuous.

    :ivar host_time: ``time.monotonic()`` when it arrived [s]
    :ivar time: MCU time [s], continuous across clock wrap and MCU resets
        (rosarduino: the host clock, that firmware has none)
    :ivar left: left counts, continuous across wrap, resets and counter zeroing
    :ivar right: right counts, likewise
    :ivar raw_time_us: MCU clock as received [us] (0 for rosarduino)
    :ivar raw_left: left counter as received
    :ivar raw_right: right counter as received
    :ivar seq: frame sequence number (-1 for rosarduino)
    :ivar status: :class:`~wmr_backstepping.hardware.protocol.StatusFlag` bits
    :ivar epoch: MCU resets seen before this sample
    :ivar gap: reports lost just before this one (sequence gap)
    """

    host_time: float
    time: float
    left: int
    right: int
    raw_time_us: int
    raw_left: int
    raw_right: int
    seq: int
    status: int
    epoch: int
    gap: int


@dataclasses.dataclass(frozen=True)
class LinkStats:
    """Snapshot of the link's health for diagnostics."""

    state: LinkState
    protocol: str
    url: str
    samples: int
    frames_ok: int
    frames_bad: int
    frames_dropped: int
    timeouts: int
    reconnects: int
    mcu_resets: int
    mcu_rx_errors: int
    frame_rate: float
    last_error: str
    bytes_rx: int
    bytes_tx: int
    firmware: str
    boot_id: Optional[int]
    last_sample_age: Optional[float]


class LinkLost(Exception):
    """The session must end: the device went away, fell silent or is incompatible."""


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0.0:
        raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
    return float(value)


def _check_speed(name: str, value: float) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f'{name} must be a finite number [counts/s], got {value!r}')
    return int(round(max(-(2.0 ** 31) + 1, min(2.0 ** 31 - 1, value))))


class SerialLink:
    """The I/O thread, handshake, framing, watchdog feeding, reconnect and statistics."""

    def __init__(self, url: str, protocol_name: str = 'wmr', baud: Optional[int] = None,
                 on_sample: Optional[Callable[[EncoderSample], None]] = None,
                 on_state: Optional[Callable[[LinkState], None]] = None,
                 sample_rate: float = 50.0, watchdog_timeout: float = 0.5,
                 command_timeout: float = 0.5, tx_period: float = 0.1,
                 stale_timeout: Optional[float] = None, reconnect_timeout: float = 3.0,
                 backoff_initial: float = 0.2, backoff_max: float = 5.0,
                 handshake_timeout: float = 0.25, stop_timeout: float = 0.3,
                 reply_timeout: float = 0.1, pid_rate: float = rosarduino.PID_RATE,
                 counter_bits: int = 32, queue_size: int = 256) -> None:
        """
        Check the parameters (nothing is opened until :meth:`start`).

        :param url: serial_for_url target: a device path, ``socket://host:port``, ``loop://``
        :param protocol_name: ``'wmr'`` or ``'rosarduino'``
        :param baud: baud rate for real serial devices (default 115200 for wmr,
            57600 for rosarduino)
        :param on_sample: called in the I/O thread with each sample; if None,
            samples go to a bounded queue read with :meth:`get_sample`
        :param on_state: called in the I/O thread with each new state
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
        self.sample_rate = _check_positive('sample_rate', sample_rate)
        if protocol_name == 'wmr' and not 1.0 <= self.sample_rate <= 200.0:
            raise ValueError(f'sample_rate must be in [1, 200] Hz, got {sample_rate!r}')
        self.watchdog_timeout = _check_positive('watchdog_timeout', watchdog_timeout)
        if not 0.05 <= self.watchdog_timeout <= 10.0:
            raise ValueError(f'watchdog_timeout must be in [0.05, 10] s, got {watchdog_timeout!r}')
        self.command_timeout = _check_positive('command_timeout', command_timeout)
        self.tx_period = _check_positive('tx_period', tx_period)
        if protocol_name == 'wmr' and self.tx_period >= self.watchdog_timeout:
            raise ValueError(f'tx_period ({tx_period}) must be shorter than watchdog_timeout '
                             f'({watchdog_timeout}) or the firmware stops the motors')
        self.stale_timeout = _check_positive(
            'stale_timeout', stale_timeout if stale_timeout is not None
            else max(0.2, 5.0 / self.sample_rate))
        self.reconnect_timeout = _check_positive('reconnect_timeout', reconnect_timeout)
        self.backoff_initial = _check_positive('backoff_initial', backoff_initial)
        self.backoff_max = _check_positive('backoff_max', backoff_max)
        if self.backoff_max < self.backoff_initial:
            raise ValueError('backoff_max must be >= backoff_initial')
        self.handshake_timeout = _check_positive('handshake_timeout', handshake_timeout)
        self.stop_timeout = _check_positive('stop_timeout', stop_timeout)
        self.reply_timeout = _check_positive('reply_timeout', reply_timeout)
        self.pid_rate = _check_positive('pid_rate', pid_rate)
        if isinstance(counter_bits, bool) or counter_bits not in (16, 32):
            raise ValueError(f'counter_bits must be 16 or 32, got {counter_bits!r}')
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise ValueError(f'queue_size must be an integer >= 1, got {queue_size!r}')
        self.counter_bits = counter_bits
        self._on_sample = on_sample
        self._on_state = on_state
        self._queue: 'queue.Queue[EncoderSample]' = queue.Queue(maxsize=queue_size)

        self._lock = threading.Lock()
        self._state_changed = threading.Condition(self._lock)
        self._closing = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._state = LinkState.DISCONNECTED
        self._target = (0, 0)
        self._target_time = -math.inf
        self._target_dirty = False
        self._commands: Deque[protocol.Message] = collections.deque()
        self._pid: Optional[PidGains] = None
        # Statistics (written by the I/O thread under the lock).
        self._samples = 0
        self._frames_ok = 0
        self._frames_bad = 0
        self._frames_dropped = 0
        self._timeouts = 0
        self._reconnects = 0
        self._mcu_resets = 0
        self._mcu_rx_errors = 0
        self._last_error = ''
        self._bytes_rx = 0
        self._bytes_tx = 0
        self._firmware = ''
        self._boot_id: Optional[int] = None
        self._last_sample_time: Optional[float] = None
        self._sample_times: Deque[float] = collections.deque()
        # Continuity, kept across sessions (a reconnect without MCU reset continues).
        self._tracker = EncoderTracker(counter_bits=counter_bits)
        self._compat_left = CounterUnwrapper(counter_bits)
        self._compat_right = CounterUnwrapper(counter_bits)
        self._last_status = 0
        self._last_seq: Optional[int] = None
        self._last_rx_errors: Optional[int] = None
        self._tx_seq = 0
        self._reached_ok = False
        self._fd: Optional[int] = None

    # -- public API --------------------------------------------------------------
    def start(self) -> 'SerialLink':
        """
        Start the I/O thread (returns at once; the link connects in the background).

        :returns: self
        """
        if self._thread is not None:
            raise RuntimeError('link already started')
        self._closing.clear()
        self._thread = threading.Thread(target=self._run, name=f'serial_link {self.url}',
                                        daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Send stop to the MCU (if connected), close the device and end the thread."""
        self._closing.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout=self.stop_timeout + 2.0)
        self._thread = None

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
        Block until the link reaches ``state``.

        :param state: the state waited for
        :param timeout: [s]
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
        with self._lock:
            self._target_dirty = self._target_dirty or target != self._target
            self._target = target
            self._target_time = time.monotonic()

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
            self._commands.append(self._pid_message(gains))

    def get_sample(self, timeout: Optional[float] = None) -> Optional[EncoderSample]:
        """
        Take the oldest queued sample (only when no ``on_sample`` callback was given).

        :param timeout: [s]; None blocks until one arrives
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
        now = time.monotonic()
        with self._lock:
            times = [t for t in self._sample_times if t >= now - RATE_WINDOW]
            rate = 0.0
            if len(times) >= 2 and times[-1] > times[0]:
                rate = (len(times) - 1) / (times[-1] - times[0])
            age = None if self._last_sample_time is None else now - self._last_sample_time
            return LinkStats(
                state=self._state, protocol=self.protocol_name, url=self.url,
                samples=self._samples, frames_ok=self._frames_ok,
                frames_bad=self._frames_bad, frames_dropped=self._frames_dropped,
                timeouts=self._timeouts, reconnects=self._reconnects,
                mcu_resets=self._mcu_resets, mcu_rx_errors=self._mcu_rx_errors,
                frame_rate=rate, last_error=self._last_error, bytes_rx=self._bytes_rx,
                bytes_tx=self._bytes_tx, firmware=self._firmware, boot_id=self._boot_id,
                last_sample_age=age)

    # -- helpers -----------------------------------------------------------------
    def _pid_message(self, gains: PidGains):
        if self.protocol_name == 'wmr':
            return protocol.SetPid(kp=gains.kp, ki=gains.ki, kd=gains.kd, kf=gains.kf)
        return ('pid', rosarduino.encode_pid(int(round(gains.kp)), int(round(gains.kd)),
                                             int(round(gains.ki)), int(round(gains.ko))))

    def _set_state(self, state: LinkState) -> None:
        with self._state_changed:
            if state == self._state:
                return
            self._state = state
            self._state_changed.notify_all()
        if self._on_state is not None:
            self._call_user('on_state', self._on_state, state)

    def _call_user(self, name: str, callback, argument) -> None:
        try:
            callback(argument)
        except Exception as error:  # noqa: B902 - a user callback must not kill I/O
            self._error(f'{name} callback failed: {error!r}')

    def _error(self, message: str) -> None:
        with self._lock:
            self._last_error = message

    def _count(self, name: str, amount: int = 1) -> None:
        with self._lock:
            setattr(self, name, getattr(self, name) + amount)

    def _current_target(self, now: float) -> Tuple[int, int]:
        with self._lock:
            if now - self._target_time > self.command_timeout:
                return (0, 0)
            return self._target

    def _deliver(self, sample: EncoderSample) -> None:
        with self._lock:
            self._samples += 1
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

    def _open_port(self) -> serial.SerialBase:
        # Non-blocking reads; the wait is a select() on the port's descriptor.
        port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0,
                                     write_timeout=WRITE_TIMEOUT)
        self._fd = None
        sock = getattr(port, '_socket', None)
        if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
            # Small frames must not wait for Nagle's algorithm.
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if type(port).__module__.endswith('protocol_socket'):
                self._fd = sock.fileno()
        elif sock is None and hasattr(port, 'fd') and isinstance(port.fd, int):
            self._fd = port.fd  # a POSIX serial device or pty
        try:
            port.reset_input_buffer()  # drop what queued up while nobody listened
        except (serial.SerialException, OSError):
            pass
        return port

    def _write(self, port: serial.SerialBase, data: bytes) -> None:
        try:
            port.write(data)
        except serial.SerialTimeoutException:
            self._error('write timeout')
            return
        self._count('_bytes_tx', len(data))

    def _read(self, port: serial.SerialBase, wait: float = READ_TIMEOUT) -> bytes:
        if self._fd is not None:
            readable, _, _ = select.select([self._fd], [], [], wait)
            data = port.read(4096) if readable else b''
        else:
            data = port.read(4096)  # loop:// and other descriptor-less handlers
            if not data:
                time.sleep(wait)
        if data:
            self._count('_bytes_rx', len(data))
        return data

    # -- thread ------------------------------------------------------------------
    def _run(self) -> None:
        backoff = self.backoff_initial
        sessions = 0
        while not self._closing.is_set():
            self._set_state(LinkState.CONNECTING)
            self._reached_ok = False
            port = None
            try:
                port = self._open_port()
                if sessions:
                    self._count('_reconnects')
                sessions += 1
                if self.protocol_name == 'wmr':
                    self._serve_wmr(port)
                else:
                    self._serve_rosarduino(port)
            except LinkLost as error:
                self._error(str(error))
                self._set_state(LinkState.DISCONNECTED)
            except (serial.SerialException, OSError, ValueError) as error:
                self._error(f'{type(error).__name__}: {error}')
                self._set_state(LinkState.DISCONNECTED)
            finally:
                if port is not None:
                    try:
                        port.close()
                    except (serial.SerialException, OSError):
                        pass
            if self._closing.is_set():
                break
            self._set_state(LinkState.DISCONNECTED)
            if self._reached_ok:
                backoff = self.backoff_initial
            self._closing.wait(backoff)
            backoff = min(2.0 * backoff, self.backoff_max)
        self._set_state(LinkState.DISCONNECTED)

    # -- wmr protocol ------------------------------------------------------------
    def _send(self, port: serial.SerialBase, message: protocol.Message) -> int:
        seq = self._tx_seq
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        self._write(port, protocol.encode(message, seq))
        return seq

    def _serve_wmr(self, port: serial.SerialBase) -> None:
        parser = protocol.FrameParser()
        session = _WmrSession(start=time.monotonic())
        with self._lock:
            # Replay the PID gains after every (re)connect; drop stale commands.
            self._commands = collections.deque(
                c for c in self._commands if isinstance(c, protocol.Stop))
            pid = self._pid
        while True:
            now = time.monotonic()
            if self._closing.is_set():
                if session.handshake_done or session.last_valid > session.start:
                    self._stop_on_close(port, parser, session)
                return
            data = self._read(port)
            now = time.monotonic()
            if data:
                bad_before = parser.stats.bad_frames
                packets = parser.feed(data)
                bad = parser.stats.bad_frames - bad_before
                if bad:
                    self._count('_frames_bad', bad)
                    self._error(f'bad frame: {parser.last_error}')
                for packet in packets:
                    self._handle_wmr(port, packet, now, session)
            if not session.handshake_done:
                if now - session.hello_sent >= self.handshake_timeout:
                    self._send(port, protocol.Hello())
                    session.hello_sent = now
            else:
                if session.configure:
                    session.configure = False
                    self._send(port, protocol.SetConfig(
                        sample_period_ms=int(round(1000.0 / self.sample_rate)),
                        watchdog_ms=int(round(1000.0 * self.watchdog_timeout))))
                    if pid is not None:
                        self._send(port, self._pid_message(pid))
                self._send_commands(port, now, session)
            silence = now - session.last_valid
            if silence > self.reconnect_timeout:
                raise LinkLost(f'no valid frame for {silence:.2f} s')
            if session.handshake_done:
                last_report = session.last_report or session.start
                if now - last_report > self.stale_timeout:
                    self._set_state(LinkState.STALE)

    def _send_commands(self, port: serial.SerialBase, now: float, session: '_WmrSession'):
        with self._lock:
            commands = list(self._commands)
            self._commands.clear()
            dirty = self._target_dirty
            self._target_dirty = False
        for command in commands:
            self._send(port, command)
        target = self._current_target(now)
        if dirty or target != session.sent_target or now - session.target_sent >= self.tx_period:
            self._send(port, protocol.SetSpeed(left=target[0], right=target[1]))
            session.sent_target = target
            session.target_sent = now

    def _handle_wmr(self, port: serial.SerialBase, packet: protocol.Packet, now: float,
                    session: '_WmrSession') -> None:
        message = packet.message
        if int(packet.msg_type) & 0x80 == 0:
            self._count('_frames_bad')  # a host -> MCU frame: an echo or a loop-back
            self._error(f'unexpected {type(message).__name__} frame from the MCU')
            return
        gap = 0
        if session.last_seq is not None:
            gap = (packet.seq - session.last_seq - 1) & 0xFF
        session.last_seq = packet.seq
        with self._lock:
            self._frames_ok += 1
            self._frames_dropped += gap
        session.last_valid = now
        if isinstance(message, protocol.HelloReply):
            self._on_hello_reply(message, session)
        elif isinstance(message, protocol.EncoderReport):
            self._on_report(packet.seq, gap, message, now, session)
        elif isinstance(message, protocol.Ack):
            session.acks.append((message.cmd_type, message.cmd_seq))
            if message.result != AckResult.OK:
                name = protocol.MsgType(message.cmd_type).name \
                    if message.cmd_type in protocol.MESSAGE_CLASSES else hex(message.cmd_type)
                self._error(f'MCU refused {name}: {AckResult(message.result).name}'
                            if message.result in AckResult._value2member_map_
                            else f'MCU refused {name}: code {message.result}')

    def _on_hello_reply(self, reply: protocol.HelloReply, session: '_WmrSession') -> None:
        if reply.protocol_version != protocol.PROTOCOL_VERSION:
            raise LinkLost(f'firmware speaks protocol {reply.protocol_version}, '
                           f'this host speaks {protocol.PROTOCOL_VERSION}: reflash the firmware')
        board = protocol.Board(reply.board).name \
            if reply.board in protocol.Board._value2member_map_ else str(reply.board)
        with self._lock:
            known = self._boot_id
            self._boot_id = reply.boot_id
            self._firmware = f'{reply.fw_major}.{reply.fw_minor} ({board})'
        if known is not None and known != reply.boot_id and not session.restart_since_hello:
            session.pending_restart = True
        session.restart_since_hello = False
        if not session.handshake_done:
            session.handshake_done = True
            session.configure = True
            self._reached_ok = True
            self._set_state(LinkState.OK)

    def _on_report(self, seq: int, gap: int, report: protocol.EncoderReport, now: float,
                   session: '_WmrSession') -> None:
        booting = bool(report.status & StatusFlag.BOOT)
        restart = session.pending_restart or (
            booting and self._tracker.last is not None and not self._last_status & StatusFlag.BOOT)
        session.pending_restart = False
        if booting and session.handshake_done and now - session.hello_sent > \
                self.handshake_timeout:
            session.handshake_done = False  # not greeted: the MCU rebooted, greet it again
        restarts_before = self._tracker.restarts
        time_s, left, right = self._tracker.update(
            report.time_us, report.left, report.right, restart=restart,
            zeroed_after=bool(report.status & StatusFlag.COUNTERS_ZEROED))
        restarted = self._tracker.restarts > restarts_before
        if restarted:
            session.restart_since_hello = True
            with self._lock:
                self._frames_dropped -= gap  # the sequence restarted: not a loss
            gap = 0
        self._last_status = report.status
        with self._lock:
            if restarted:
                self._mcu_resets += 1
                self._last_error = 'MCU reset detected; odometry continued'
            if self._last_rx_errors is not None:
                self._mcu_rx_errors += (report.rx_errors - self._last_rx_errors) & 0xFF
            self._last_rx_errors = report.rx_errors
        session.last_report = now
        if session.handshake_done:
            self._set_state(LinkState.OK)
        self._deliver(EncoderSample(
            host_time=now, time=time_s, left=left, right=right, raw_time_us=report.time_us,
            raw_left=report.left, raw_right=report.right, seq=seq, status=report.status,
            epoch=self._tracker.restarts, gap=gap))

    def _stop_on_close(self, port: serial.SerialBase, parser: protocol.FrameParser,
                       session: '_WmrSession') -> None:
        try:
            seq = self._send(port, protocol.Stop())
            deadline = time.monotonic() + self.stop_timeout
            while time.monotonic() < deadline:
                for packet in parser.feed(self._read(port)):
                    message = packet.message
                    if isinstance(message, protocol.Ack) \
                            and message.cmd_type == protocol.MsgType.STOP \
                            and message.cmd_seq == seq:
                        return
            self._error('no ACK for the stop sent on close')
        except (serial.SerialException, OSError) as error:
            self._error(f'stop on close failed: {error}')

    # -- ROSArduinoBridge protocol -------------------------------------------------
    def _transact(self, port: serial.SerialBase, reader: rosarduino.LineReader,
                  command: bytes) -> Optional[str]:
        # No sequence numbers: discard anything unsolicited so it cannot be
        # taken for the reply to this command.
        stray = self._read(port, 0.0)
        if stray:
            self._count('_frames_bad', sum(1 for _ in reader.feed(stray)) or 1)
        reader.clear()
        self._write(port, command)
        deadline = time.monotonic() + self.reply_timeout
        while time.monotonic() < deadline:
            for line in reader.feed(self._read(port)):
                if line is None or line == '':
                    self._count('_frames_bad')
                    self._error(f'bad or empty reply to {command!r}')
                    return None
                return line
        self._count('_timeouts')
        self._error(f'no reply to {command!r} within {self.reply_timeout} s')
        return None

    def _expect_ok(self, port, reader, command: bytes) -> bool:
        reply = self._transact(port, reader, command)
        if reply is None:
            return False
        if reply != rosarduino.OK_REPLY:
            self._count('_frames_bad')
            self._error(f'unexpected reply {reply!r} to {command!r}')
            return False
        self._count('_frames_ok')
        return True

    def _serve_rosarduino(self, port: serial.SerialBase) -> None:
        reader = rosarduino.LineReader()
        start = time.monotonic()
        last_valid = start
        last_sample: Optional[float] = None
        sent_target: Optional[Tuple[int, int]] = None
        target_sent = -math.inf
        poll_period = 1.0 / self.sample_rate
        next_poll = start
        connected = False
        with self._lock:
            self._commands = collections.deque(
                c for c in self._commands if isinstance(c, protocol.Stop))
            pid = self._pid
        if pid is not None:
            with self._lock:
                self._commands.append(self._pid_message(pid))
        while True:
            now = time.monotonic()
            if self._closing.is_set():
                if connected:
                    self._expect_ok(port, reader, rosarduino.encode_motor_speeds(0, 0))
                return
            if connected:
                with self._lock:
                    commands = list(self._commands)
                    self._commands.clear()
                    self._target_dirty = False
                for command in commands:
                    if isinstance(command, protocol.Stop):
                        data = rosarduino.encode_motor_speeds(0, 0)
                    elif isinstance(command, protocol.ResetCounters):
                        data = rosarduino.encode_reset_encoders()
                    else:
                        data = command[1]
                    if self._expect_ok(port, reader, data):
                        last_valid = time.monotonic()
                        if isinstance(command, protocol.ResetCounters):
                            # Counted from zero again: keep the samples continuous.
                            self._compat_left.rebase(0)
                            self._compat_right.rebase(0)
                target = self._current_target(now)
                frame_target = (rosarduino.counts_per_frame(target[0], self.pid_rate),
                                rosarduino.counts_per_frame(target[1], self.pid_rate))
                if frame_target != sent_target or now - target_sent >= self.tx_period:
                    if self._expect_ok(port, reader, rosarduino.encode_motor_speeds(
                            *frame_target)):
                        last_valid = time.monotonic()
                        sent_target = frame_target
                    target_sent = now
            if now >= next_poll:
                # Never two polls back to back (after a timeout): a tiny interval
                # would turn one count of quantisation into a velocity spike.
                next_poll = max(next_poll + poll_period, now + 0.5 * poll_period)
                sent_at = time.monotonic()
                reply = self._transact(port, reader, rosarduino.encode_read_encoders())
                received_at = time.monotonic()
                counts = None if reply is None else rosarduino.parse_encoder_reply(reply)
                if reply is not None and counts is None:
                    self._count('_frames_bad')
                    self._error(f'malformed encoder reply {reply!r}')
                if counts is not None:
                    self._count('_frames_ok')
                    last_valid = received_at
                    last_sample = received_at
                    if not connected:
                        connected = True
                        self._reached_ok = True
                        with self._lock:
                            self._firmware = 'ROSArduinoBridge'
                    self._set_state(LinkState.OK)
                    self._deliver(EncoderSample(
                        host_time=received_at, time=0.5 * (sent_at + received_at),
                        left=self._compat_left.update(counts[0]),
                        right=self._compat_right.update(counts[1]),
                        raw_time_us=0, raw_left=counts[0], raw_right=counts[1], seq=-1,
                        status=0, epoch=0, gap=0))
            now = time.monotonic()
            if now - last_valid > self.reconnect_timeout:
                raise LinkLost(f'no valid reply for {now - last_valid:.2f} s')
            if connected and now - (last_sample or start) > self.stale_timeout:
                self._set_state(LinkState.STALE)
            self._closing.wait(max(0.0, min(next_poll - time.monotonic(), READ_TIMEOUT)))


@dataclasses.dataclass
class _WmrSession:
    """State of one connection (a reconnect starts a new one)."""

    start: float
    hello_sent: float = -math.inf
    handshake_done: bool = False
    configure: bool = False
    last_valid: float = dataclasses.field(default=0.0)
    last_report: Optional[float] = None
    last_seq: Optional[int] = None
    pending_restart: bool = False
    restart_since_hello: bool = False
    sent_target: Optional[Tuple[int, int]] = None
    target_sent: float = -math.inf
    acks: List[Tuple[int, int]] = dataclasses.field(default_factory=list)

    def __post_init__(self) -> None:
        self.last_valid = self.start

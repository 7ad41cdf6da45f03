"""
What the serial link and its protocol sessions share: states, gains, samples, stats.

:class:`~wmr_backstepping.hardware.link.SerialLink` (``link``) runs the
connection; a :class:`LinkSession` (``link_wmr``, ``link_rosarduino``) speaks
one protocol over it.  A session sees the link only through :class:`SessionHost`
(its settings, the port, the counters, the targets and commands, where samples
go), and the link drives a session only through :class:`LinkSession`'s steps,
each given the time: neither reads a clock or waits.  Both use the types
defined here, which ``link`` re-exports as its public API.
"""

import abc
import contextlib
import dataclasses
import enum
import threading
from typing import Iterator, List, Optional, Tuple, Union

from wmr_backstepping.hardware import protocol

# Read timeout of the port: the I/O loop's tick [s].
READ_TIMEOUT = 0.01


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

    :ivar host_time: the link's clock when it arrived [s]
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
    #: the PID gains on the MCU: '' (none set), 'sent', 'acknowledged',
    #: 'refused: <reason>' or 'no ACK'
    pid_status: str = ''


class LinkLost(Exception):
    """The session must end: the device went away, fell silent or is incompatible."""


# A queued command: a wmr message, or ROSArduinoBridge's ('pid', command line).
Command = Union[protocol.Message, Tuple[str, bytes]]


@dataclasses.dataclass(frozen=True)
class LinkSettings:
    """
    The link's checked settings, as its sessions read them (see ``SerialLink``).

    :ivar sample_rate: encoder reports (wmr) or polls (rosarduino) per second
    :ivar watchdog_timeout: firmware host-silence timeout to configure (wmr) [s]
    :ivar command_timeout: wheel targets older than this are replaced by zero [s]
    :ivar tx_period: targets are re-sent at least this often [s]
    :ivar stale_timeout: no report for this long -> STALE [s]
    :ivar reconnect_timeout: no valid frame for this long -> reconnect [s]
    :ivar handshake_timeout: HELLO (and an unanswered command) is repeated this often [s]
    :ivar stop_timeout: on close, how long to wait for the stop's answer [s]
    :ivar reply_timeout: rosarduino: how long to wait for a reply [s]
    :ivar pid_rate: rosarduino: the firmware's PID rate [Hz]
    :ivar counter_bits: width of the MCU's wheel counters
    """

    sample_rate: float
    watchdog_timeout: float
    command_timeout: float
    tx_period: float
    stale_timeout: float
    reconnect_timeout: float
    handshake_timeout: float
    stop_timeout: float
    reply_timeout: float
    pid_rate: float
    counter_bits: int


@dataclasses.dataclass
class LinkCounters:
    """The link's running counts, changed by its session under the link's lock."""

    samples: int = 0
    frames_ok: int = 0
    frames_bad: int = 0
    frames_dropped: int = 0
    timeouts: int = 0
    reconnects: int = 0
    mcu_resets: int = 0
    mcu_rx_errors: int = 0
    bytes_rx: int = 0
    bytes_tx: int = 0


class SessionHost(abc.ABC):
    """What a link offers the session that speaks its protocol."""

    settings: LinkSettings

    @abc.abstractmethod
    def write(self, data: bytes) -> None:
        """
        Send bytes to the MCU over the open port.

        :param data: the bytes
        """

    @abc.abstractmethod
    def counters(self) -> 'contextlib.AbstractContextManager[LinkCounters]':
        """
        Hold the link's lock and give its counters to change.

        :returns: a context manager yielding the :class:`LinkCounters`
        """

    @abc.abstractmethod
    def report_error(self, message: str) -> None:
        """
        Record what went wrong last (the diagnostics' ``last_error``).

        :param message: one line
        """

    @abc.abstractmethod
    def set_state(self, state: LinkState) -> None:
        """
        Move the link to a state (its ``on_state`` callback hears of a change).

        :param state: the new state
        """

    @abc.abstractmethod
    def reached_ok(self) -> None:
        """Say the connection came up: the next reconnect starts with the shortest back-off."""

    @abc.abstractmethod
    def identify(self, firmware: str, boot_id: Optional[int]) -> Optional[int]:
        """
        Record who answered.

        :param firmware: its name and version
        :param boot_id: its boot id, None when it has none
        :returns: the boot id known before, None at the first
        """

    @abc.abstractmethod
    def deliver(self, sample: EncoderSample) -> None:
        """
        Hand a sample on (the ``on_sample`` callback or the queue).

        :param sample: the sample
        """

    @abc.abstractmethod
    def pid_result(self, status: str) -> None:
        """
        Record the MCU's word on the PID gains.

        :param status: 'sent', 'acknowledged', 'refused: <reason>' or 'no ACK'
        """

    @abc.abstractmethod
    def begin_connection(self) -> Optional[PidGains]:
        """
        Start a connection: drop the commands queued for the last one but STOP.

        :returns: the PID gains to send on it, None when none were set
        """

    @abc.abstractmethod
    def take_commands(self) -> Tuple[List[Command], bool]:
        """
        Take the queued commands.

        :returns: the commands, and whether the targets changed since last taken
        """

    @abc.abstractmethod
    def current_target(self, now: float) -> Tuple[int, int]:
        """
        Return the wheel targets, zero once older than ``command_timeout``.

        :param now: the link's clock [s]
        :returns: (left, right) [counts/s]
        """


class LinkSession(abc.ABC):
    """
    One protocol's side of a :class:`~wmr_backstepping.hardware.link.SerialLink`.

    The link owns the port, the clock, reconnecting, the statistics and the
    targets; its session speaks the protocol over each connection the link
    opens, one step at a time: :meth:`connect` when a port opens, :meth:`step`
    with the bytes read since, and :meth:`begin_close` then :meth:`step` until
    :meth:`closed`.  One session serves every connection, so what must survive
    a reconnect (sequence numbers, counter continuity) lives in it.
    """

    def __init__(self, host: SessionHost) -> None:
        """
        Create the session of a link.

        :param host: the link it speaks for (its settings, statistics and targets)
        """
        self._host = host
        self.settings = host.settings

    @abc.abstractmethod
    def pid_message(self, gains: PidGains) -> Command:
        """
        Build the command that sets wheel PID gains.

        :param gains: the gains, already checked by the link
        :returns: the command, queued by the link and sent by :meth:`step`
        """

    @abc.abstractmethod
    def connect(self, now: float) -> None:
        """
        Begin speaking over a port the link has just opened.

        :param now: the link's clock [s]
        """

    @abc.abstractmethod
    def step(self, now: float, data: bytes) -> None:
        """
        Take the bytes read since the last step and send what is due.

        :param now: the link's clock [s]
        :param data: the bytes read (possibly none)
        :raises LinkLost: when the device falls silent or is incompatible
        """

    @abc.abstractmethod
    def begin_close(self, now: float) -> None:
        """
        Start ending the connection (stop the motors, wait for the answer).

        :param now: the link's clock [s]
        """

    @abc.abstractmethod
    def closed(self) -> bool:
        """Return whether a close begun is complete (the link then closes the port)."""

    def next_event(self, now: float) -> float:
        """
        Return when the session next needs a step even if nothing arrives.

        :param now: the link's clock [s]
        :returns: that time [s]; the link steps at least every ``READ_TIMEOUT`` anyway
        """
        return now + READ_TIMEOUT


@contextlib.contextmanager
def locked(lock: 'threading.Lock', value: LinkCounters) -> Iterator[LinkCounters]:
    """
    Hold a lock while the counters are changed.

    :param lock: the lock
    :param value: the counters the ``with`` block gets
    :returns: a context manager yielding ``value``
    """
    with lock:
        yield value

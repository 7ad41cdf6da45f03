"""
What the serial link and its protocol sessions share: states, gains, samples, stats.

:class:`~wmr_backstepping.hardware.link.SerialLink` (``link``) runs the
connection; a :class:`LinkSession` (``link_wmr``, ``link_rosarduino``) speaks
one protocol over it.  Both use the types defined here, which ``link``
re-exports as its public API.
"""

import abc
import dataclasses
import enum
from typing import Optional, Tuple, TYPE_CHECKING, Union

import serial

from wmr_backstepping.hardware import protocol

if TYPE_CHECKING:  # link imports this module: no import at run time
    from wmr_backstepping.hardware.link import SerialLink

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
    #: the PID gains on the MCU: '' (none set), 'sent', 'acknowledged',
    #: 'refused: <reason>' or 'no ACK'
    pid_status: str = ''


class LinkLost(Exception):
    """The session must end: the device went away, fell silent or is incompatible."""


# A queued command: a wmr message, or ROSArduinoBridge's ('pid', command line).
Command = Union[protocol.Message, Tuple[str, bytes]]


class LinkSession(abc.ABC):
    """
    One protocol's side of a :class:`~wmr_backstepping.hardware.link.SerialLink`.

    The link owns the I/O thread, the port, reconnecting, the statistics and
    the targets; its session speaks the protocol over each connection the link
    opens.  One session serves them all, so what must survive a reconnect
    (sequence numbers, counter continuity) lives in it.
    """

    def __init__(self, link: 'SerialLink') -> None:
        """
        Create the session of ``link``.

        :param link: the link it speaks for (its settings, statistics and targets)
        """
        self._link = link

    @abc.abstractmethod
    def pid_message(self, gains: PidGains) -> Command:
        """
        Build the command that sets wheel PID gains.

        :param gains: the gains, already checked by the link
        :returns: the command, queued by the link and sent by :meth:`serve`
        """

    @abc.abstractmethod
    def serve(self, port: serial.SerialBase) -> None:
        """
        Speak the protocol over one open port until the link closes.

        :param port: the port the link opened (and closes afterwards)
        :raises LinkLost: when the device falls silent or is incompatible
        """

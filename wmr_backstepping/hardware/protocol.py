"""
Codec of the wmr serial protocol (see ``docs/serial_protocol.md``).

A frame on the wire is ``0x00 COBS(type, seq, payload, crc32) 0x00``: the zero
byte delimits frames, so a receiver resynchronises at the next zero whatever
garbage came before; the leading zero ends any garbage before the frame, so
line noise costs only itself.  The CRC is CRC-32/ISO-HDLC (the zlib one) over type, seq and
payload, little-endian.  Every multi-byte field is little-endian.

This module does no I/O and never imports ROS.  :class:`FrameParser` is an
incremental parser that never raises on input bytes: anything it cannot prove
to be a frame that was sent is dropped and counted.
"""

import dataclasses
import enum
import math
import struct
import types
from typing import ClassVar, Iterable, List, Optional, Tuple, Union
import zlib

PROTOCOL_VERSION = 1
FRAME_DELIMITER = 0x00
# type + seq + longest payload (16) + crc (4) = 22; 32 leaves room for growth.
MAX_FRAME_SIZE = 32
# COBS adds one byte per started 254-byte block, so one byte here.
MAX_ENCODED_SIZE = MAX_FRAME_SIZE + 1
CRC_SIZE = 4
HEADER_SIZE = 2


class ProtocolError(ValueError):
    """A byte string that is not a valid frame or message."""


class CrcError(ProtocolError):
    """A frame whose CRC does not match."""


class MsgType(enum.IntEnum):
    """Message type byte; bit 7 set means MCU -> host."""

    HELLO = 0x01
    SET_SPEED = 0x02
    STOP = 0x03
    RESET_COUNTERS = 0x04
    SET_PID = 0x05
    SET_CONFIG = 0x06
    HELLO_REPLY = 0x81
    ENCODER = 0x82
    ACK = 0x83


class StatusFlag(enum.IntFlag):
    """Status bits carried by every encoder report."""

    NONE = 0
    BOOT = 0x01             # no HELLO received since the MCU booted
    WATCHDOG = 0x02         # motors stopped by the host-silence watchdog
    COUNTERS_ZEROED = 0x04  # counters were zeroed right after this reading
    SATURATED = 0x08        # a wheel's PWM was at its limit in the last period


class AckResult(enum.IntEnum):
    """Result code of an ACK."""

    OK = 0
    BAD_ARG = 1
    UNSUPPORTED = 2
    BAD_VERSION = 3


class Board(enum.IntEnum):
    """Board code reported in HELLO_REPLY."""

    UNKNOWN = 0
    UNO = 1
    LEONARDO = 2
    YUN = 3
    EMULATOR = 0x10


# Allowed range of each struct code, for clear errors on encode.
_INT_RANGES = types.MappingProxyType({
    'B': (0, 0xFF),
    'H': (0, 0xFFFF),
    'I': (0, 0xFFFFFFFF),
    'i': (-0x80000000, 0x7FFFFFFF),
})


@dataclasses.dataclass(frozen=True)
class Hello:
    """Host -> MCU handshake request carrying the host's protocol version."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    FORMAT: ClassVar[str] = '<B'
    host_version: int = PROTOCOL_VERSION


@dataclasses.dataclass(frozen=True)
class SetSpeed:
    """Host -> MCU wheel speed targets [counts/s], signed 32-bit."""

    TYPE: ClassVar[MsgType] = MsgType.SET_SPEED
    FORMAT: ClassVar[str] = '<ii'
    left: int = 0
    right: int = 0


@dataclasses.dataclass(frozen=True)
class Stop:
    """Host -> MCU: targets to zero and PWM to zero at once."""

    TYPE: ClassVar[MsgType] = MsgType.STOP
    FORMAT: ClassVar[str] = '<'


@dataclasses.dataclass(frozen=True)
class ResetCounters:
    """Host -> MCU: zero both encoder counters (reported with COUNTERS_ZEROED)."""

    TYPE: ClassVar[MsgType] = MsgType.RESET_COUNTERS
    FORMAT: ClassVar[str] = '<'


@dataclasses.dataclass(frozen=True)
class SetPid:
    """
    Host -> MCU wheel PID gains, float32.

    The loop error is in counts/s and the output in PWM units (-255..255);
    ``kf`` is a feed-forward gain on the target [PWM per count/s].
    """

    TYPE: ClassVar[MsgType] = MsgType.SET_PID
    FORMAT: ClassVar[str] = '<ffff'
    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    kf: float = 0.0


@dataclasses.dataclass(frozen=True)
class SetConfig:
    """Host -> MCU encoder report period and watchdog timeout [ms]."""

    TYPE: ClassVar[MsgType] = MsgType.SET_CONFIG
    FORMAT: ClassVar[str] = '<HH'
    sample_period_ms: int = 20
    watchdog_ms: int = 500


@dataclasses.dataclass(frozen=True)
class HelloReply:
    """MCU -> host handshake reply: versions, board, boot id, settings, clock [us]."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO_REPLY
    FORMAT: ClassVar[str] = '<BBBBHHHI'
    protocol_version: int = PROTOCOL_VERSION
    fw_major: int = 0
    fw_minor: int = 0
    board: int = Board.UNKNOWN
    boot_id: int = 0
    sample_period_ms: int = 20
    watchdog_ms: int = 500
    time_us: int = 0


@dataclasses.dataclass(frozen=True)
class EncoderReport:
    """
    MCU -> host encoder sample.

    ``time_us`` is the MCU clock (unsigned 32-bit, wraps), ``left``/``right``
    the cumulative quadrature counts (signed 32-bit, wrap), ``status`` the
    :class:`StatusFlag` bits, ``rx_errors`` the MCU's count of bad frames it
    received (unsigned 8-bit, wraps).
    """

    TYPE: ClassVar[MsgType] = MsgType.ENCODER
    FORMAT: ClassVar[str] = '<IiiBB'
    time_us: int = 0
    left: int = 0
    right: int = 0
    status: int = 0
    rx_errors: int = 0


@dataclasses.dataclass(frozen=True)
class Ack:
    """MCU -> host reply to every command except SET_SPEED."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    FORMAT: ClassVar[str] = '<BBB'
    cmd_type: int = 0
    cmd_seq: int = 0
    result: int = AckResult.OK


Message = Union[Hello, SetSpeed, Stop, ResetCounters, SetPid, SetConfig,
                HelloReply, EncoderReport, Ack]

MESSAGE_CLASSES = types.MappingProxyType({
    cls.TYPE: cls for cls in (Hello, SetSpeed, Stop, ResetCounters, SetPid, SetConfig,
                              HelloReply, EncoderReport, Ack)
})


@dataclasses.dataclass(frozen=True)
class Packet:
    """A decoded, CRC-checked frame: its sequence number and message."""

    seq: int
    message: Message

    @property
    def msg_type(self) -> MsgType:
        """Return the message type."""
        return self.message.TYPE


def crc32(data: bytes) -> int:
    """
    Compute CRC-32/ISO-HDLC.

    Width 32, poly 0x04C11DB7, init 0xFFFFFFFF, reflected in and out,
    xorout 0xFFFFFFFF; check value of ``b'123456789'`` is 0xCBF43926.

    :param data: bytes to checksum
    :returns: the CRC as an unsigned 32-bit integer
    """
    return zlib.crc32(data) & 0xFFFFFFFF


def cobs_encode(data: bytes) -> bytes:
    """
    Encode bytes with Consistent Overhead Byte Stuffing.

    :param data: raw bytes, may contain zeros
    :returns: encoded bytes without any zero (delimiter not appended)
    """
    out = bytearray([0])
    code_index = 0
    code = 1
    for byte in data:
        if byte == 0:
            out[code_index] = code
            code_index = len(out)
            out.append(0)
            code = 1
            continue
        out.append(byte)
        code += 1
        if code == 0xFF:
            out[code_index] = code
            code_index = len(out)
            out.append(0)
            code = 1
    out[code_index] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """
    Decode a COBS block (without its delimiter).

    :param data: encoded bytes
    :returns: the raw bytes
    :raises ProtocolError: on a zero byte or a code running past the end
    """
    out = bytearray()
    index = 0
    length = len(data)
    while index < length:
        code = data[index]
        if code == 0:
            raise ProtocolError('zero byte inside a COBS block')
        end = index + code
        if end > length:
            raise ProtocolError('COBS code runs past the end of the block')
        out += data[index + 1:end]
        index = end
        if code != 0xFF and index < length:
            out.append(0)
    return bytes(out)


def _check_fields(cls: type, values: Tuple) -> None:
    codes = cls.FORMAT[1:]
    for field, code, value in zip(dataclasses.fields(cls), codes, values):
        if code == 'f':
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'{cls.__name__}.{field.name} must be a finite number, '
                                 f'got {value!r}')
            continue
        low, high = _INT_RANGES[code]
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise ValueError(f'{cls.__name__}.{field.name} must be an integer in '
                             f'[{low}, {high}], got {value!r}')


def encode_frame(msg_type: int, seq: int, payload: bytes) -> bytes:
    """
    Build the wire bytes of one frame, delimiter included.

    :param msg_type: type byte 0..255
    :param seq: sequence number 0..255
    :param payload: message payload
    :returns: ``0x00 COBS(type, seq, payload, crc32 LE) 0x00``
    :raises ValueError: on out-of-range type/seq or an over-long payload
    """
    if not 0 <= msg_type <= 0xFF:
        raise ValueError(f'msg_type must be in [0, 255], got {msg_type}')
    if not 0 <= seq <= 0xFF:
        raise ValueError(f'seq must be in [0, 255], got {seq}')
    if len(payload) > MAX_FRAME_SIZE - HEADER_SIZE - CRC_SIZE:
        raise ValueError(f'payload must be at most {MAX_FRAME_SIZE - HEADER_SIZE - CRC_SIZE} '
                         f'bytes, got {len(payload)}')
    raw = bytes([msg_type, seq]) + payload
    raw += struct.pack('<I', crc32(raw))
    return bytes([FRAME_DELIMITER]) + cobs_encode(raw) + bytes([FRAME_DELIMITER])


def pack_payload(message: Message) -> bytes:
    """
    Serialise a message's fields.

    :param message: one of the message dataclasses
    :returns: the payload bytes
    :raises ValueError: when a field is out of its range
    """
    cls = type(message)
    if MESSAGE_CLASSES.get(getattr(cls, 'TYPE', None)) is not cls:
        raise ValueError(f'not a protocol message: {message!r}')
    values = dataclasses.astuple(message)
    _check_fields(cls, values)
    return struct.pack(cls.FORMAT, *values)


def encode(message: Message, seq: int) -> bytes:
    """
    Encode a message as a complete frame.

    :param message: one of the message dataclasses
    :param seq: sequence number 0..255
    :returns: the wire bytes, both delimiters included
    """
    return encode_frame(int(message.TYPE), seq, pack_payload(message))


def decode_payload(msg_type: int, payload: bytes) -> Message:
    """
    Deserialise a payload of a known type.

    :param msg_type: the type byte
    :param payload: the payload bytes
    :returns: the message
    :raises ProtocolError: unknown type or wrong payload length
    """
    cls = MESSAGE_CLASSES.get(msg_type)
    if cls is None:
        raise ProtocolError(f'unknown message type 0x{msg_type:02x}')
    if len(payload) != struct.calcsize(cls.FORMAT):
        raise ProtocolError(f'{cls.__name__} payload must be {struct.calcsize(cls.FORMAT)} '
                            f'bytes, got {len(payload)}')
    return cls(*struct.unpack(cls.FORMAT, payload))


def decode_frame(block: bytes) -> Packet:
    """
    Decode one COBS block (the bytes between two delimiters).

    :param block: encoded bytes without the delimiter
    :returns: the packet
    :raises ProtocolError: on any defect (COBS, length, CRC, type, payload size)
    """
    if len(block) > MAX_ENCODED_SIZE:
        raise ProtocolError(f'frame longer than {MAX_ENCODED_SIZE} bytes')
    raw = cobs_decode(block)
    if len(raw) < HEADER_SIZE + CRC_SIZE:
        raise ProtocolError(f'frame shorter than {HEADER_SIZE + CRC_SIZE} bytes')
    body, crc_bytes = raw[:-CRC_SIZE], raw[-CRC_SIZE:]
    if struct.unpack('<I', crc_bytes)[0] != crc32(body):
        raise CrcError('CRC mismatch')
    return Packet(seq=body[1], message=decode_payload(body[0], body[HEADER_SIZE:]))


@dataclasses.dataclass
class ParserStats:
    """Counters of a :class:`FrameParser`."""

    frames: int = 0          # valid frames yielded
    crc_errors: int = 0      # blocks whose CRC failed
    format_errors: int = 0   # bad COBS, too short, unknown type, wrong payload size
    overflows: int = 0       # blocks longer than any frame, discarded
    bytes_in: int = 0

    @property
    def bad_frames(self) -> int:
        """Return every discarded block."""
        return self.crc_errors + self.format_errors + self.overflows


class FrameParser:
    """
    Incremental, never-raising parser of the wmr byte stream.

    Feed it whatever the transport delivered; it returns the packets completed
    by those bytes, in order, and counts everything it had to discard.
    """

    def __init__(self) -> None:
        """Create an empty parser."""
        self._buffer = bytearray()
        self._discarding = False
        self.stats = ParserStats()
        self.last_error = ''

    def reset(self) -> None:
        """Forget a partial frame (after a reconnect), keeping the counters."""
        self._buffer.clear()
        self._discarding = False

    def feed(self, data: Union[bytes, bytearray, Iterable[int]]) -> List[Packet]:
        """
        Consume bytes.

        :param data: received bytes, any length, any alignment
        :returns: the packets completed by these bytes
        """
        data = bytes(data)
        self.stats.bytes_in += len(data)
        packets: List[Packet] = []
        start = 0
        while True:
            end = data.find(FRAME_DELIMITER, start)
            chunk = data[start:] if end < 0 else data[start:end]
            if not self._discarding:
                self._buffer += chunk
                if len(self._buffer) > MAX_ENCODED_SIZE:
                    # Too long to be a frame: skip to the next delimiter.
                    self.stats.overflows += 1
                    self.last_error = 'over-long frame'
                    self._buffer.clear()
                    self._discarding = True
            if end < 0:
                return packets
            start = end + 1
            if self._discarding:
                self._discarding = False
                continue
            if self._buffer:
                packet = self._decode(bytes(self._buffer))
                self._buffer.clear()
                if packet is not None:
                    packets.append(packet)

    def _decode(self, block: bytes) -> Optional[Packet]:
        try:
            packet = decode_frame(block)
        except CrcError as error:
            self.stats.crc_errors += 1
            self.last_error = str(error)
            return None
        except ProtocolError as error:
            self.stats.format_errors += 1
            self.last_error = str(error)
            return None
        self.stats.frames += 1
        return packet

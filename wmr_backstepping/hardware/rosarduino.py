"""
Codec of the ROSArduinoBridge serial protocol, for robots already flashed with it.

Commands are ASCII ended by CR, replies ASCII ended by CRLF:

- ``e`` -> ``"<left> <right>"`` cumulative encoder counts (32-bit ``long``);
- ``m L R`` -> ``OK``: wheel targets in counts per PID frame (1/30 s);
- ``o L R`` -> ``OK``: raw PWM, -255..255;
- ``r`` -> ``OK``: zero the encoders;
- ``u Kp:Kd:Ki:Ko`` -> ``OK``: integer PID gains;
- ``b`` -> the baud rate.

That protocol has no checksum, sequence number or timestamp.  This module
parses replies strictly: anything but two in-range integers is not an encoder
reading, so an empty reply or a timeout can never become zero counts.  No I/O.
"""

import math
import re
from typing import List, Optional, Tuple

PID_RATE = 30.0  # ROSArduinoBridge PID frames per second
AUTO_STOP_INTERVAL = 2.0  # [s] without m/o before its firmware stops the motors
DEFAULT_BAUD = 57600
MAX_PWM = 255
MAX_LINE = 64  # longest reply accepted [bytes]
LONG_MIN = -(1 << 31)
LONG_MAX = (1 << 31) - 1
OK_REPLY = 'OK'

_ENCODER_REPLY = re.compile(r'(-?\d{1,10}) (-?\d{1,10})')


def _int_arg(name: str, value: int, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f'{name} must be an integer in [{low}, {high}], got {value!r}')
    return value


def encode_read_encoders() -> bytes:
    """
    Build the ``e`` command.

    :returns: the command bytes
    """
    return b'e\r'


def encode_reset_encoders() -> bytes:
    """
    Build the ``r`` command.

    :returns: the command bytes
    """
    return b'r\r'


def encode_baud_query() -> bytes:
    """
    Build the ``b`` command.

    :returns: the command bytes
    """
    return b'b\r'


def encode_motor_speeds(left: int, right: int) -> bytes:
    """
    Build ``m L R``.

    :param left: left target [counts per PID frame]
    :param right: right target [counts per PID frame]
    :returns: the command bytes
    :raises ValueError: on non-integer or out-of-range targets
    """
    _int_arg('left', left, -32768, 32767)
    _int_arg('right', right, -32768, 32767)
    return f'm {left} {right}\r'.encode('ascii')


def encode_raw_pwm(left: int, right: int) -> bytes:
    """
    Build ``o L R``.

    :param left: left PWM, -255..255
    :param right: right PWM, -255..255
    :returns: the command bytes
    :raises ValueError: on out-of-range PWM
    """
    _int_arg('left', left, -MAX_PWM, MAX_PWM)
    _int_arg('right', right, -MAX_PWM, MAX_PWM)
    return f'o {left} {right}\r'.encode('ascii')


def encode_pid(kp: int, kd: int, ki: int, ko: int) -> bytes:
    """
    Build ``u Kp:Kd:Ki:Ko`` (that order, as the firmware parses it).

    :param kp: proportional gain, integer >= 0
    :param kd: derivative gain, integer >= 0
    :param ki: integral gain, integer >= 0
    :param ko: output divisor, integer >= 1
    :returns: the command bytes
    :raises ValueError: on out-of-range gains
    """
    _int_arg('kp', kp, 0, 32767)
    _int_arg('kd', kd, 0, 32767)
    _int_arg('ki', ki, 0, 32767)
    _int_arg('ko', ko, 1, 32767)
    return f'u {kp}:{kd}:{ki}:{ko}\r'.encode('ascii')


def counts_per_frame(counts_per_s: float, pid_rate: float = PID_RATE) -> int:
    """
    Convert a wheel target to the integer the ``m`` command takes.

    :param counts_per_s: target [counts/s]
    :param pid_rate: firmware PID rate [Hz]
    :returns: counts per PID frame, rounded to nearest and clamped to int16
    """
    if not math.isfinite(counts_per_s):
        raise ValueError(f'counts_per_s must be finite, got {counts_per_s!r}')
    value = int(round(counts_per_s / pid_rate))
    return max(-32768, min(32767, value))


def parse_encoder_reply(line: str) -> Optional[Tuple[int, int]]:
    """
    Parse the reply to ``e`` strictly.

    :param line: one reply line, CR/LF stripped
    :returns: (left, right) counts, or None if it is not exactly two 32-bit integers
    """
    match = _ENCODER_REPLY.fullmatch(line.strip(' '))
    if match is None:
        return None
    left, right = int(match.group(1)), int(match.group(2))
    if not (LONG_MIN <= left <= LONG_MAX and LONG_MIN <= right <= LONG_MAX):
        return None
    return left, right


class LineReader:
    """
    Split a byte stream into CRLF-ended ASCII lines, never raising.

    Bytes that are not printable ASCII make their line invalid; a line longer
    than :data:`MAX_LINE` is discarded up to its end.
    """

    def __init__(self) -> None:
        """Create an empty reader."""
        self._buffer = bytearray()
        self._discarding = False
        self.bad_lines = 0

    def clear(self) -> None:
        """Drop a partial line."""
        self._buffer.clear()
        self._discarding = False

    def feed(self, data: bytes) -> List[Optional[str]]:
        """
        Consume bytes.

        :param data: received bytes
        :returns: completed lines (without CR/LF); None for a line that was
            over-long or not printable ASCII
        """
        lines: List[Optional[str]] = []
        for byte in bytes(data):
            if byte == 0x0A:
                if self._discarding:
                    lines.append(None)
                    self.bad_lines += 1
                else:
                    text = bytes(self._buffer).rstrip(b'\r')
                    if all(0x20 <= b < 0x7F for b in text):
                        lines.append(text.decode('ascii'))
                    else:
                        lines.append(None)
                        self.bad_lines += 1
                self.clear()
                continue
            if self._discarding:
                continue
            self._buffer.append(byte)
            if len(self._buffer) > MAX_LINE:
                self._buffer.clear()
                self._discarding = True
        return lines

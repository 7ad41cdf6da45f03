"""
What both emulated firmwares share: a wheel speed loop's state, int32 counters.

The wmr and ROSArduinoBridge mirrors (``mcu_wmr``, ``mcu_rosarduino``) run
different PID laws over the same per-wheel memory, and both send their
counters as wrapping 32-bit integers.
"""


def wrap_int32(value: int) -> int:
    """
    Wrap a counter to a signed 32-bit integer, as the MCU's ``int32_t`` holds it.

    :param value: the unbounded count
    :returns: the value modulo 2**32, in [-2**31, 2**31)
    """
    return ((value + (1 << 31)) % (1 << 32)) - (1 << 31)


class Pid:
    """One wheel's speed loop; error in counts/s (wmr) or counts/frame (rosarduino)."""

    def __init__(self) -> None:
        """Create a loop at rest."""
        self.integral = 0.0
        self.last_measured = 0.0
        self.output = 0.0

    def reset(self) -> None:
        """Clear the integral and the output (the last measurement is kept)."""
        self.integral = 0.0
        self.output = 0.0

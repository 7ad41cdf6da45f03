"""
What both emulated firmwares share: int32 counters.

The wmr and ROSArduinoBridge mirrors (``mcu_wmr``, ``mcu_rosarduino``) run different PID
laws over the same per-wheel memory (:class:`~wmr_backstepping.core.wheel_pid.WheelLoop`:
the wmr law is its ``step``), and both send their counters as wrapping 32-bit integers.
"""


def wrap_int32(value: int) -> int:
    """
    Wrap a counter to a signed 32-bit integer, as the MCU's ``int32_t`` holds it.

    :param value: the unbounded count
    :returns: the value modulo 2**32, in [-2**31, 2**31)
    """
    return ((value + (1 << 31)) % (1 << 32)) - (1 << 31)

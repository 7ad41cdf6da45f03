"""
The wmr firmware's wheel speed loop, as ``firmware/wmr_firmware/wmr_firmware.ino`` runs it.

Per wheel, every :data:`PID_PERIOD`: the target and the measured speed in encoder counts
per second, the output a PWM duty in [-255, 255]. Feed-forward ``kf * target`` plus a PI
on the error, a derivative on the measurement (no kick at a new target), the integral
held while the output saturates in the error's direction, and a zero target switches the
motor off (no PID fighting encoder noise at rest). The emulated firmware
(``testing/mcu_wmr.py``) and the physics-engine plant (``runtime/engine.py``) step this one
implementation; the C firmware's constants are checked against these by a test.
"""

from dataclasses import dataclass
from typing import Tuple

#: Largest PWM duty (8-bit ``analogWrite``).
MAX_PWM = 255.0
#: The firmware's wheel loop period [s] (``PID_PERIOD_US``).
PID_PERIOD = 0.01


@dataclass(frozen=True)
class WheelGains:
    """
    The wheel loop's gains, in PWM per count/s (the firmware's ``wmr_set_pid_t``).

    Defaults are the firmware's own at boot.
    """

    kp: float = 0.0134
    ki: float = 0.167
    kd: float = 0.0
    kf: float = 0.0267


class WheelLoop:
    """One wheel's speed loop: its integral and its last measurement."""

    def __init__(self) -> None:
        """Create a loop at rest."""
        self.integral = 0.0
        self.last_measured = 0.0
        self.output = 0.0

    def reset(self) -> None:
        """Clear the integral and the output (the last measurement is kept)."""
        self.integral = 0.0
        self.output = 0.0

    def step(self, target: float, measured: float, dt: float,
             gains: WheelGains) -> Tuple[float, bool]:
        """
        Run one period of the loop.

        :param target: wanted speed [counts/s]
        :param measured: counts over the last period / its length [counts/s]
        :param dt: the period's length [s]
        :param gains: kp, ki, kd, kf (any object with those attributes)
        :returns: (PWM duty, whether it saturated against the error)
        """
        if target == 0.0:
            self.reset()
            self.last_measured = measured
            return 0.0, False
        error = target - measured
        derivative = (measured - self.last_measured) / dt
        self.last_measured = measured
        unclamped = gains.kf * target + gains.kp * error + self.integral - gains.kd * derivative
        output = max(-MAX_PWM, min(MAX_PWM, unclamped))
        saturated = False
        if output == unclamped or (output > 0) != (error > 0):
            # Integrate only when not pushing further into saturation.
            integral = self.integral + gains.ki * error * dt
            self.integral = max(-MAX_PWM, min(MAX_PWM, integral))
        else:
            saturated = True
        self.output = output
        return output, saturated

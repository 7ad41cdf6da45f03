"""
Physics of the emulated robot: two first-order wheel motors under a unicycle body.

This is the ground truth the emulated firmware drives with PWM and reads through
its quadrature counters; it knows nothing of any wire protocol.
"""

import dataclasses
import math
from typing import Tuple

from wmr_backstepping.hardware import protocol

MAX_PWM = 255.0
# Longest pose-integration substep inside one control interval [s].
POSE_SUBSTEP = 0.002


@dataclasses.dataclass(frozen=True)
class RobotParams:
    """
    Physical parameters of the emulated robot.

    :param wheel_radius: [m]
    :param track: distance between wheels [m]
    :param ticks_per_turn: encoder pulses per wheel turn
    :param quadrature_factor: counts per pulse
    :param max_wheel_speed: steady wheel speed at full PWM [rad/s]
    :param motor_time_constant: first-order motor time constant [s]
    """

    wheel_radius: float = 0.035
    track: float = 0.20
    ticks_per_turn: int = 600
    quadrature_factor: int = 4
    max_wheel_speed: float = 25.0
    motor_time_constant: float = 0.08

    def __post_init__(self) -> None:
        """Validate."""
        for name in ('wheel_radius', 'track', 'max_wheel_speed', 'motor_time_constant'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be > 0, got {value!r}')
        if self.ticks_per_turn <= 0:
            raise ValueError(f'ticks_per_turn must be > 0, got {self.ticks_per_turn!r}')
        if self.quadrature_factor not in (1, 2, 4):
            raise ValueError('quadrature_factor must be 1, 2 or 4, '
                             f'got {self.quadrature_factor!r}')

    @property
    def counts_per_rad(self) -> float:
        """Return decoded encoder counts per wheel radian."""
        return self.ticks_per_turn * self.quadrature_factor / (2.0 * math.pi)

    def default_gains(self) -> protocol.SetPid:
        """
        Return PID gains suited to these motors (error in counts/s, output PWM).

        :returns: gains with a feed-forward matching the motor's static gain
        """
        static_gain = self.max_wheel_speed * self.counts_per_rad / MAX_PWM  # counts/s per PWM
        kf = 1.0 / static_gain
        return protocol.SetPid(kp=0.5 * kf, ki=0.5 * kf / self.motor_time_constant,
                               kd=0.0, kf=kf)


class WheelMotor:
    """First-order wheel motor: speed relaxes to max_speed * pwm / 255."""

    def __init__(self, max_speed: float, time_constant: float) -> None:
        """
        Create a motor at rest.

        :param max_speed: steady speed at full PWM [rad/s]
        :param time_constant: [s]
        """
        self.max_speed = max_speed
        self.time_constant = time_constant
        self.speed = 0.0  # [rad/s]
        self.angle = 0.0  # [rad]

    def advance(self, pwm: float, dt: float) -> None:
        """
        Advance exactly under a PWM held constant.

        :param pwm: -255..255
        :param dt: [s]
        """
        steady = self.max_speed * pwm / MAX_PWM
        decay = math.exp(-dt / self.time_constant)
        self.angle += steady * dt + (self.speed - steady) * self.time_constant * (1.0 - decay)
        self.speed = steady + (self.speed - steady) * decay


class EmulatedRobot:
    """Two wheel motors and the unicycle body they carry (ground truth)."""

    def __init__(self, params: RobotParams) -> None:
        """
        Create a robot at the origin.

        :param params: physical parameters
        """
        self.params = params
        self.left = WheelMotor(params.max_wheel_speed, params.motor_time_constant)
        self.right = WheelMotor(params.max_wheel_speed, params.motor_time_constant)
        self.x = 0.0
        self.y = 0.0
        self.yaw = 0.0

    def advance(self, pwm_left: float, pwm_right: float, dt: float) -> None:
        """
        Advance wheels and body under constant PWM.

        :param pwm_left: -255..255
        :param pwm_right: -255..255
        :param dt: [s]
        """
        steps = max(1, int(math.ceil(dt / POSE_SUBSTEP)))
        h = dt / steps
        radius = self.params.wheel_radius
        for _ in range(steps):
            left0, right0 = self.left.angle, self.right.angle
            self.left.advance(pwm_left, h)
            self.right.advance(pwm_right, h)
            distance = 0.5 * radius * ((self.right.angle - right0) + (self.left.angle - left0))
            dyaw = radius * ((self.right.angle - right0) - (self.left.angle - left0)) \
                / self.params.track
            mid = self.yaw + 0.5 * dyaw
            self.x += distance * math.cos(mid)
            self.y += distance * math.sin(mid)
            self.yaw += dyaw

    def counts(self) -> Tuple[int, int]:
        """
        Return the quadrature counts since the robot was built.

        :returns: (left, right), floor of angle times counts per radian
        """
        cpr = self.params.counts_per_rad
        return (math.floor(self.left.angle * cpr), math.floor(self.right.angle * cpr))

    def body_velocity(self) -> Tuple[float, float]:
        """
        Return the true body velocities.

        :returns: (u [m/s], w [rad/s])
        """
        radius = self.params.wheel_radius
        return (0.5 * radius * (self.right.speed + self.left.speed),
                radius * (self.right.speed - self.left.speed) / self.params.track)

"""
Differential-drive wheel odometry, free of ROS.

Three layers, each usable alone:

- :class:`DiffDriveKinematics`: body velocities (u, w) <-> wheel angular speeds,
  and encoder counts <-> wheel angle;
- :class:`CounterUnwrapper` and :class:`EncoderTracker`: turn the raw, wrapping
  MCU counters and clock into continuous values that stay continuous across
  counter overflow, clock overflow and an MCU reset;
- :class:`DiffDriveOdometry`: pose of the axle centre by exact-arc integration
  (second-order Runge-Kutta when the heading change is ~0, as ros2_control's
  diff_drive_controller does), velocities from the sample timestamps given (MCU
  time, never arrival time).
"""

import collections
import math
from typing import Deque, Optional, Tuple

from wmr_backstepping.core.kernel import kernel

# Below this heading change [rad] the arc radius is ill-conditioned: use RK2.
EXACT_ARC_MIN_DYAW = 1e-6
QUADRATURE_FACTORS = (1, 2, 4)


@kernel
def wheels_to_body(left: float, right: float, radius: float, track: float) -> Tuple[float, float]:
    """
    Convert wheel quantities to the axle centre's: speeds to (u, w), or angles to (s, yaw).

    :param left: left wheel speed [rad/s] (or angle increment [rad])
    :param right: right wheel speed [rad/s] (or angle increment [rad])
    :param radius: wheel radius [m]
    :param track: distance between the wheels [m]
    :returns: (u [m/s], w [rad/s]), or (arc length [m], heading change [rad])
    """
    return 0.5 * radius * (right + left), radius * (right - left) / track


@kernel
def arc_step(x: float, y: float, yaw: float, distance: float,
             dyaw: float) -> Tuple[float, float, float]:
    """
    Move a pose along an arc (exact, or RK2 when the heading hardly changes).

    :param x: [m]
    :param y: [m]
    :param yaw: heading [rad]
    :param distance: arc length travelled by the axle centre [m]
    :param dyaw: heading change [rad]
    :returns: the new (x, y, yaw), yaw in [-pi, pi]
    """
    if abs(dyaw) < EXACT_ARC_MIN_DYAW:
        mid = yaw + 0.5 * dyaw
        x += distance * math.cos(mid)
        y += distance * math.sin(mid)
    else:
        radius = distance / dyaw
        new_yaw = yaw + dyaw
        x += radius * (math.sin(new_yaw) - math.sin(yaw))
        y -= radius * (math.cos(new_yaw) - math.cos(yaw))
    return x, y, math.atan2(math.sin(yaw + dyaw), math.cos(yaw + dyaw))


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0.0:
        raise ValueError(f'{name} must be a finite number > 0, got {value!r}')
    return float(value)


class DiffDriveKinematics:
    """Geometry of a differential-drive robot and its encoders."""

    def __init__(self, wheel_radius: float, track: float, ticks_per_turn: int = 600,
                 quadrature_factor: int = 4) -> None:
        """
        Check and store the geometry.

        :param wheel_radius: wheel radius [m], > 0
        :param track: distance between the wheel contact points [m], > 0
        :param ticks_per_turn: encoder pulses per wheel turn (per channel), > 0
        :param quadrature_factor: counts per pulse from quadrature decoding, 1, 2 or 4
        :raises ValueError: on any invalid parameter
        """
        self.wheel_radius = _positive('wheel_radius', wheel_radius)
        self.track = _positive('track', track)
        if isinstance(ticks_per_turn, bool) or not isinstance(ticks_per_turn, int) \
                or ticks_per_turn <= 0:
            raise ValueError(f'ticks_per_turn must be an integer > 0, got {ticks_per_turn!r}')
        if quadrature_factor not in QUADRATURE_FACTORS:
            raise ValueError(f'quadrature_factor must be one of {QUADRATURE_FACTORS}, '
                             f'got {quadrature_factor!r}')
        self.ticks_per_turn = ticks_per_turn
        self.quadrature_factor = int(quadrature_factor)

    @property
    def counts_per_turn(self) -> int:
        """Return the decoded counts per wheel turn."""
        return self.ticks_per_turn * self.quadrature_factor

    @property
    def counts_per_rad(self) -> float:
        """Return the decoded counts per radian of wheel rotation."""
        return self.counts_per_turn / (2.0 * math.pi)

    def ticks_to_rad(self, ticks: float) -> float:
        """
        Convert decoded counts to wheel angle.

        :param ticks: counts
        :returns: angle [rad]
        """
        return ticks / self.counts_per_rad

    def rad_to_ticks(self, angle: float) -> float:
        """
        Convert wheel angle to decoded counts (not rounded).

        :param angle: angle [rad]
        :returns: counts
        """
        return angle * self.counts_per_rad

    def body_to_wheels(self, linear: float, angular: float) -> Tuple[float, float]:
        """
        Convert body velocities to wheel angular speeds.

        :param linear: forward speed u [m/s]
        :param angular: yaw rate w [rad/s]
        :returns: (left, right) wheel speeds [rad/s]
        """
        half = 0.5 * self.track * angular
        return ((linear - half) / self.wheel_radius, (linear + half) / self.wheel_radius)

    def wheels_to_body(self, left: float, right: float) -> Tuple[float, float]:
        """
        Convert wheel angular speeds to body velocities.

        :param left: left wheel speed [rad/s]
        :param right: right wheel speed [rad/s]
        :returns: (u [m/s], w [rad/s])
        """
        return wheels_to_body(left, right, self.wheel_radius, self.track)

    def body_to_counts_per_s(self, linear: float, angular: float) -> Tuple[float, float]:
        """
        Convert body velocities to wheel speed targets in counts per second.

        :param linear: forward speed u [m/s]
        :param angular: yaw rate w [rad/s]
        :returns: (left, right) [counts/s], not rounded
        """
        left, right = self.body_to_wheels(linear, angular)
        return (self.rad_to_ticks(left), self.rad_to_ticks(right))


class CounterUnwrapper:
    """
    Extend a wrapping N-bit counter to an unbounded integer.

    Correct as long as the counter moves less than half its range between two
    readings (for a 16-bit counter and 2400 counts/turn: 13 turns per reading).
    """

    def __init__(self, bits: int = 32) -> None:
        """
        Create an unwrapper.

        :param bits: counter width, 8..64; raw values may be given signed or unsigned
        :raises ValueError: on an invalid width
        """
        if isinstance(bits, bool) or not isinstance(bits, int) or not 8 <= bits <= 64:
            raise ValueError(f'bits must be an integer in [8, 64], got {bits!r}')
        self.bits = bits
        self._modulus = 1 << bits
        self._half = 1 << (bits - 1)
        self._last_raw: Optional[int] = None
        self.value = 0

    def signed(self, raw: int) -> int:
        """
        Interpret a raw reading as a two's-complement signed value.

        :param raw: raw reading (signed or unsigned form)
        :returns: value in [-2^(bits-1), 2^(bits-1))
        """
        return ((int(raw) + self._half) % self._modulus) - self._half

    def delta(self, raw: int) -> int:
        """
        Return the signed change since the last reading without consuming it.

        :param raw: raw reading
        :returns: change in counts (0 before the first reading)
        """
        if self._last_raw is None:
            return 0
        return self.signed(int(raw) - self._last_raw)

    def update(self, raw: int) -> int:
        """
        Consume a reading.

        :param raw: raw reading
        :returns: the continuous value; the first reading gives its signed value
        """
        if self._last_raw is None:
            self.value = self.signed(raw)
        else:
            self.value += self.delta(raw)
        self._last_raw = int(raw) % self._modulus
        return self.value

    def rebase(self, raw: int) -> None:
        """
        Declare that the counter now reads ``raw`` without the value moving.

        :param raw: the raw reading the next delta is taken from
        """
        self._last_raw = int(raw) % self._modulus

    def reset(self) -> None:
        """Forget everything: the next reading starts afresh."""
        self._last_raw = None
        self.value = 0


class EncoderTracker:
    """
    Continuous MCU time and wheel counts from raw encoder reports.

    The MCU restarts its counters and clock from zero when it boots; after a
    restart (given by the caller, or detected here as the clock going
    backwards) the new epoch is appended to the old one, so the time and
    counts seen by odometry never jump.  The motion between the last report of
    the old epoch and the boot is lost (the motors are off while an MCU boots).
    """

    def __init__(self, counter_bits: int = 32, clock_bits: int = 32,
                 clock_tick: float = 1e-6) -> None:
        """
        Create a tracker.

        :param counter_bits: width of the wheel counters
        :param clock_bits: width of the MCU clock
        :param clock_tick: MCU clock resolution [s], > 0
        :raises ValueError: on invalid widths or tick
        """
        self.clock_tick = _positive('clock_tick', clock_tick)
        self._left = CounterUnwrapper(counter_bits)
        self._right = CounterUnwrapper(counter_bits)
        if isinstance(clock_bits, bool) or not isinstance(clock_bits, int) \
                or not 8 <= clock_bits <= 64:
            raise ValueError(f'clock_bits must be an integer in [8, 64], got {clock_bits!r}')
        self._clock_ticks = 0  # MCU ticks since the start of the epoch
        self._clock_half = 1 << (clock_bits - 1)
        self._clock_modulus = 1 << clock_bits
        self._last_clock_raw: Optional[int] = None
        self._time_offset = 0.0  # continuous time at the start of the epoch [s]
        self.restarts = 0
        self.last: Optional[Tuple[float, int, int]] = None

    def update(self, time_raw: int, left_raw: int, right_raw: int, restart: bool = False,
               zeroed_after: bool = False) -> Tuple[float, int, int]:
        """
        Consume one report.

        :param time_raw: MCU clock in ticks (wraps at clock_bits)
        :param left_raw: left counter (wraps at counter_bits)
        :param right_raw: right counter (wraps at counter_bits)
        :param restart: the MCU booted since the previous report
        :param zeroed_after: the MCU zeroed its counters right after this reading
        :returns: (time [s], left [counts], right [counts]), continuous
        """
        clock_raw = int(time_raw) % self._clock_modulus
        forward = 0
        if self.last is not None and not restart:
            forward = (clock_raw - self._last_clock_raw) % self._clock_modulus
            restart = forward >= self._clock_half  # the clock went backwards
        if self.last is None:
            self._time_offset = 0.0
            self._clock_ticks = clock_raw
        elif restart:
            # New epoch: counters and clock counted from zero at boot.
            self.restarts += 1
            self._time_offset = self.last[0]
            self._clock_ticks = clock_raw
            self._left.rebase(0)
            self._right.rebase(0)
        else:
            self._clock_ticks += forward
        left = self._left.update(left_raw)
        right = self._right.update(right_raw)
        elapsed = self._clock_ticks * self.clock_tick
        self._last_clock_raw = clock_raw
        if zeroed_after:
            self._left.rebase(0)
            self._right.rebase(0)
        self.last = (self._time_offset + elapsed, left, right)
        return self.last

    def reset(self) -> None:
        """Forget all history (a different robot, or a deliberate restart of odometry)."""
        self._left.reset()
        self._right.reset()
        self._clock_ticks = 0
        self._last_clock_raw = None
        self._time_offset = 0.0
        self.last = None


class DiffDriveOdometry:
    """Pose and velocity of the axle centre from wheel angles and their timestamps."""

    def __init__(self, kinematics: DiffDriveKinematics, velocity_window: int = 1) -> None:
        """
        Create odometry at the origin.

        :param kinematics: robot geometry
        :param velocity_window: number of last intervals averaged (time-weighted)
            for the velocities, >= 1
        :raises ValueError: on a bad window
        """
        if not isinstance(kinematics, DiffDriveKinematics):
            raise ValueError('kinematics must be a DiffDriveKinematics')
        if isinstance(velocity_window, bool) or not isinstance(velocity_window, int) \
                or velocity_window < 1:
            raise ValueError(f'velocity_window must be an integer >= 1, got {velocity_window!r}')
        self.kinematics = kinematics
        self._window: Deque[Tuple[float, float, float]] = collections.deque(
            maxlen=velocity_window)
        self._last: Optional[Tuple[float, float, float]] = None
        self.x = 0.0
        self.y = 0.0
        self.yaw = 0.0
        self.linear = 0.0
        self.angular = 0.0
        self.left_speed = 0.0
        self.right_speed = 0.0
        self.left_position = 0.0
        self.right_position = 0.0
        self.time: Optional[float] = None

    @property
    def initialized(self) -> bool:
        """Return whether a first sample has set the baseline."""
        return self._last is not None

    def reset_pose(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> None:
        """
        Set the pose, keeping the wheel baseline and velocities.

        :param x: position [m]
        :param y: position [m]
        :param yaw: heading [rad]
        """
        self.x, self.y, self.yaw = float(x), float(y), float(yaw)

    def rebase(self, time: float, left: float, right: float) -> None:
        """
        Take a new wheel baseline without moving the pose.

        :param time: timestamp [s]
        :param left: left wheel angle [rad]
        :param right: right wheel angle [rad]
        """
        self._last = (float(time), float(left), float(right))
        self._window.clear()
        self.time = float(time)
        self.left_position, self.right_position = float(left), float(right)

    def integrate(self, distance: float, dyaw: float) -> None:
        """
        Move the pose along an arc.

        :param distance: arc length travelled by the axle centre [m]
        :param dyaw: heading change [rad]
        """
        self.x, self.y, self.yaw = arc_step(self.x, self.y, self.yaw, distance, dyaw)

    def update(self, time: float, left: float, right: float) -> bool:
        """
        Consume one pair of wheel angles.

        A sample whose time does not advance is ignored entirely (a duplicate
        or out-of-order report), so no velocity spike can come from dt ~ 0.

        :param time: timestamp from the MCU clock [s]
        :param left: left wheel angle [rad], continuous
        :param right: right wheel angle [rad], continuous
        :returns: True when pose and velocities were updated
        """
        if self._last is None:
            self.rebase(time, left, right)
            return False
        last_time, last_left, last_right = self._last
        dt = float(time) - last_time
        if not dt > 0.0:
            return False
        d_left = float(left) - last_left
        d_right = float(right) - last_right
        distance, dyaw = self.kinematics.wheels_to_body(d_left, d_right)
        self.integrate(distance, dyaw)
        self._window.append((dt, d_left, d_right))
        total_dt = sum(item[0] for item in self._window)
        self.left_speed = sum(item[1] for item in self._window) / total_dt
        self.right_speed = sum(item[2] for item in self._window) / total_dt
        self.linear, self.angular = self.kinematics.wheels_to_body(
            self.left_speed, self.right_speed)
        self._last = (float(time), float(left), float(right))
        self.time = float(time)
        self.left_position, self.right_position = float(left), float(right)
        return True

    def update_ticks(self, time: float, left_ticks: float, right_ticks: float) -> bool:
        """
        Consume one pair of continuous encoder counts.

        :param time: timestamp from the MCU clock [s]
        :param left_ticks: left counts, continuous (see :class:`EncoderTracker`)
        :param right_ticks: right counts, continuous
        :returns: True when pose and velocities were updated
        """
        to_rad = self.kinematics.ticks_to_rad
        return self.update(time, to_rad(left_ticks), to_rad(right_ticks))

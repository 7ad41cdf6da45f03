"""
Reference trajectories for the point ``h`` ahead of the wheel axle.

A trajectory gives the desired position ``h_d(t)`` [m] of the controlled point
together with its analytic first and second time derivatives, which the
kinematic controller uses as feed-forward (docs/derivation.md section 2).  Everything
here is plain Python (numpy only while building a waypoint spline), so the
module imports neither rclpy nor message packages and ``sample()`` is cheap
enough to be called at several hundred hertz.

Kinds
-----
``Circle``
    ``h_d = c + R [cos phi, sin phi]``, ``phi = start_angle +/- 2 pi t / period``.
    The defaults are the paper's scenario: R = 2 m, 40 s per lap,
    counter-clockwise, starting at (2, 0).
``Figure8``
    Martins' benchmark ``x = cx + R sin(2 w t)``, ``y = cy + R cos(w t) - R``;
    it passes through the centre at t = 0.
``StraightLine``
    Constant speed along a heading, optionally reaching that speed through a
    quintic smoothstep speed ramp (position C3, so acceleration is continuous).
``Waypoints``
    A rest-to-rest minimum-jerk spline through a list of points; see below.

Times before t = 0: circle and figure-8 simply extend their closed forms
(they are periodic); line and waypoints hold the start point at rest, so a
reference that is sampled early never runs backwards.

Waypoint construction
---------------------
Knot times come from the chord lengths: an inner segment of length ``L`` lasts
``L / speed``; the first and last segments last ``k L / speed``, with
``k = 15/8`` for a single segment (the peak speed of a rest-to-rest quintic is
15/8 of its mean, so the peak equals ``speed``) and ``k = 3/2`` otherwise (the
end segments accelerate from, or brake to, rest).

Each axis is then the quintic spline (degree 5, continuous up to the 4th
derivative at every inner knot) that interpolates the waypoints at their knot
times with zero velocity and zero acceleration at both ends.  Among all
twice-differentiable curves through the points with those end conditions it
is the one with the least integral of squared jerk, and it is unique.  It is
built per segment as a quintic Hermite piece from the position, velocity and
acceleration at its two knots; the inner knots' velocities and accelerations
are the unknowns of one linear system (continuity of jerk and snap at every
inner knot, two equations per knot and axis) solved once with numpy.
``sample()`` then bisects the knot times and evaluates one polynomial with
plain floats.  After the last knot the trajectory holds the last point.
"""

import abc
import bisect
import dataclasses
import inspect
import math
from typing import Dict, List, Sequence, Tuple, Type

import numpy as np

Vector2 = Tuple[float, float]

# Consecutive waypoints closer than this [m] would give a zero-length segment.
_MIN_SEGMENT_LENGTH = 1e-9


@dataclasses.dataclass(frozen=True)
class TrajectorySample:
    """
    Desired state of the controlled point at one instant.

    :param t: time [s]
    :param position: desired position h_d (x, y) [m]
    :param velocity: first time derivative of h_d [m/s]
    :param acceleration: second time derivative of h_d [m/s^2]
    """

    t: float
    position: Tuple[float, float]
    velocity: Tuple[float, float]
    acceleration: Tuple[float, float]


def _real(name: str, value: object, unit: str) -> float:
    """
    Return ``value`` as a finite float.

    :param name: field name used in the error message
    :param value: candidate value
    :param unit: unit shown in the error message
    :returns: the value as a float
    :raises ValueError: if it is not a finite real number
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f'{name} must be a finite number [{unit}] (got {value!r})')
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f'{name} must be a finite number [{unit}] (got {number!r})')
    return number


def _positive(name: str, value: object, unit: str) -> float:
    """
    Return ``value`` as a finite float that is strictly positive.

    :param name: field name used in the error message
    :param value: candidate value
    :param unit: unit shown in the error message
    :returns: the value as a float
    :raises ValueError: if it is not finite or not > 0
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f'{name} must be a finite number > 0 {unit} (got {value!r})')
    number = float(value)
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f'{name} must be > 0 {unit} and finite (got {number!r})')
    return number


def _point(name: str, value: object) -> Vector2:
    """
    Return ``value`` as a pair of finite floats.

    :param name: field name used in the error message
    :param value: candidate (x, y) pair [m]
    :returns: the pair as a tuple of floats
    :raises ValueError: if it is not two finite numbers
    """
    message = f'{name} must be a pair (x, y) of finite numbers [m] (got {value!r})'
    try:
        x_value, y_value = value
    except (TypeError, ValueError):
        raise ValueError(message) from None
    try:
        return (_real(name, x_value, 'm'), _real(name, y_value, 'm'))
    except ValueError:
        raise ValueError(message) from None


def _at_rest(t: float, point: Vector2) -> TrajectorySample:
    """
    Build a sample that holds ``point`` with zero velocity and acceleration.

    :param t: time [s]
    :param point: held position [m]
    :returns: the sample
    """
    return TrajectorySample(t, point, (0.0, 0.0), (0.0, 0.0))


def _check_time(t: float) -> float:
    """
    Return the sample time as a float, refusing NaN and infinities.

    :param t: time [s]
    :returns: the time as a float
    :raises ValueError: if it is not finite
    """
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f't must be a finite time [s] (got {t!r})')
    return t


class Trajectory(abc.ABC):
    """Desired trajectory h_d(t) of the point ahead of the axle."""

    @abc.abstractmethod
    def sample(self, t: float) -> TrajectorySample:
        """
        Evaluate the reference at one time.

        :param t: time since the start of the trajectory [s]
        :returns: position, velocity and acceleration at ``t``
        :raises ValueError: if ``t`` is not finite
        """

    @property
    @abc.abstractmethod
    def duration(self) -> float:
        """Time [s] after which the reference stops changing, or ``math.inf``."""

    def path(self, t_start: float, t_end: float, count: int) -> List[TrajectorySample]:
        """
        Sample the trajectory at evenly spaced times, both ends included.

        :param t_start: first time [s]
        :param t_end: last time [s], not before ``t_start``
        :param count: number of samples, >= 1 (1 gives only ``t_start``)
        :returns: the samples in time order
        :raises ValueError: on non-finite times, ``t_end < t_start`` or a bad count
        """
        t_start = _real('t_start', t_start, 's')
        t_end = _real('t_end', t_end, 's')
        if t_end < t_start:
            raise ValueError(f't_end must be >= t_start = {t_start!r} s (got {t_end!r})')
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise ValueError(f'count must be an integer >= 1 (got {count!r})')
        if count == 1:
            return [self.sample(t_start)]
        step = (t_end - t_start) / (count - 1)
        # The last time is set exactly so rounding never leaves it short of t_end.
        times = [t_start + i * step for i in range(count - 1)] + [t_end]
        return [self.sample(t) for t in times]


class Circle(Trajectory):
    """
    Circle at constant speed: h_d = c + R [cos phi, sin phi].

    ``phi = start_angle + 2 pi t / period`` counter-clockwise, ``-`` clockwise.
    The defaults are the paper's scenario (starts at (2, 0), one lap in 40 s).
    """

    def __init__(
        self,
        center: Sequence[float] = (0.0, 0.0),
        radius: float = 2.0,
        period: float = 40.0,
        counter_clockwise: bool = True,
        start_angle: float = 0.0,
    ) -> None:
        """
        Build the circle.

        :param center: centre (x, y) [m]
        :param radius: radius R [m], > 0
        :param period: time for one lap [s], > 0
        :param counter_clockwise: direction of travel (True: CCW seen from +z)
        :param start_angle: angle phi at t = 0 [rad], measured from +x
        :raises ValueError: on an invalid parameter
        """
        self._center = _point('center', center)
        self._radius = _positive('radius', radius, 'm')
        self._period = _positive('period', period, 's')
        if not isinstance(counter_clockwise, (bool, np.bool_)):
            raise ValueError(f'counter_clockwise must be a bool (got {counter_clockwise!r})')
        self._start_angle = _real('start_angle', start_angle, 'rad')
        direction = 1.0 if counter_clockwise else -1.0
        self._rate = direction * 2.0 * math.pi / self._period  # dphi/dt [rad/s]

    @property
    def duration(self) -> float:
        """Infinite: the circle repeats forever."""
        return math.inf

    @property
    def period(self) -> float:
        """Time for one lap [s]."""
        return self._period

    @property
    def speed(self) -> float:
        """Speed along the circle [m/s]: 2 pi R / period."""
        return abs(self._rate) * self._radius

    def sample(self, t: float) -> TrajectorySample:
        """
        Evaluate the circle; negative times extend the same motion backwards.

        :param t: time [s]
        :returns: position, velocity and acceleration at ``t``
        """
        t = _check_time(t)
        phi = self._start_angle + self._rate * t
        cos_phi = math.cos(phi)
        sin_phi = math.sin(phi)
        radius = self._radius
        rate = self._rate
        return TrajectorySample(
            t,
            (self._center[0] + radius * cos_phi, self._center[1] + radius * sin_phi),
            (-radius * rate * sin_phi, radius * rate * cos_phi),
            (-radius * rate * rate * cos_phi, -radius * rate * rate * sin_phi),
        )


class Figure8(Trajectory):
    """
    Martins' figure-8: x = cx + R sin(2 w t), y = cy + R cos(w t) - R.

    It passes through the centre at t = 0 and repeats every 2 pi / w seconds.
    """

    def __init__(
        self,
        radius: float = 1.0,
        omega: float = 0.25,
        center: Sequence[float] = (0.0, 0.0),
    ) -> None:
        """
        Build the figure-8.

        :param radius: amplitude R [m], > 0
        :param omega: angular frequency w [rad/s], > 0
        :param center: point (cx, cy) passed at t = 0 [m]
        :raises ValueError: on an invalid parameter
        """
        self._radius = _positive('radius', radius, 'm')
        self._omega = _positive('omega', omega, 'rad/s')
        self._center = _point('center', center)

    @property
    def duration(self) -> float:
        """Infinite: the figure-8 repeats forever."""
        return math.inf

    @property
    def period(self) -> float:
        """Time for one full figure [s]: 2 pi / w."""
        return 2.0 * math.pi / self._omega

    def sample(self, t: float) -> TrajectorySample:
        """
        Evaluate the figure-8; negative times extend the same motion backwards.

        :param t: time [s]
        :returns: position, velocity and acceleration at ``t``
        """
        t = _check_time(t)
        radius = self._radius
        omega = self._omega
        sin_2 = math.sin(2.0 * omega * t)
        cos_2 = math.cos(2.0 * omega * t)
        sin_1 = math.sin(omega * t)
        cos_1 = math.cos(omega * t)
        return TrajectorySample(
            t,
            (self._center[0] + radius * sin_2, self._center[1] + radius * cos_1 - radius),
            (2.0 * omega * radius * cos_2, -omega * radius * sin_1),
            (-4.0 * omega * omega * radius * sin_2, -omega * omega * radius * cos_1),
        )


class StraightLine(Trajectory):
    """
    Straight line along ``heading`` at constant ``speed``.

    With ``acceleration_time > 0`` the speed follows the quintic smoothstep
    ``speed * (10 x^3 - 15 x^4 + 6 x^5)``, ``x = t / acceleration_time``, from 0
    to ``speed``, so velocity and acceleration stay continuous (the ramp's
    acceleration starts and ends at zero).  Before t = 0 it holds ``start`` at
    rest; with no ramp the velocity therefore steps to ``speed`` at t = 0.
    """

    def __init__(
        self,
        start: Sequence[float] = (0.0, 0.0),
        heading: float = 0.0,
        speed: float = 0.2,
        acceleration_time: float = 0.0,
    ) -> None:
        """
        Build the line.

        :param start: position at t = 0 [m]
        :param heading: direction of travel [rad], measured from +x
        :param speed: cruising speed [m/s], > 0
        :param acceleration_time: duration of the speed ramp from rest [s], >= 0
        :raises ValueError: on an invalid parameter
        """
        self._start = _point('start', start)
        self._heading = _real('heading', heading, 'rad')
        self._speed = _positive('speed', speed, 'm/s')
        ramp = _real('acceleration_time', acceleration_time, 's')
        if ramp < 0.0:
            raise ValueError(f'acceleration_time must be >= 0 s (got {ramp!r})')
        self._ramp = ramp
        self._direction = (math.cos(self._heading), math.sin(self._heading))

    @property
    def duration(self) -> float:
        """Infinite: the line goes on forever."""
        return math.inf

    def _progress(self, t: float) -> Tuple[float, float, float]:
        """
        Distance travelled along the line and its first two derivatives.

        :param t: time [s], >= 0
        :returns: (distance [m], speed [m/s], tangential acceleration [m/s^2])
        """
        speed = self._speed
        ramp = self._ramp
        if t >= ramp:
            # The smoothstep ramp covers exactly half the distance of full speed.
            return (speed * (t - 0.5 * ramp), speed, 0.0)
        x = t / ramp
        x2 = x * x
        x3 = x2 * x
        distance = speed * ramp * x3 * x * (2.5 - 3.0 * x + x2)
        velocity = speed * x3 * (10.0 - 15.0 * x + 6.0 * x2)
        acceleration = speed / ramp * 30.0 * x2 * (1.0 - 2.0 * x + x2)
        return (distance, velocity, acceleration)

    def sample(self, t: float) -> TrajectorySample:
        """
        Evaluate the line; before t = 0 it holds the start point at rest.

        :param t: time [s]
        :returns: position, velocity and acceleration at ``t``
        """
        t = _check_time(t)
        if t < 0.0:
            return _at_rest(t, self._start)
        distance, speed, acceleration = self._progress(t)
        ux, uy = self._direction
        return TrajectorySample(
            t,
            (self._start[0] + distance * ux, self._start[1] + distance * uy),
            (speed * ux, speed * uy),
            (acceleration * ux, acceleration * uy),
        )


def _quintic_coefficients(
    p0: float, v0: float, a0: float, p1: float, v1: float, a1: float, duration: float,
) -> Tuple[float, ...]:
    """
    Coefficients c0..c5 of the quintic with given end states over ``duration``.

    :param p0: position at the start
    :param v0: velocity at the start
    :param a0: acceleration at the start
    :param p1: position at the end
    :param v1: velocity at the end
    :param a1: acceleration at the end
    :param duration: segment duration [s], > 0
    :returns: (c0, ..., c5) with p(tau) = sum c_k tau^k, tau in [0, duration]
    """
    t1 = duration
    t2 = t1 * t1
    # Residuals left after the start state's Taylor terms.
    gap_p = p1 - p0 - v0 * t1 - 0.5 * a0 * t2
    gap_v = v1 - v0 - a0 * t1
    gap_a = a1 - a0
    c3 = (20.0 * gap_p - 8.0 * gap_v * t1 + gap_a * t2) / (2.0 * t2 * t1)
    c4 = (-15.0 * gap_p + 7.0 * gap_v * t1 - gap_a * t2) / (t2 * t2)
    c5 = (12.0 * gap_p - 6.0 * gap_v * t1 + gap_a * t2) / (2.0 * t2 * t2 * t1)
    return (p0, v0, 0.5 * a0, c3, c4, c5)


def _end_derivative_rows(duration: float) -> Dict[str, np.ndarray]:
    """
    Jerk and snap at both ends of a quintic Hermite piece, as linear rows.

    Each row multiplies the state vector (p0, v0, a0, p1, v1, a1).

    :param duration: segment duration T [s], > 0
    :returns: rows 'jerk_start', 'snap_start', 'jerk_end', 'snap_end'
    """
    t1 = duration
    gap_p = np.array([-1.0, -t1, -0.5 * t1 * t1, 1.0, 0.0, 0.0])
    gap_v = np.array([0.0, -1.0, -t1, 0.0, 1.0, 0.0])
    gap_a = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 1.0])
    # From the c3..c5 formulas: jerk = 6 c3 + 24 c4 tau + 60 c5 tau^2, snap = 24 c4 + 120 c5 tau.
    return {
        'jerk_start': (60.0 * gap_p - 24.0 * t1 * gap_v + 3.0 * t1 ** 2 * gap_a) / t1 ** 3,
        'snap_start': (-360.0 * gap_p + 168.0 * t1 * gap_v - 24.0 * t1 ** 2 * gap_a) / t1 ** 4,
        'jerk_end': (60.0 * gap_p - 36.0 * t1 * gap_v + 9.0 * t1 ** 2 * gap_a) / t1 ** 3,
        'snap_end': (360.0 * gap_p - 192.0 * t1 * gap_v + 36.0 * t1 ** 2 * gap_a) / t1 ** 4,
    }


def _parse_points(points: object) -> List[Vector2]:
    """
    Read waypoints given as (x, y) pairs or as a flat [x0, y0, x1, y1, ...] list.

    The flat form is what a ROS double-array parameter can carry.

    :param points: the waypoints [m]
    :returns: the waypoints as float pairs
    :raises ValueError: if they are malformed, fewer than two or repeat consecutively
    """
    try:
        items = list(points)
    except TypeError:
        raise ValueError(
            f'points must be a sequence of (x, y) pairs [m] (got {points!r})') from None
    is_flat = bool(items) and all(
        isinstance(item, (int, float, np.integer, np.floating)) and not isinstance(item, bool)
        for item in items)
    if is_flat:
        if len(items) % 2:
            raise ValueError(
                f'points given as a flat list must have an even length (got {len(items)})')
        items = [(items[i], items[i + 1]) for i in range(0, len(items), 2)]
    parsed = [_point(f'points[{index}]', item) for index, item in enumerate(items)]
    if len(parsed) < 2:
        raise ValueError(f'points must hold at least 2 waypoints (got {len(parsed)})')
    for index in range(1, len(parsed)):
        if math.dist(parsed[index - 1], parsed[index]) < _MIN_SEGMENT_LENGTH:
            raise ValueError(
                f'points[{index}] must differ from points[{index - 1}]: consecutive waypoints '
                f'must be > {_MIN_SEGMENT_LENGTH} m apart (got {parsed[index]!r} twice)')
    return parsed


class Waypoints(Trajectory):
    """
    Rest-to-rest minimum-jerk spline through waypoints (see the module docstring).

    Before t = 0 it holds the first point and after ``duration`` the last one,
    both at rest.
    """

    # Stretch of the end segments' durations, which start or end at rest.
    _SINGLE_SEGMENT_STRETCH = 15.0 / 8.0
    _END_SEGMENT_STRETCH = 1.5

    def __init__(self, points: Sequence[Sequence[float]], speed: float = 0.2) -> None:
        """
        Build the spline.

        :param points: waypoints [m], at least 2, as (x, y) pairs or a flat
            [x0, y0, x1, y1, ...] list; consecutive points must differ
        :param speed: nominal speed along the path [m/s], > 0
        :raises ValueError: on an invalid parameter
        """
        self._points = tuple(_parse_points(points))
        self._speed = _positive('speed', speed, 'm/s')
        durations = self._segment_durations()
        knots = [0.0]
        for duration in durations:
            knots.append(knots[-1] + duration)
        self._knots = tuple(knots)
        velocities, accelerations = self._solve_knot_states(durations)
        # Per segment, per axis: quintic coefficients in local time tau = t - knot.
        segments = []
        for index, duration in enumerate(durations):
            segments.append(tuple(
                _quintic_coefficients(
                    self._points[index][axis], velocities[index][axis],
                    accelerations[index][axis], self._points[index + 1][axis],
                    velocities[index + 1][axis], accelerations[index + 1][axis], duration)
                for axis in (0, 1)))
        self._segments = tuple(segments)

    @property
    def duration(self) -> float:
        """Time [s] at which the last waypoint is reached."""
        return self._knots[-1]

    @property
    def knot_times(self) -> Tuple[float, ...]:
        """Return the times [s] at which the spline passes each waypoint, in order."""
        return self._knots

    @property
    def points(self) -> Tuple[Vector2, ...]:
        """Return the waypoints [m]."""
        return self._points

    def _segment_durations(self) -> List[float]:
        """
        Segment durations from chord length and nominal speed.

        :returns: one duration [s] per segment
        """
        durations = [math.dist(self._points[i], self._points[i + 1]) / self._speed
                     for i in range(len(self._points) - 1)]
        if len(durations) == 1:
            durations[0] *= self._SINGLE_SEGMENT_STRETCH
        else:
            durations[0] *= self._END_SEGMENT_STRETCH
            durations[-1] *= self._END_SEGMENT_STRETCH
        return durations

    def _solve_knot_states(
        self, durations: List[float],
    ) -> Tuple[List[Vector2], List[Vector2]]:
        """
        Velocities and accelerations at the knots that make jerk and snap continuous.

        :param durations: segment durations [s]
        :returns: (velocities, accelerations), one (x, y) pair per knot
        """
        count = len(self._points)
        velocities = [(0.0, 0.0)] * count
        accelerations = [(0.0, 0.0)] * count
        inner = count - 2
        if inner == 0:
            return velocities, accelerations
        positions = np.array(self._points)
        # Unknowns: v and a at inner knots 1..count-2, laid out [v_1, a_1, v_2, a_2, ...].
        matrix = np.zeros((2 * inner, 2 * inner))
        rhs = np.zeros((2 * inner, 2))
        rows = [_end_derivative_rows(duration) for duration in durations]

        def add(equation: int, knot: int, row: np.ndarray) -> None:
            # Spread a row acting on (p, v, a) of one knot into the unknowns or the rhs.
            rhs[equation] -= row[0] * positions[knot]
            if 0 < knot < count - 1:  # end knots have v = a = 0, nothing to add
                column = 2 * (knot - 1)
                matrix[equation, column] += row[1]
                matrix[equation, column + 1] += row[2]

        for knot in range(1, count - 1):
            before = rows[knot - 1]
            after = rows[knot]
            for offset, name in ((0, 'jerk'), (1, 'snap')):
                equation = 2 * (knot - 1) + offset
                # End of the segment before minus start of the segment after = 0.
                add(equation, knot - 1, before[name + '_end'][:3])
                add(equation, knot, before[name + '_end'][3:])
                add(equation, knot, -after[name + '_start'][:3])
                add(equation, knot + 1, -after[name + '_start'][3:])
        solution = np.linalg.solve(matrix, rhs)
        for knot in range(1, count - 1):
            column = 2 * (knot - 1)
            velocities[knot] = (float(solution[column, 0]), float(solution[column, 1]))
            accelerations[knot] = (
                float(solution[column + 1, 0]), float(solution[column + 1, 1]))
        return velocities, accelerations

    def sample(self, t: float) -> TrajectorySample:
        """
        Evaluate the spline; it holds the first/last point at rest outside [0, duration].

        :param t: time [s]
        :returns: position, velocity and acceleration at ``t``
        """
        t = _check_time(t)
        if t <= 0.0:
            return _at_rest(t, self._points[0])
        if t >= self._knots[-1]:
            return _at_rest(t, self._points[-1])
        index = bisect.bisect_right(self._knots, t) - 1
        tau = t - self._knots[index]
        position = []
        velocity = []
        acceleration = []
        for c0, c1, c2, c3, c4, c5 in self._segments[index]:
            position.append(c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5)))))
            velocity.append(
                c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5))))
            acceleration.append(
                2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5)))
        return TrajectorySample(
            t, (position[0], position[1]), (velocity[0], velocity[1]),
            (acceleration[0], acceleration[1]))


def _trajectory_kinds() -> Dict[str, Type[Trajectory]]:
    """
    Map factory kind names to trajectory classes.

    :returns: kind name -> class
    """
    return {
        'circle': Circle,
        'figure8': Figure8,
        'line': StraightLine,
        'waypoints': Waypoints,
    }


def make_trajectory(kind: str, **params: object) -> Trajectory:
    """
    Build a trajectory from a kind name and that kind's constructor parameters.

    :param kind: 'circle', 'figure8', 'line' or 'waypoints'
    :param params: keyword arguments of that kind's constructor
    :returns: the trajectory
    :raises ValueError: on an unknown kind, an unknown parameter name or an invalid value
    """
    kinds = _trajectory_kinds()
    if not isinstance(kind, str) or kind not in kinds:
        raise ValueError(
            f'kind must be one of {", ".join(sorted(kinds))} (got {kind!r})')
    cls = kinds[kind]
    accepted = [name for name in inspect.signature(cls.__init__).parameters if name != 'self']
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(
            f'unknown parameter(s) for {kind!r}: {", ".join(unknown)}; '
            f'allowed: {", ".join(accepted)}')
    return cls(**params)


def extrapolate(sample: TrajectorySample, dt: float) -> TrajectorySample:
    """
    Carry a reference sample forward in time with its derivatives (second-order Taylor).

    Controllers receive the reference and the odometry on separate topics; this aligns the
    last reference with the odometry stamp (over one 5 ms period on the paper's circle the
    error is ~1e-10 m).

    :param sample: the last reference sample
    :param dt: time from the sample to the wanted instant [s]
    :returns: the sample at ``sample.t + dt``
    """
    (x, y), (vx, vy), (ax, ay) = sample.position, sample.velocity, sample.acceleration
    half = 0.5 * dt * dt
    return TrajectorySample(sample.t + dt, (x + vx * dt + ax * half, y + vy * dt + ay * half),
                            (vx + ax * dt, vy + ay * dt), (ax, ay))

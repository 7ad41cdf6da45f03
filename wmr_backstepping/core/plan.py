"""
Plans given at run time: a new reference that continues the current one without a jump.

Everything takes time as numbers on the reference's time axis (clock time minus the
generator's ``start_time``) and imports no ROS.

A plan starts from a :class:`TrajectorySample` of the running reference (its time, h_d,
h_d', h_d'') and runs through waypoints as a chain of quintic Hermite segments, each
fixed by the position, velocity and acceleration at its two knots:

* the first knot is the start sample itself, so h_d, h_d' and h_d'' are continuous at
  the switch (C2);
* an inner knot passes its waypoint with the Catmull-Rom velocity
  ``(P[i+1] - P[i-1]) / (t[i+1] - t[i-1])`` and zero acceleration, shared by the two
  segments that meet there (C2 at every knot);
* the last knot is the last waypoint at rest, which is then held.

Without times, a segment of length ``L`` first lasts ``L / speed`` (the first one longer
when it starts slowly, the last one 1.5 times longer: it brakes to rest); the peak speed
and acceleration of every segment are then sampled and each segment that breaks a limit
is stretched by the ratio (speed falls as 1 / stretch, acceleration as 1 / stretch^2),
until none does. With times (stamps) the knots are those times and a plan that would
break a limit is refused. When the running reference already moves faster (or accelerates
harder) than a limit, that limit is raised to the reference's own value plus 2 %; when no
stretch brings an unstamped plan within the limits from such a start, the plan first
brakes to rest (as :func:`stop_trajectory`) and then runs from there.

A goal pose gets a second-to-last knot ``d`` before the goal against its heading ``u``
(``d`` a third of the distance, at most 1 m), passed at ``1.5 d / T`` along ``u`` (``T``
the last segment's duration): the last segment is then a straight braking quintic along
``u`` whose speed falls monotonically to zero, so the robot arrives along the heading.

:func:`stop_trajectory` brakes from a sample to rest: its velocity is the cubic Hermite
from (h_d', h_d'') to (0, 0) over the shortest duration whose acceleration stays within
the limit, then it holds. :class:`Switched` joins the running and the new trajectory at
the switch time.
"""

import bisect
import dataclasses
import math
from typing import List, Optional, Sequence, Tuple

from wmr_backstepping.core.trajectory import (
    _quintic_coefficients, Trajectory, TrajectorySample)

Vector2 = Tuple[float, float]
KnotState = Tuple[Vector2, Vector2, Vector2]

#: Consecutive waypoints closer than this [m] are a repeated point.
MIN_SEPARATION = 1e-3

#: An unstamped plan's first waypoint this close [m] to the reference is its start.
START_TOLERANCE = 1e-3

#: Samples per segment when the peaks are checked.
SAMPLES_PER_SEGMENT = 64

#: Unstamped plans are timed to this fraction of the limits (margin over the sampling).
TIMING_MARGIN = 0.98

#: A limit the running reference already exceeds is raised to its value times this.
START_ALLOWANCE = 1.02

_MAX_STRETCHES = 60

#: Longest stretch of one segment before an unstamped plan brakes first instead.
_MAX_STRETCH = 100.0


class PlanRefused(ValueError):
    """A plan that cannot be run; the message is the reason."""


@dataclasses.dataclass(frozen=True)
class PlanLimits:
    """
    Limits and defaults of plans.

    :param max_speed: largest |h_d'| [m/s]
    :param max_acceleration: largest |h_d''| [m/s^2]
    :param speed: cruise speed of unstamped plans [m/s], <= max_speed
    :param max_points: most waypoints in one plan
    :param workspace: (x_min, y_min, x_max, y_max) [m] every waypoint must lie in
    """

    max_speed: float = 0.5
    max_acceleration: float = 0.5
    speed: float = 0.2
    max_points: int = 100
    workspace: Tuple[float, float, float, float] = (-100.0, -100.0, 100.0, 100.0)

    def __post_init__(self) -> None:
        """Validate the fields."""
        for name in ('max_speed', 'max_acceleration', 'speed'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a finite number > 0 (got {value!r})')
        if self.speed > self.max_speed:
            raise ValueError(f'plan_speed {self.speed!r} m/s must be <= plan_max_speed '
                             f'{self.max_speed!r} m/s')
        if isinstance(self.max_points, bool) or not isinstance(self.max_points, int) or \
                self.max_points < 2:
            raise ValueError(f'plan_max_points must be an integer >= 2 (got {self.max_points!r})')
        box = tuple(self.workspace)
        if len(box) != 4 or not all(math.isfinite(v) for v in box) or \
                not (box[0] < box[2] and box[1] < box[3]):
            raise ValueError('workspace must be [x_min, y_min, x_max, y_max] with x_min < x_max '
                             f'and y_min < y_max (got {list(box)!r})')


def limits_from(values: dict) -> PlanLimits:
    """
    Build the limits from the trajectory generator's parameter values.

    :param values: parameter name -> value
    :returns: the limits
    :raises ValueError: on a bad combination
    """
    return PlanLimits(float(values['plan_max_speed']), float(values['plan_max_acceleration']),
                      float(values['plan_speed']), int(values['plan_max_points']),
                      tuple(float(v) for v in values['workspace']))


def _norm(vector: Sequence[float]) -> float:
    return math.hypot(vector[0], vector[1])


def check_points(points: Sequence[Sequence[float]], limits: PlanLimits,
                 minimum: int = 2) -> Optional[str]:
    """
    Say what is wrong with a list of waypoints, if anything.

    :param points: waypoints (x, y) [m]
    :param limits: the limits (point count, workspace)
    :param minimum: fewest points allowed (2 for a plan, 1 for a goal)
    :returns: the reason for refusing them, or None when they are fine
    """
    if not points:
        return 'no waypoints'
    if len(points) < minimum:
        return f'a single point: a plan needs at least {minimum} waypoints'
    if len(points) > limits.max_points:
        return f'{len(points)} waypoints: more than plan_max_points = {limits.max_points}'
    for index, point in enumerate(points):
        if not all(math.isfinite(value) for value in point):
            return f'waypoint {index} is not finite ({point[0]!r}, {point[1]!r})'
    x_min, y_min, x_max, y_max = limits.workspace
    for index, (x, y) in enumerate(points):
        if not (x_min <= x <= x_max and y_min <= y <= y_max):
            return (f'waypoint {index} ({x:g}, {y:g}) is outside the workspace '
                    f'[{x_min:g}, {y_min:g}, {x_max:g}, {y_max:g}]')
    for index in range(1, len(points)):
        if math.dist(points[index - 1], points[index]) < MIN_SEPARATION:
            return (f'waypoints {index - 1} and {index} repeat the same point '
                    f'({points[index][0]:g}, {points[index][1]:g})')
    return None


def check_times(times: Sequence[float], after: float) -> Optional[str]:
    """
    Say what is wrong with waypoint times, if anything.

    :param times: the time of each waypoint [s]
    :param after: the switch time: the first waypoint must come later [s]
    :returns: the reason for refusing them, or None when they are fine
    """
    for index, time in enumerate(times):
        if not math.isfinite(time):
            return f'the time of waypoint {index} is not finite ({time!r})'
    if times and times[0] <= after:
        return (f'the time of waypoint 0 ({times[0]:.3f} s) is not after the switch time '
                f'({after:.3f} s)')
    for index in range(1, len(times)):
        if times[index] <= times[index - 1]:
            return (f'the times go backwards: waypoint {index} at {times[index]:.3f} s is not '
                    f'after waypoint {index - 1} at {times[index - 1]:.3f} s')
    return None


class PlanTrajectory(Trajectory):
    """
    Quintic Hermite segments between knot states (time on the reference axis).

    Before the first knot it extends the first state with its constant acceleration (a
    :class:`Switched` never asks for it); after the last knot it holds the last state,
    which is at rest for every plan built here.

    :param knots: knot times [s], increasing (one knot: hold its state)
    :param states: (position, velocity, acceleration) at each knot
    """

    def __init__(self, knots: Sequence[float], states: Sequence[KnotState]) -> None:
        if len(knots) != len(states) or not knots:
            raise ValueError('need one state per knot, at least one knot')
        self._knots = tuple(float(t) for t in knots)
        self._states = tuple(states)
        segments = []
        for index in range(len(knots) - 1):
            duration = self._knots[index + 1] - self._knots[index]
            if not duration > 0.0:
                raise ValueError(f'knot times must increase (segment {index}: {duration!r} s)')
            (p0, v0, a0), (p1, v1, a1) = states[index], states[index + 1]
            segments.append(tuple(
                _quintic_coefficients(p0[axis], v0[axis], a0[axis], p1[axis], v1[axis],
                                      a1[axis], duration) for axis in (0, 1)))
        self._segments = tuple(segments)

    @property
    def duration(self) -> float:
        """Return the time [s] of the last knot (on the reference axis)."""
        return self._knots[-1]

    @property
    def start_time(self) -> float:
        """Return the time [s] of the first knot: the switch."""
        return self._knots[0]

    @property
    def knot_times(self) -> Tuple[float, ...]:
        """Return the knot times [s]."""
        return self._knots

    @property
    def points(self) -> Tuple[Vector2, ...]:
        """Return the knot positions [m] (the start first)."""
        return tuple(state[0] for state in self._states)

    @property
    def states(self) -> Tuple[KnotState, ...]:
        """Return the (position, velocity, acceleration) at each knot."""
        return self._states

    def sample(self, t: float) -> TrajectorySample:
        """
        Evaluate the plan.

        :param t: time [s] on the reference axis
        :returns: position, velocity and acceleration at ``t``
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f't must be a finite time [s] (got {t!r})')
        if t >= self._knots[-1]:
            position, velocity, acceleration = self._states[-1]
            return TrajectorySample(t, position, velocity, acceleration)
        if t < self._knots[0]:
            (x, y), (vx, vy), (ax, ay) = self._states[0]
            dt = t - self._knots[0]
            half = 0.5 * dt * dt
            return TrajectorySample(t, (x + vx * dt + ax * half, y + vy * dt + ay * half),
                                    (vx + ax * dt, vy + ay * dt), (ax, ay))
        index = bisect.bisect_right(self._knots, t) - 1
        tau = t - self._knots[index]
        position, velocity, acceleration = [], [], []
        for c0, c1, c2, c3, c4, c5 in self._segments[index]:
            position.append(c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5)))))
            velocity.append(
                c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5))))
            acceleration.append(
                2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5)))
        return TrajectorySample(t, (position[0], position[1]), (velocity[0], velocity[1]),
                                (acceleration[0], acceleration[1]))

    def segment_peaks(self, per_segment: int = SAMPLES_PER_SEGMENT) -> List[Vector2]:
        """
        Return the largest |h_d'| and |h_d''| of each segment, found by sampling.

        :param per_segment: samples per segment (both ends included)
        :returns: [(peak speed [m/s], peak acceleration [m/s^2])], one per segment
        """
        peaks = []
        for index in range(len(self._knots) - 1):
            start, end = self._knots[index], self._knots[index + 1]
            speed = acceleration = 0.0
            for k in range(per_segment + 1):
                sample = self.sample(min(start + (end - start) * k / per_segment,
                                         math.nextafter(end, start)))
                speed = max(speed, _norm(sample.velocity))
                acceleration = max(acceleration, _norm(sample.acceleration))
            peaks.append((speed, acceleration))
        return peaks

    def peaks(self, per_segment: int = SAMPLES_PER_SEGMENT) -> Vector2:
        """
        Return the largest |h_d'| and |h_d''| found by sampling every segment.

        :param per_segment: samples per segment (both ends included)
        :returns: (peak speed [m/s], peak acceleration [m/s^2])
        """
        peaks = self.segment_peaks(per_segment) or [(0.0, 0.0)]
        return max(p[0] for p in peaks), max(p[1] for p in peaks)


class Switched(Trajectory):
    """
    The running trajectory before ``at``, the new one from ``at`` on.

    :param before: the trajectory that was running
    :param after: the new trajectory (same time axis)
    :param at: switch time [s]
    """

    def __init__(self, before: Trajectory, after: Trajectory, at: float) -> None:
        self.before = before
        self.after = after
        self.at = float(at)

    @property
    def duration(self) -> float:
        """Return the new trajectory's duration."""
        return self.after.duration

    def sample(self, t: float) -> TrajectorySample:
        """
        Evaluate whichever trajectory runs at ``t``.

        :param t: time [s]
        :returns: the sample
        """
        return self.after.sample(t) if t >= self.at else self.before.sample(t)


class Held(Trajectory):
    """
    A reference at rest where another one was at an instant: the robot held in place.

    :param at: the instant [s]
    :param position: the position held [m]
    """

    def __init__(self, at: float, position: Vector2) -> None:
        self.at = float(at)
        self.position = (float(position[0]), float(position[1]))

    @property
    def duration(self) -> float:
        """Return the instant: the reference does not change after it."""
        return self.at

    def sample(self, t: float) -> TrajectorySample:
        """Return the held position at rest, at any time [s]."""
        return TrajectorySample(float(t), self.position, (0.0, 0.0), (0.0, 0.0))


class Shifted(Trajectory):
    """
    A trajectory later by ``shift``: its sample of ``t`` is the original's of ``t - shift``.

    :param original: the trajectory
    :param shift: the delay [s]
    """

    def __init__(self, original: Trajectory, shift: float) -> None:
        self.original = original
        self.shift = float(shift)

    @property
    def duration(self) -> float:
        """Return the original's duration, later by the shift."""
        return self.original.duration + self.shift

    def sample(self, t: float) -> TrajectorySample:
        """Evaluate the original at ``t - shift``, stamped ``t`` [s]."""
        sample = self.original.sample(t - self.shift)
        return TrajectorySample(float(t), sample.position, sample.velocity, sample.acceleration)


class ReferenceHold:
    """
    Hold the running reference where it is while the robot is stopped, then resume it.

    A robot stopped by its loop's supervision (runtime/supervision.py) stands on its path
    while a time-based reference runs on: resumed, it would catch up across the path (a
    chord of the circle, 0.8 m from it after 6 s of a 2 m circle). Held, the reference stops
    where it is at the switch instant and, resumed, goes on from there, later by the time
    held: the path is the same, position continuous; the speed steps from 0 to the
    original's (the controllers' feedforward), as a robot stopped on its path resumes.
    """

    def __init__(self) -> None:
        self._held: Optional[Tuple[Trajectory, float]] = None

    @property
    def holding(self) -> bool:
        """Return whether the reference is held."""
        return self._held is not None

    def hold(self, running: Trajectory, at: float) -> Trajectory:
        """
        Return the reference held from ``at`` on (``running`` before it).

        :param running: the running reference
        :param at: the switch instant [s] (the farthest one sent: no sent point changes)
        :returns: the new running reference; ``running`` itself when already held
        """
        if self._held is not None:
            return running
        self._held = (running, float(at))
        return Switched(running, Held(at, running.sample(at).position), at)

    def resume(self, running: Trajectory, at: float) -> Tuple[Trajectory, float]:
        """
        Return the reference resumed at ``at`` and the time it was held.

        :param running: the running (held) reference
        :param at: the switch instant [s]
        :returns: (the new running reference, the shift [s]); ``(running, 0)`` when not held
        """
        if self._held is None:
            return running, 0.0
        original, held_at = self._held
        self._held = None
        shift = max(0.0, float(at) - held_at)
        return Switched(running, Shifted(original, shift), at), shift


def _effective(limit: float, value: float, margin: float) -> float:
    """Return a limit lowered by ``margin`` but never below the start's own value."""
    return max(limit * margin, value * START_ALLOWANCE)


def _catmull_rom(points: Sequence[Vector2], knots: Sequence[float],
                 start: KnotState, last_velocity: Optional[Vector2]) -> List[KnotState]:
    """Return the knot states: the start, Catmull-Rom inner knots, the end at rest."""
    states = [start]
    last = len(points) - 1
    for index in range(1, last):
        span = knots[index + 1] - knots[index - 1]
        velocity = ((points[index + 1][0] - points[index - 1][0]) / span,
                    (points[index + 1][1] - points[index - 1][1]) / span)
        if index == last - 1 and last_velocity is not None:
            velocity = last_velocity
        states.append((points[index], velocity, (0.0, 0.0)))
    states.append((points[last], (0.0, 0.0), (0.0, 0.0)))
    return states


def _build(start: TrajectorySample, points: List[Vector2], limits: PlanLimits,
           times: Optional[List[float]], heading: Optional[float]) -> PlanTrajectory:
    """Time and build a plan from the start through ``points`` (see the module docstring)."""
    speed0 = _norm(start.velocity)
    accel0 = _norm(start.acceleration)
    first: KnotState = (start.position, start.velocity, start.acceleration)
    chain = [tuple(start.position)] + points
    direction = None if heading is None else (math.cos(heading), math.sin(heading))

    def make(knots: List[float]) -> PlanTrajectory:
        last_velocity = None
        if direction is not None:
            approach = 1.5 * math.dist(chain[-2], chain[-1]) / (knots[-1] - knots[-2])
            last_velocity = (approach * direction[0], approach * direction[1])
        return PlanTrajectory(knots, _catmull_rom(chain, knots, first, last_velocity))

    if times is not None:
        plan = make([start.t] + list(times))
        peak_speed, peak_accel = plan.peaks()
        top_speed = _effective(limits.max_speed, speed0, 1.0)
        top_accel = _effective(limits.max_acceleration, accel0, 1.0)
        if peak_speed > top_speed:
            raise PlanRefused(f'the waypoint times need {peak_speed:.3f} m/s, more than '
                              f'plan_max_speed = {limits.max_speed:g} m/s')
        if peak_accel > top_accel:
            raise PlanRefused(f'the waypoint times need {peak_accel:.3f} m/s^2, more than '
                              f'plan_max_acceleration = {limits.max_acceleration:g} m/s^2')
        return plan
    lengths = [math.dist(chain[i], chain[i + 1]) for i in range(len(chain) - 1)]
    durations = [length / limits.speed for length in lengths]
    durations[0] *= 1.5 - 0.5 * min(speed0 / limits.speed, 1.0)
    if len(durations) > 1:
        durations[-1] *= 1.5
    elif speed0 < 0.5 * limits.speed:
        durations[0] = lengths[0] / limits.speed * 15.0 / 8.0
    top_speed = _effective(limits.max_speed, speed0, TIMING_MARGIN)
    top_accel = _effective(limits.max_acceleration, accel0, TIMING_MARGIN)
    initial = list(durations)
    for _ in range(_MAX_STRETCHES):
        if any(d > _MAX_STRETCH * d0 for d, d0 in zip(durations, initial)):
            break  # this start cannot turn within the limits: brake first
        knots = [start.t]
        for duration in durations:
            knots.append(knots[-1] + duration)
        plan = make(knots)
        peaks = plan.segment_peaks()
        if all(speed <= top_speed and accel <= top_accel for speed, accel in peaks):
            return plan
        # Stretch the segments that break a limit (the speed falls as 1 / stretch, the
        # acceleration as 1 / stretch^2).
        for index, (speed, accel) in enumerate(peaks):
            factor = max(speed / top_speed, math.sqrt(accel / top_accel))
            if factor > 1.0:
                durations[index] *= min(max(factor, 1.05), 2.0)
    if speed0 > 0.0 or accel0 > 0.0:
        # Too fast a start to turn within the limits: brake to rest first, then plan.
        brake = stop_trajectory(start, limits.max_acceleration)
        rest = brake.sample(brake.duration)
        after = _build(rest, points, limits, None, heading)
        return PlanTrajectory(brake.knot_times + after.knot_times[1:],
                              brake.states + after.states[1:])
    raise PlanRefused(f'no timing within plan_max_speed = {limits.max_speed:g} m/s and '
                      f'plan_max_acceleration = {limits.max_acceleration:g} m/s^2 from the '
                      'current reference')


def plan_trajectory(start: TrajectorySample, points: Sequence[Sequence[float]],
                    limits: PlanLimits,
                    times: Optional[Sequence[float]] = None) -> PlanTrajectory:
    """
    Build the plan that continues ``start`` through the waypoints and ends at rest.

    :param start: the running reference at the switch (its ``t`` is the switch time)
    :param points: waypoints (x, y) [m], at least 2
    :param limits: speed, acceleration, count and workspace limits
    :param times: the time of each waypoint [s, reference axis], or None to time the plan
    :returns: the plan
    :raises PlanRefused: with the reason when the plan is refused
    """
    points = [(float(p[0]), float(p[1])) for p in points]
    reason = check_points(points, limits)
    if reason is None and times is not None:
        if len(times) != len(points):
            reason = f'{len(times)} times for {len(points)} waypoints'
        else:
            reason = check_times([float(t) for t in times], start.t)
    if reason is not None:
        raise PlanRefused(reason)
    if times is None and math.dist(points[0], start.position) < START_TOLERANCE:
        points = points[1:]  # the plan starts where the reference is
    return _build(start, points, limits, None if times is None else list(times), None)


def goal_trajectory(start: TrajectorySample, goal: Sequence[float], heading: Optional[float],
                    limits: PlanLimits) -> PlanTrajectory:
    """
    Build the smooth path from the running reference to a goal, arriving along ``heading``.

    :param start: the running reference at the switch
    :param goal: goal position (x, y) [m]
    :param heading: direction of arrival [rad], or None for any
    :param limits: the limits
    :returns: the plan
    :raises PlanRefused: with the reason when the goal is refused
    """
    goal = (float(goal[0]), float(goal[1]))
    reason = check_points([goal], limits, minimum=1)
    if reason is None and heading is not None and not math.isfinite(heading):
        reason = f'the goal heading is not finite ({heading!r})'
    if reason is None and math.dist(goal, start.position) < MIN_SEPARATION:
        reason = 'the goal repeats the point where the reference already is'
    if reason is not None:
        raise PlanRefused(reason)
    if heading is None:
        return _build(start, [goal], limits, None, None)
    distance = math.dist(goal, start.position)
    back = min(distance / 3.0, 1.0)
    approach = (goal[0] - back * math.cos(heading), goal[1] - back * math.sin(heading))
    return _build(start, [approach, goal], limits, None, heading)


def stop_trajectory(start: TrajectorySample, max_acceleration: float) -> PlanTrajectory:
    """
    Brake from the running reference to rest within the acceleration limit, then hold.

    :param start: the running reference at the switch
    :param max_acceleration: the limit on |h_d''| [m/s^2] (raised to the start's own
        acceleration when that is larger)
    :returns: the braking trajectory (a single knot when already at rest)
    """
    (x, y), (vx, vy), (ax, ay) = start.position, start.velocity, start.acceleration
    speed = math.hypot(vx, vy)
    if speed < 1e-12 and math.hypot(ax, ay) < 1e-12:
        return PlanTrajectory([start.t], [((x, y), (0.0, 0.0), (0.0, 0.0))])
    top = max(max_acceleration * TIMING_MARGIN, math.hypot(ax, ay) * START_ALLOWANCE)
    duration = max(1.5 * speed / top, 0.05)
    first: KnotState = ((x, y), (vx, vy), (ax, ay))
    for _ in range(_MAX_STRETCHES):
        # The velocity is the cubic Hermite (v, a) -> (0, 0): it covers v T / 2 + a T^2 / 12.
        end = (x + vx * duration / 2.0 + ax * duration ** 2 / 12.0,
               y + vy * duration / 2.0 + ay * duration ** 2 / 12.0)
        plan = PlanTrajectory([start.t, start.t + duration],
                              [first, (end, (0.0, 0.0), (0.0, 0.0))])
        if plan.peaks()[1] <= top:
            return plan
        duration *= 1.1
    return plan

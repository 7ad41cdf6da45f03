"""Tests for the run-time plans in wmr_backstepping.core.plan (no ROS)."""

import math

import pytest

from wmr_backstepping.core.plan import (
    check_points, goal_trajectory, limits_from, plan_trajectory, PlanLimits, PlanRefused,
    ReferenceHold, stop_trajectory, Switched)
from wmr_backstepping.core.trajectory import Circle, Figure8, TrajectorySample, Waypoints

LIMITS = PlanLimits(max_speed=0.5, max_acceleration=0.5, speed=0.2, max_points=10,
                    workspace=(-5.0, -5.0, 5.0, 5.0))
CIRCLE = Circle()  # the paper's circle: 0.314 m/s, 0.049 m/s^2
T0 = 3.0
SQUARE = [(1.0, 1.0), (0.0, 2.0), (-1.0, 0.0), (0.0, -1.0)]


def _norm(vector):
    return math.hypot(vector[0], vector[1])


def _dense(trajectory, t_start, t_end, count=4000):
    return [trajectory.sample(t_start + (t_end - t_start) * k / count)
            for k in range(count + 1)]


def _assert_continuous_at(trajectory, before, t0):
    """Check that the switched trajectory has the old h_d, h_d', h_d'' at t0 and after."""
    new = trajectory.sample(t0)
    old = before.sample(t0)
    assert new.position == pytest.approx(old.position, abs=1e-12)
    assert new.velocity == pytest.approx(old.velocity, abs=1e-12)
    assert new.acceleration == pytest.approx(old.acceleration, abs=1e-12)
    # One-sided: 1 ms after the switch nothing has moved further than smooth motion allows.
    dt = 1e-3
    later = trajectory.sample(t0 + dt)
    for axis in (0, 1):
        assert later.position[axis] == pytest.approx(
            old.position[axis] + old.velocity[axis] * dt
            + 0.5 * old.acceleration[axis] * dt * dt, abs=1e-8)
        assert later.velocity[axis] == pytest.approx(
            old.velocity[axis] + old.acceleration[axis] * dt, abs=1e-5)
        assert later.acceleration[axis] == pytest.approx(old.acceleration[axis], abs=5e-2)


def _assert_within(trajectory, t_start, t_end, limits=LIMITS):
    samples = _dense(trajectory, t_start, t_end)
    assert max(_norm(s.velocity) for s in samples) <= limits.max_speed
    assert max(_norm(s.acceleration) for s in samples) <= limits.max_acceleration


def test_plan_continues_the_running_reference_without_a_jump():
    start = CIRCLE.sample(T0)
    plan = plan_trajectory(start, SQUARE, LIMITS)
    switched = Switched(CIRCLE, plan, T0)
    _assert_continuous_at(switched, CIRCLE, T0)
    # Before the switch it is the old trajectory.
    assert switched.sample(T0 - 1.0).position == CIRCLE.sample(T0 - 1.0).position
    # A plan that ignored the current motion (a rest-to-rest spline) jumps in h_d'.
    naive = Waypoints([start.position] + SQUARE, speed=0.2)
    assert _norm(naive.sample(0.0).velocity) == 0.0 != _norm(start.velocity)


def test_plan_passes_every_waypoint_within_the_limits_and_ends_at_rest():
    start = Figure8().sample(1.0)
    plan = plan_trajectory(start, SQUARE, LIMITS)
    knots = plan.knot_times
    assert knots[0] == T0 - 2.0
    assert len(knots) == len(SQUARE) + 1
    for time, point in zip(knots[1:], SQUARE):
        assert plan.sample(time).position == pytest.approx(point, abs=1e-12)
    _assert_within(plan, knots[0], knots[-1])
    end = plan.sample(plan.duration)
    assert end.position == pytest.approx(SQUARE[-1], abs=1e-12)
    assert end.velocity == (0.0, 0.0) and end.acceleration == (0.0, 0.0)
    # Just before the end it is nearly at rest too (no jump into the hold).
    almost = plan.sample(plan.duration - 1e-3)
    assert _norm(almost.velocity) < 1e-4 and _norm(almost.acceleration) < 0.1
    assert plan.sample(plan.duration + 100.0).position == pytest.approx(SQUARE[-1])


def test_tight_limits_stretch_the_timing():
    start = CIRCLE.sample(T0)
    slow = PlanLimits(max_speed=0.35, max_acceleration=0.08, speed=0.3)
    plan = plan_trajectory(start, SQUARE, slow)
    loose = plan_trajectory(start, SQUARE, PlanLimits(speed=0.3))
    assert plan.duration > loose.duration
    _assert_within(plan, plan.start_time, plan.duration, slow)
    speed, acceleration = plan.peaks()
    assert acceleration > 0.9 * slow.max_acceleration  # not stretched more than needed


def test_first_waypoint_at_the_reference_is_the_start():
    rest = TrajectorySample(0.0, (1.0, 1.0), (0.0, 0.0), (0.0, 0.0))
    plan = plan_trajectory(rest, [(1.0, 1.0), (2.0, 1.0)], LIMITS)
    assert plan.points == ((1.0, 1.0), (2.0, 1.0))
    assert plan.sample(plan.duration).position == (2.0, 1.0)


def test_stamps_are_honoured():
    start = CIRCLE.sample(T0)
    times = [T0 + 8.0, T0 + 16.0, T0 + 24.0, T0 + 32.0]
    plan = plan_trajectory(start, SQUARE, LIMITS, times)
    assert plan.knot_times == (T0, *times)
    for time, point in zip(times, SQUARE):
        assert plan.sample(time).position == pytest.approx(point, abs=1e-12)
    _assert_within(plan, T0, times[-1])
    _assert_continuous_at(Switched(CIRCLE, plan, T0), CIRCLE, T0)


@pytest.mark.parametrize('times, reason', [
    ([T0 + 1.0, T0 + 2.0, T0 + 3.0, T0 + 4.0], 'more than plan_max_speed = 0.5 m/s'),
    ([T0 + 5.0, T0 + 10.0, T0 + 15.0, T0 + 15.5], 'more than plan_max_speed'),
    ([T0 + 8.0, T0 + 7.0, T0 + 24.0, T0 + 32.0], 'the times go backwards: waypoint 1'),
    ([T0 + 8.0, T0 + 8.0, T0 + 24.0, T0 + 32.0], 'the times go backwards'),
    ([T0 - 1.0, T0 + 8.0, T0 + 24.0, T0 + 32.0], 'is not after the switch time'),
    ([T0 + 8.0, T0 + 16.0, T0 + 24.0], '3 times for 4 waypoints'),
])
def test_bad_stamps_are_refused(times, reason):
    with pytest.raises(PlanRefused, match=reason.replace('.', r'\.')):
        plan_trajectory(CIRCLE.sample(T0), SQUARE, LIMITS, times)


def test_stamps_needing_too_much_acceleration_are_refused():
    # Slow in the mean but a sharp reversal at each point: acceleration is the limit.
    points = [(1.0, 0.0), (0.0, 0.0), (1.0, 0.0)]
    rest = TrajectorySample(0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    with pytest.raises(PlanRefused, match='plan_max_acceleration = 0.5 m/s'):
        plan_trajectory(rest, points, PlanLimits(max_speed=10.0), [2.0, 4.0, 6.0])


@pytest.mark.parametrize('points, reason', [
    ([], 'no waypoints'),
    ([(1.0, 1.0)], 'a single point'),
    ([(1.0, 1.0), (math.nan, 0.0)], 'waypoint 1 is not finite'),
    ([(1.0, 1.0), (math.inf, 0.0)], 'waypoint 1 is not finite'),
    ([(1.0, 1.0), (1.0, 1.0), (2.0, 2.0)], 'waypoints 0 and 1 repeat the same point'),
    ([(float(i), 0.0) for i in range(-5, 6)], '11 waypoints: more than plan_max_points = 10'),
    ([(1.0, 1.0), (6.0, 0.0)], r'waypoint 1 \(6, 0\) is outside the workspace \[-5, -5, 5, 5\]'),
])
def test_bad_waypoints_are_refused_with_the_reason(points, reason):
    assert check_points(points, LIMITS) is not None
    with pytest.raises(PlanRefused, match=reason):
        plan_trajectory(CIRCLE.sample(T0), points, LIMITS)


def test_goal_arrives_along_its_heading():
    start = CIRCLE.sample(T0)
    for goal, heading in (((0.0, 0.0), math.pi), ((3.0, 3.0), -math.pi / 2),
                          ((-2.0, 1.0), 0.3)):
        plan = goal_trajectory(start, goal, heading, LIMITS)
        _assert_continuous_at(Switched(CIRCLE, plan, T0), CIRCLE, T0)
        _assert_within(plan, T0, plan.duration)
        end = plan.sample(plan.duration)
        assert end.position == pytest.approx(goal, abs=1e-12) and end.velocity == (0.0, 0.0)
        for before in (1.0, 0.3, 0.01):
            velocity = plan.sample(plan.duration - before).velocity
            direction = math.atan2(velocity[1], velocity[0])
            assert math.cos(direction - heading) == pytest.approx(1.0, abs=1e-9)
        # Monotone braking along the heading: never backwards on the approach.
        approach_start = plan.knot_times[-2]
        for sample in _dense(plan, approach_start, plan.duration, 400)[:-1]:
            along = sample.velocity[0] * math.cos(heading) + sample.velocity[1] * math.sin(heading)
            assert along > 0.0


def test_goal_needs_only_one_point_but_not_the_current_one():
    start = CIRCLE.sample(T0)
    plan = goal_trajectory(start, (1.0, 1.0), None, LIMITS)
    assert plan.sample(plan.duration).position == (1.0, 1.0)
    with pytest.raises(PlanRefused, match='the goal repeats the point'):
        goal_trajectory(start, start.position, 0.0, LIMITS)
    with pytest.raises(PlanRefused, match='outside the workspace'):
        goal_trajectory(start, (9.0, 0.0), 0.0, LIMITS)
    with pytest.raises(PlanRefused, match='not finite'):
        goal_trajectory(start, (math.nan, 0.0), 0.0, LIMITS)
    with pytest.raises(PlanRefused, match='heading is not finite'):
        goal_trajectory(start, (1.0, 0.0), math.inf, LIMITS)


def test_stop_brakes_within_the_limit_and_holds():
    start = Figure8().sample(2.0)
    for limit in (0.5, 0.25):  # above its own 0.217 m/s^2
        stop = stop_trajectory(start, limit)
        _assert_continuous_at(Switched(Figure8(), stop, 2.0), Figure8(), 2.0)
        samples = _dense(stop, 2.0, stop.duration)
        assert max(_norm(s.acceleration) for s in samples) <= limit
        # The speed only falls: it brakes, never turns back.
        speeds = [_norm(s.velocity) for s in samples]
        assert all(b <= a + 1e-12 for a, b in zip(speeds, speeds[1:]))
        held = stop.sample(stop.duration + 10.0)
        assert held.velocity == (0.0, 0.0) and held.acceleration == (0.0, 0.0)
        assert held.position == pytest.approx(stop.sample(stop.duration - 1e-9).position)
    # A lower limit takes longer: v / a at least.
    assert stop.duration - 2.0 >= _norm(start.velocity) / 0.25
    # Accelerating harder than the limit already: the limit rises to that, no jump.
    hard = stop_trajectory(start, 0.05)
    peak = max(_norm(s.acceleration) for s in _dense(hard, 2.0, hard.duration))
    assert peak <= 1.02 * _norm(start.acceleration)
    rest = TrajectorySample(5.0, (1.0, 2.0), (0.0, 0.0), (0.0, 0.0))
    assert stop_trajectory(rest, 0.5).sample(7.0).position == (1.0, 2.0)


def test_a_start_faster_than_the_limit_is_still_continued():
    # The running reference may already exceed the plan limits: they rise to its motion.
    fast = Circle(period=5.0)  # 2.5 m/s, 3.2 m/s^2
    start = fast.sample(1.0)
    plan = plan_trajectory(start, [(3.0, 3.0), (4.0, 0.0)], LIMITS)
    _assert_continuous_at(Switched(fast, plan, 1.0), fast, 1.0)
    speed, acceleration = plan.peaks(400)
    assert speed <= 1.02 * _norm(start.velocity) + 1e-9
    assert acceleration <= 1.02 * _norm(start.acceleration) + 1e-9
    # It brakes to rest first, then runs the plan within the limits.
    braked = plan.knot_times[1]
    assert plan.sample(braked).velocity == (0.0, 0.0)
    _assert_within(plan, braked, plan.duration)
    for point in ((3.0, 3.0), (4.0, 0.0)):
        assert point in plan.points


def test_limits_from_parameters():
    limits = limits_from({'plan_max_speed': 0.4, 'plan_max_acceleration': 0.3,
                          'plan_speed': 0.1, 'plan_max_points': 7,
                          'workspace': [-1.0, -2.0, 3.0, 4.0]})
    assert limits == PlanLimits(0.4, 0.3, 0.1, 7, (-1.0, -2.0, 3.0, 4.0))
    with pytest.raises(ValueError, match='plan_speed'):
        PlanLimits(max_speed=0.2, speed=0.3)
    with pytest.raises(ValueError, match='workspace'):
        PlanLimits(workspace=(1.0, 0.0, 0.0, 1.0))


def test_a_held_reference_stops_on_its_path_and_resumes_from_there_later():
    circle = Circle(center=(0.0, 0.0), radius=2.0, period=40.0)
    hold = ReferenceHold()
    assert hold.resume(circle, 3.0) == (circle, 0.0)  # nothing held: unchanged
    held = hold.hold(circle, 5.0)
    assert hold.holding and hold.hold(held, 6.0) is held  # held once
    assert held.sample(4.0) == circle.sample(4.0)  # before the switch: as it was
    for t in (5.0, 7.5, 11.0):
        sample = held.sample(t)
        assert sample.position == circle.sample(5.0).position
        assert sample.velocity == (0.0, 0.0) and sample.acceleration == (0.0, 0.0)
    resumed, shift = hold.resume(held, 11.0)
    assert shift == pytest.approx(6.0) and not hold.holding
    assert resumed.sample(10.0).position == circle.sample(5.0).position  # still held
    for t in (11.0, 13.0, 40.0):  # on from where it stood: the same path, 6 s later
        got, want = resumed.sample(t), circle.sample(t - 6.0)
        assert got.t == t and got.position == pytest.approx(want.position)
        assert got.velocity == pytest.approx(want.velocity)
    assert resumed.duration == math.inf

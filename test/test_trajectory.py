"""Tests for the reference trajectories in wmr_backstepping.core.trajectory."""

import math

import pytest

from wmr_backstepping.core.trajectory import (
    Circle, Figure8, make_trajectory, StraightLine, Trajectory, TrajectorySample, Waypoints)

# Central differences with step H have error ~H^2 f'''/6: 1e-4 s keeps that far
# below 1e-6 for these slow references while rounding stays ~1e-12 / H.
H = 1e-4
TOLERANCE = 1e-6

SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)]
UNEVEN = [(0.0, 0.0), (2.0, 0.0), (2.1, 0.05), (4.0, 1.0), (3.0, 3.0)]


def _all_kinds():
    """Return one instance of every kind, with non-default parameters."""
    return {
        'circle': Circle(center=(1.0, -0.5), radius=1.5, period=12.0, start_angle=0.3),
        'circle_cw': Circle(counter_clockwise=False),
        'figure8': Figure8(radius=1.2, omega=0.4, center=(0.5, 0.5)),
        'line': StraightLine(start=(1.0, 2.0), heading=0.7, speed=0.3),
        'line_ramp': StraightLine(heading=-2.0, speed=0.5, acceleration_time=3.0),
        'waypoints_two': Waypoints([(0.0, 0.0), (1.0, 0.5)], speed=0.25),
        'waypoints_square': Waypoints(SQUARE, speed=0.2),
        'waypoints_uneven': Waypoints(UNEVEN, speed=0.3),
    }


def _times(trajectory: Trajectory, count: int = 200):
    """Spread sample times over the interesting range, off the knots."""
    horizon = trajectory.duration if math.isfinite(trajectory.duration) else 40.0
    # Irrational-ish offsets keep samples away from knots, where a one-sided
    # difference would straddle two pieces.
    return [-2.0 + (horizon + 4.0) * (i + 0.5 * math.sqrt(2.0) - 0.5) / count
            for i in range(count)]


def _near_breakpoint(trajectory: Trajectory, t: float) -> bool:
    """Tell whether t is within one difference step of a piece boundary."""
    breaks = [0.0]
    if isinstance(trajectory, Waypoints):
        breaks += list(trajectory.knot_times)
    return any(abs(t - b) < 2.0 * H for b in breaks)


@pytest.mark.parametrize('name', sorted(_all_kinds()))
def test_derivatives_match_finite_differences(name):
    trajectory = _all_kinds()[name]
    checked = 0
    for t in _times(trajectory):
        if _near_breakpoint(trajectory, t):
            continue
        ahead = trajectory.sample(t + H)
        behind = trajectory.sample(t - H)
        here = trajectory.sample(t)
        for axis in (0, 1):
            velocity = (ahead.position[axis] - behind.position[axis]) / (2.0 * H)
            acceleration = (ahead.velocity[axis] - behind.velocity[axis]) / (2.0 * H)
            assert here.velocity[axis] == pytest.approx(velocity, abs=TOLERANCE), (name, t)
            assert here.acceleration[axis] == pytest.approx(acceleration, abs=TOLERANCE), (
                name, t)
        checked += 1
    assert checked > 150


@pytest.mark.parametrize('name', sorted(_all_kinds()))
def test_sample_fields_are_plain_floats(name):
    sample = _all_kinds()[name].sample(1.234)
    assert isinstance(sample, TrajectorySample)
    assert sample.t == 1.234
    for pair in (sample.position, sample.velocity, sample.acceleration):
        assert isinstance(pair, tuple) and len(pair) == 2
        assert all(type(value) is float for value in pair)
    with pytest.raises(AttributeError):
        sample.t = 0.0


def test_circle_defaults_are_the_paper_scenario():
    circle = Circle()
    start = circle.sample(0.0)
    assert start.position == pytest.approx((2.0, 0.0), abs=1e-12)
    assert circle.sample(10.0).position == pytest.approx((0.0, 2.0), abs=1e-12)
    assert circle.sample(40.0).position == pytest.approx((2.0, 0.0), abs=1e-12)
    expected_speed = 2.0 * math.pi * 2.0 / 40.0
    assert circle.speed == pytest.approx(expected_speed)
    assert circle.duration == math.inf
    for t in (0.0, 3.0, 17.5, 33.0, -5.0):
        sample = circle.sample(t)
        assert math.hypot(*sample.velocity) == pytest.approx(expected_speed, rel=1e-12)
        assert math.hypot(*sample.position) == pytest.approx(2.0, rel=1e-12)
        # Centripetal acceleration points to the centre with magnitude v^2 / R.
        assert sample.acceleration[0] == pytest.approx(
            -expected_speed ** 2 / 2.0 * sample.position[0] / 2.0, abs=1e-12)
        x, y = sample.position
        vx, vy = sample.velocity
        assert x * vy - y * vx > 0.0  # counter-clockwise


def test_circle_clockwise_reverses_direction():
    ccw = Circle(counter_clockwise=True)
    cw = Circle(counter_clockwise=False)
    assert cw.sample(10.0).position == pytest.approx((0.0, -2.0), abs=1e-12)
    for t in (0.0, 4.0, 25.0):
        x, y = cw.sample(t).position
        vx, vy = cw.sample(t).velocity
        assert x * vy - y * vx < 0.0
        assert cw.sample(t).position[1] == pytest.approx(-ccw.sample(t).position[1])


def test_circle_center_and_start_angle():
    circle = Circle(center=(1.0, -1.0), radius=0.5, period=8.0, start_angle=math.pi / 2)
    assert circle.sample(0.0).position == pytest.approx((1.0, -0.5), abs=1e-12)
    assert circle.sample(2.0).position == pytest.approx((0.5, -1.0), abs=1e-12)


def test_figure8_matches_closed_form():
    radius, omega, cx, cy = 1.3, 0.35, -0.4, 0.8
    figure = Figure8(radius=radius, omega=omega, center=(cx, cy))
    assert figure.duration == math.inf
    assert figure.period == pytest.approx(2.0 * math.pi / omega)
    assert figure.sample(0.0).position == pytest.approx((cx, cy), abs=1e-12)
    for t in (-3.0, 0.0, 1.0, 7.7, 20.0, 55.5):
        sample = figure.sample(t)
        assert sample.position == pytest.approx(
            (cx + radius * math.sin(2 * omega * t),
             cy + radius * math.cos(omega * t) - radius), abs=1e-12)
        assert sample.velocity == pytest.approx(
            (2 * omega * radius * math.cos(2 * omega * t),
             -omega * radius * math.sin(omega * t)), abs=1e-12)


def test_figure8_defaults():
    sample = Figure8().sample(math.pi / 0.25)  # half a period: the far end of the figure
    assert sample.position == pytest.approx((0.0, -2.0), abs=1e-12)


def test_line_moves_at_speed_along_heading():
    heading = math.radians(30.0)
    line = StraightLine(start=(1.0, -1.0), heading=heading, speed=0.4)
    assert line.duration == math.inf
    for t in (0.0, 2.5, 10.0):
        sample = line.sample(t)
        assert sample.position == pytest.approx(
            (1.0 + 0.4 * t * math.cos(heading), -1.0 + 0.4 * t * math.sin(heading)), abs=1e-12)
        assert sample.velocity == pytest.approx(
            (0.4 * math.cos(heading), 0.4 * math.sin(heading)), abs=1e-12)
        assert sample.acceleration == (0.0, 0.0)
    before = line.sample(-1.0)
    assert before.position == (1.0, -1.0)
    assert before.velocity == (0.0, 0.0)


def test_line_ramp_is_smooth_and_reaches_speed():
    line = StraightLine(heading=math.pi / 2, speed=0.5, acceleration_time=4.0)
    start = line.sample(0.0)
    assert start.velocity == pytest.approx((0.0, 0.0), abs=1e-15)
    assert start.acceleration == pytest.approx((0.0, 0.0), abs=1e-15)
    assert line.sample(2.0).velocity[1] == pytest.approx(0.25)  # smoothstep midpoint
    # Acceleration is continuous at the end of the ramp, where it returns to zero.
    assert line.sample(4.0 - 1e-9).acceleration[1] == pytest.approx(0.0, abs=1e-8)
    speeds = [line.sample(0.05 * i).velocity[1] for i in range(81)]
    assert all(b >= a for a, b in zip(speeds, speeds[1:]))
    assert line.sample(10.0).velocity == pytest.approx((0.0, 0.5), abs=1e-15)
    # The ramp covers half the cruise distance: y = 0.5 * (t - 2) afterwards.
    assert line.sample(10.0).position == pytest.approx((0.0, 4.0), abs=1e-12)


def test_waypoints_pass_through_each_point_at_its_knot_time():
    for points in (SQUARE, UNEVEN, [(0.0, 0.0), (3.0, 4.0)]):
        route = Waypoints(points, speed=0.3)
        assert len(route.knot_times) == len(points)
        assert route.knot_times[0] == 0.0
        assert route.duration == route.knot_times[-1]
        for knot, point in zip(route.knot_times, points):
            assert route.sample(knot).position == pytest.approx(point, abs=1e-9)


def test_waypoints_knot_times_follow_chord_length():
    route = Waypoints([(0.0, 0.0), (1.0, 0.0), (3.0, 0.0), (4.0, 0.0)], speed=0.5)
    steps = [b - a for a, b in zip(route.knot_times, route.knot_times[1:])]
    assert steps[1] == pytest.approx(2.0 / 0.5)  # inner segment: length / speed
    assert steps[0] == pytest.approx(steps[2])  # symmetric stretched end segments
    assert steps[0] > 1.0 / 0.5


def test_waypoints_start_and_end_at_rest_and_hold():
    route = Waypoints(UNEVEN, speed=0.3)
    for t in (-5.0, 0.0, 1e-9):
        sample = route.sample(t)
        assert sample.position == pytest.approx(UNEVEN[0], abs=1e-9)
        assert sample.velocity == pytest.approx((0.0, 0.0), abs=1e-9)
        assert sample.acceleration == pytest.approx((0.0, 0.0), abs=1e-9)
    end = route.duration
    for t in (end - 1e-9, end, end + 0.1, end + 1000.0):
        sample = route.sample(t)
        assert sample.position == pytest.approx(UNEVEN[-1], abs=1e-9)
        assert sample.velocity == pytest.approx((0.0, 0.0), abs=1e-9)
        assert sample.acceleration == pytest.approx((0.0, 0.0), abs=1e-9)
    assert route.sample(end + 1.0).position == UNEVEN[-1]


def test_waypoints_derivatives_continuous_across_knots():
    route = Waypoints(UNEVEN, speed=0.3)
    eps = 1e-9
    for knot in route.knot_times[1:-1]:
        left = route.sample(knot - eps)
        right = route.sample(knot + eps)
        assert left.position == pytest.approx(right.position, abs=1e-8)
        assert left.velocity == pytest.approx(right.velocity, abs=1e-8)
        assert left.acceleration == pytest.approx(right.acceleration, abs=1e-7)
        # The robot passes inner waypoints without stopping.
        assert math.hypot(*left.velocity) > 0.05


def test_waypoints_speed_is_near_nominal():
    route = Waypoints(SQUARE, speed=0.2)
    speeds = [math.hypot(*s.velocity) for s in route.path(0.0, route.duration, 2001)]
    assert max(speeds) < 1.3 * 0.2
    two = Waypoints([(0.0, 0.0), (2.0, 0.0)], speed=0.2)
    speeds = [s.velocity[0] for s in two.path(0.0, two.duration, 2001)]
    assert max(speeds) == pytest.approx(0.2, rel=1e-3)
    assert min(speeds) >= 0.0


def test_waypoints_flat_list_form():
    flat = Waypoints([0.0, 0.0, 1.0, 0.0, 1.0, 1.0], speed=0.2)
    pairs = Waypoints([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], speed=0.2)
    assert flat.points == pairs.points
    assert flat.sample(3.3) == pairs.sample(3.3)


def test_path_is_evenly_spaced_and_inclusive():
    samples = Circle().path(0.0, 10.0, 5)
    assert [s.t for s in samples] == [0.0, 2.5, 5.0, 7.5, 10.0]
    assert samples[-1].position == pytest.approx((0.0, 2.0), abs=1e-12)
    assert [s.t for s in Circle().path(3.0, 3.0, 1)] == [3.0]
    with pytest.raises(ValueError, match=r'count must be an integer >= 1 \(got 0\)'):
        Circle().path(0.0, 1.0, 0)
    with pytest.raises(ValueError, match=r't_end must be >= t_start'):
        Circle().path(2.0, 1.0, 3)


def test_factory_builds_each_kind():
    assert isinstance(make_trajectory('circle'), Circle)
    assert isinstance(make_trajectory('figure8', omega=0.5), Figure8)
    assert isinstance(make_trajectory('line', speed=0.1), StraightLine)
    route = make_trajectory('waypoints', points=SQUARE, speed=0.4)
    assert isinstance(route, Waypoints)
    assert route.sample(route.duration).position == pytest.approx(SQUARE[-1])
    circle = make_trajectory('circle', radius=1.0, period=10.0, counter_clockwise=False)
    assert circle.sample(2.5).position == pytest.approx((0.0, -1.0), abs=1e-12)


@pytest.mark.parametrize('build, message', [
    (lambda: Circle(radius=-1.0), r'radius must be > 0 m and finite \(got -1\.0\)'),
    (lambda: Circle(radius=0), r'radius must be > 0 m'),
    (lambda: Circle(period=0.0), r'period must be > 0 s'),
    (lambda: Circle(period=math.inf), r'period must be > 0 s and finite \(got inf\)'),
    (lambda: Circle(radius=math.nan), r'radius must be > 0 m and finite \(got nan\)'),
    (lambda: Circle(radius='2'), r"radius must be a finite number > 0 m \(got '2'\)"),
    (lambda: Circle(center=(0.0, math.nan)), r'center must be a pair \(x, y\) of finite'),
    (lambda: Circle(center=(1.0, 2.0, 3.0)), r'center must be a pair'),
    (lambda: Circle(start_angle=math.inf), r'start_angle must be a finite number \[rad\]'),
    (lambda: Circle(counter_clockwise='yes'), r'counter_clockwise must be a bool'),
    (lambda: Figure8(radius=-0.5), r'radius must be > 0 m'),
    (lambda: Figure8(omega=0.0), r'omega must be > 0 rad/s'),
    (lambda: StraightLine(speed=0.0), r'speed must be > 0 m/s and finite \(got 0\.0\)'),
    (lambda: StraightLine(speed=-0.2), r'speed must be > 0 m/s'),
    (lambda: StraightLine(heading=math.nan), r'heading must be a finite number \[rad\]'),
    (lambda: StraightLine(acceleration_time=-1.0),
     r'acceleration_time must be >= 0 s \(got -1\.0\)'),
    (lambda: StraightLine(start=None), r'start must be a pair'),
    (lambda: Waypoints([(0.0, 0.0)]), r'points must hold at least 2 waypoints \(got 1\)'),
    (lambda: Waypoints([]), r'points must hold at least 2 waypoints \(got 0\)'),
    (lambda: Waypoints(5.0), r'points must be a sequence of \(x, y\) pairs'),
    (lambda: Waypoints([(0.0, 0.0), (1.0, 0.0), (1.0, 0.0)]),
     r'points\[2\] must differ from points\[1\]'),
    (lambda: Waypoints([(0.0, 0.0), (1.0, math.inf)]), r'points\[1\] must be a pair'),
    (lambda: Waypoints([0.0, 0.0, 1.0]), r'flat list must have an even length \(got 3\)'),
    (lambda: Waypoints(SQUARE, speed=0.0), r'speed must be > 0 m/s'),
    (lambda: Circle().sample(math.nan), r't must be a finite time \[s\] \(got nan\)'),
    (lambda: Waypoints(SQUARE).sample(math.inf), r't must be a finite time'),
    (lambda: make_trajectory('spiral'),
     r"kind must be one of circle, figure8, line, waypoints \(got 'spiral'\)"),
    (lambda: make_trajectory('circle', radiu=1.0, speed=2.0),
     r"unknown parameter\(s\) for 'circle': radiu, speed; allowed: center, radius"),
    (lambda: make_trajectory('line', points=SQUARE), r"unknown parameter\(s\) for 'line': points"),
    (lambda: make_trajectory('figure8', radius=-1.0), r'radius must be > 0 m'),
])
def test_invalid_inputs_are_refused(build, message):
    with pytest.raises(ValueError, match=message):
        build()

"""The plans at run time (runtime/schedule.py), on given reference times."""

import math

import pytest

from wmr_backstepping.core.plan import PlanLimits, PlanRefused
from wmr_backstepping.core.trajectory import Circle
from wmr_backstepping.runtime.schedule import DONE, EXECUTING, IDLE, PlanSchedule, STOPPED


def schedule() -> PlanSchedule:
    """Return a schedule of the paper's circle (2 m, 40 s a lap), the default limits."""
    return PlanSchedule(Circle(), PlanLimits(), path_samples=50)


def close(a, b) -> bool:
    return all(math.isclose(x, y, abs_tol=1e-9) for x, y in zip(a, b))


def test_a_plan_starts_from_the_running_reference_and_ends_done():
    plans = schedule()
    assert plans.state == IDLE and len(plans.first_path()) == 50
    before = plans.trajectory.sample(9.0)
    samples = plans.plan([(1.0, 1.0), (0.0, 1.5)], at=10.0)
    assert plans.state == EXECUTING and len(samples) == 50
    # No instant before the switch changes; from it on the plan, continuous in h_d, h_d'.
    assert close(plans.trajectory.sample(9.0).position, before.position)
    circle = Circle().sample(10.0)
    assert close(plans.trajectory.sample(10.0).position, circle.position)
    assert close(plans.trajectory.sample(10.0).velocity, circle.velocity)
    end = plans.trajectory.duration
    assert plans.advance(10.5) is None and plans.state == EXECUTING
    assert plans.advance(end) == DONE and plans.state == DONE
    assert plans.advance(end + 1.0) is None  # said once
    assert close(plans.trajectory.sample(end + 1.0).position, (0.0, 1.5))


def test_a_refused_plan_changes_nothing():
    plans = schedule()
    running = plans.trajectory
    with pytest.raises(PlanRefused):
        plans.plan([(1.0e3, 0.0), (0.0, 1.0)], at=5.0)  # outside the workspace
    assert plans.trajectory is running and plans.state == IDLE


def test_pending_waypoints_are_executed_once_and_cleared():
    plans = schedule()
    with pytest.raises(PlanRefused, match='no pending waypoints'):
        plans.execute(at=1.0)
    assert plans.add_point((1.0, 1.0)) is None
    assert plans.add_point((500.0, 0.0)) is not None  # refused: not added
    assert plans.add_point((0.0, 1.5)) is None
    assert plans.pending == [(1.0, 1.0), (0.0, 1.5)]
    plans.execute(at=2.0)
    assert plans.pending == [] and plans.state == EXECUTING
    assert plans.add_point((1.0, 0.0)) is None and plans.clear() == 1 and plans.pending == []


def test_a_stop_brings_the_reference_to_rest_within_the_acceleration_limit():
    plans = schedule()
    _, rest = plans.stop(at=4.0)
    assert plans.state == STOPPED
    speed = math.hypot(*Circle().sample(4.0).velocity)
    limit = PlanLimits().max_acceleration
    assert rest - 4.0 >= speed / limit  # no faster than the limit allows
    steps = [4.0 + (rest - 4.0) * k / 200 for k in range(201)]
    assert max(math.hypot(*plans.trajectory.sample(t).acceleration) for t in steps) \
        <= limit + 1e-9
    assert close(plans.trajectory.sample(rest).velocity, (0.0, 0.0))
    assert close(plans.trajectory.sample(rest + 5.0).position,
                 plans.trajectory.sample(rest).position)  # at rest, held
    assert plans.advance(rest + 1.0) is None and plans.state == STOPPED  # no plan to finish


def test_a_supervision_stop_holds_the_reference_and_the_plan_ends_later_by_the_hold():
    plans = schedule()
    plans.plan([(1.0, 1.0), (0.0, 1.5)], at=1.0)
    end = plans.trajectory.duration
    said = plans.supervised(True, at=2.0)
    assert 'held at t = 2.00 s' in said
    assert plans.supervised(True, at=2.5) is None  # held already
    held = plans.trajectory.sample(2.0).position
    assert close(plans.trajectory.sample(4.0).position, held)
    assert plans.advance(end) is None  # held: the plan is not over
    assert 'resumed, 3.00 s later' in plans.supervised(False, at=5.0)
    assert plans.supervised(False, at=5.5) is None
    assert close(plans.trajectory.sample(5.0).position, held)
    assert plans.advance(end + 3.0 - 0.01) is None
    assert plans.advance(end + 3.0) == DONE

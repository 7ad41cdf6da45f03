"""The runtime's pairing, reference buffer, control stages and lock-step handshake, no ROS."""

import random

import pytest

from wmr_backstepping.config import scenario
from wmr_backstepping.core.cache import RecentCache
from wmr_backstepping.core.dynamic import DynamicGains, make_controller
from wmr_backstepping.core.kinematic import KinematicGains
from wmr_backstepping.core.model import preset, RobotParameters, RobotState
from wmr_backstepping.core.trajectory import make_trajectory
from wmr_backstepping.runtime.lockstep import crossed, LockStep
from wmr_backstepping.runtime.pairing import Held, StampedSeries
from wmr_backstepping.runtime.reference import reference_points, ReferenceBuffer
from wmr_backstepping.runtime.stages import (
    NOT_APPLIED, NOT_YET_APPLIED, PositionStage, VelocityStage)

CIRCLE = make_trajectory('circle', center=(0.0, 0.0), radius=2.0, period=40.0)
ROBOT = RobotParameters(preset('pioneer3dx_laser'), 1.5, 0.03)


def test_stamped_series_keeps_instants_in_order_and_replaces_equal_ones():
    series = StampedSeries(keep=3)
    for time, value in ((0.02, 'b'), (0.01, 'a'), (0.03, 'c'), (0.02 + 1e-12, 'B')):
        series.add(time, value)
    assert len(series) == 3
    assert series.at(0.025) == (0.02, 'B')
    assert series.at(0.005) is None
    assert series.reaches(0.03) and not series.reaches(0.031)
    series.add(0.04, 'd')  # keeps the newest three
    assert series.at(0.015) is None and series.latest() == 0.04


def test_held_inputs_are_released_when_the_partner_reaches_them_or_expire():
    held = Held()
    held.hold(0.01, 'a')
    held.hold(0.02, 'b')
    assert held.release(lambda time: False) == []
    assert held.release(lambda time: time <= 0.015) == [(0.01, 'a')]
    assert held.expire(now=0.05, timeout=0.1) == []
    assert held.expire(now=0.2, timeout=0.1) == [(0.02, 'b')]
    assert len(held) == 0


def test_reference_points_preview_the_next_instants_and_the_buffer_answers_each():
    points = reference_points(CIRCLE, 10 ** 9, 0.5, 0.005, 4)
    assert [t for t, _ in points] == pytest.approx([1.0, 1.005, 1.01, 1.015, 1.02])
    assert points[2][1] == CIRCLE.sample(0.51)
    buffer = ReferenceBuffer()
    buffer.add(points)
    assert buffer.has(1.0) and buffer.has(1.02)
    assert not buffer.has(1.0125) and not buffer.has(1.025) and not buffer.has(0.99)
    instant, desired = buffer.desired(1.01)
    assert instant == pytest.approx(1.01)
    assert desired.position == pytest.approx(CIRCLE.sample(0.51).position, abs=1e-15)
    # Between points: the newest one carried forward with its derivatives.
    _, between = buffer.desired(1.0125)
    assert between.position == pytest.approx(CIRCLE.sample(0.5125).position, abs=1e-9)
    assert buffer.desired(0.99) is None


def _stage_inputs(steps=200, period=0.005):
    """Return the inputs one lock-step run gives the stages: (kind, time, value)."""
    events = []
    for k in range(steps):
        t = k * period
        if k % 4 == 0:  # a 20 ms clock: one reference message every 4 instants
            points = reference_points(CIRCLE, round(t * 1e9), 0.0, period, 4)
            events.append(('reference', t, points))
        events.append(('odom', t, RobotState(2.0 + 0.001 * k, 3.0, 0.01 * k, 0.1, 0.05)))
    return events


def _run_position(events):
    stage = PositionStage(KinematicGains(), input_timeout=0.5, lock_step=True)
    answers = {}
    for kind, time, value in events:
        out = stage.add_reference(value) if kind == 'reference' else stage.add_odom(time, value)
        for answer in out:
            assert not answer.stopped, answer.reason
            answers[round(answer.time * 1e9)] = answer.command
    return answers


def test_position_stage_answers_each_odom_with_its_own_reference_in_any_arrival_order():
    events = _stage_inputs()
    expected = _run_position(events)
    assert len(expected) == 200
    rng = random.Random(1)
    for _ in range(5):
        # Callbacks do not run in arrival order: shuffle within windows of a few messages.
        shuffled = list(events)
        for start in range(0, len(shuffled), 6):
            window = shuffled[start:start + 6]
            rng.shuffle(window)
            shuffled[start:start + 6] = window
        assert _run_position(shuffled) == expected


def test_position_stage_in_real_time_answers_at_once_with_the_reference_carried_forward():
    stage = PositionStage(KinematicGains(), input_timeout=0.5, lock_step=False)
    assert stage.add_odom(0.0, RobotState())[0].reason == 'no reference yet'
    stage.add_reference(reference_points(CIRCLE, 0, 0.0, 0.02, 0))
    (answer,) = stage.add_odom(0.03, RobotState(2.0, 3.0))
    assert not answer.stopped
    (stale,) = stage.add_odom(0.6, RobotState(2.0, 3.0))
    assert stale.reason == 'no reference for 0.50 s'


def test_position_stage_in_lock_step_holds_until_the_reference_and_expires_on_the_node_clock():
    stage = PositionStage(KinematicGains(), input_timeout=0.5, lock_step=True)
    assert stage.add_odom(0.0, RobotState(2.0, 3.0)) == []  # before the first reference
    assert stage.expire(now=0.0) == []  # the sim clock stands still: nothing expires
    (answer,) = stage.add_reference(reference_points(CIRCLE, 0, 0.0, 0.005, 1))
    assert answer.time == 0.0 and not answer.stopped
    assert stage.add_odom(0.01, RobotState(2.0, 3.0)) == []
    (late,) = stage.expire(now=0.52)
    assert late.time == 0.01 and not late.stopped  # carried forward 5 ms: within the timeout


def _velocity_stage(veto=lambda: None):
    controller = make_controller('backstepping', ROBOT.dynamics, DynamicGains())
    return VelocityStage(controller, ROBOT, 0.005, 0.1, veto)


def test_velocity_stage_pairs_each_reference_with_the_odom_of_its_stamp():
    ordered, swapped = _velocity_stage(), _velocity_stage()
    out_ordered, out_swapped = [], []
    for k in range(50):
        t = k * 0.005
        odom, v_c = (0.01 * k, 0.002 * k), (0.3, 0.1)
        out_ordered += ordered.add_odom(t, odom) + ordered.add_velocity_reference(t, v_c)
        # The reference first: held until its odom arrives, never paired with the last one.
        out_swapped += swapped.add_velocity_reference(t, v_c) + swapped.add_odom(t, odom)
    assert [a.command for a in out_ordered] == [a.command for a in out_swapped]
    assert len(out_ordered) == 50 and not any(a.stopped for a in out_ordered)


def test_velocity_stage_stops_without_odom_and_on_the_watchdog_veto():
    stage = _velocity_stage()
    assert stage.add_velocity_reference(0.0, (0.3, 0.1)) == []  # waits for its odom
    (stop,) = stage.expire(now=0.2)
    assert stop.reason == 'no odom matching velocity_reference' and stop.command == (0.0, 0.0)
    vetoed = _velocity_stage(veto=lambda: 'odom stale for more than 0.10 s')
    vetoed.add_odom(0.0, (0.0, 0.0))
    (answer,) = vetoed.add_velocity_reference(0.0, (0.3, 0.1))
    assert answer.reason.startswith('odom stale') and answer.command == (0.0, 0.0)


def _hardware_stage(feedback: bool) -> VelocityStage:
    """Return config/hardware.yaml's velocity stage (model, gains, period, timeout)."""
    robot = scenario.robot_parameters({'robot': 'custom', 'mass': 1.5, 'inertia': 0.03,
                                       'theta': [0.1, 0.1, 0.0, 1.0, 0.0, 1.0]})
    gains = DynamicGains(k1=(20.0, 10.0), k2=(10.0, 5.0), gamma=(1.0, 1.0))
    return VelocityStage(make_controller('backstepping', robot.dynamics, gains), robot,
                         0.02, 0.2, command_feedback=feedback)


def _robot_deaf_at_first(stage: VelocityStage, deaf_until: float, steps: int = 100) -> list:
    """
    Run a stage on a robot that gets no command before ``deaf_until`` [s].

    The robot is the model the stage believes (0.1 s lags); once it gets the commands, it
    says so (``applied``) before its next odometry, as the bridge's cmd_vel_applied does.
    """
    velocity, answers = (0.0, 0.0), []
    for k in range(steps):
        time = 0.02 * k
        stage.add_odom(time, velocity)
        (answer,) = stage.add_velocity_reference(time, (0.5, 0.3))
        answers.append(answer)
        if time >= deaf_until:
            stage.applied(time)
            velocity = tuple(v + 0.02 * (c - v) / 0.1 for v, c in zip(velocity, answer.command))
    return answers


def test_with_command_feedback_nothing_winds_up_while_the_commands_go_nowhere():
    # Across two hosts the PC's odometry can come 0.6-0.8 s before its commands reach the
    # robot (the two directions are discovered apart): the force estimate wound up to
    # 65-75 N meanwhile, and unwound over tens of seconds (2-25 mm RMS a run later).
    plain = _robot_deaf_at_first(_hardware_stage(False), 0.8)
    fed = _robot_deaf_at_first(_hardware_stage(True), 0.8)
    assert max(abs(a.force[0]) for a in plain) > 20.0  # the wind-up this prevents
    deaf = [a for a in fed if a.time <= 0.8]
    assert all(a.reason == NOT_YET_APPLIED and a.command == (0.0, 0.0) for a in deaf)
    assert all(a.force == (0.0, 0.0) for a in deaf)
    assert not any(a.stopped for a in fed if a.time > 0.8)  # controls from the first echo
    assert max(abs(a.force[0]) for a in fed) < 2.0
    # ... and tracks: the robot reaches the reference as the plain law's robot does.
    assert fed[-1].command == pytest.approx(plain[-1].command, abs=0.05)


def test_with_command_feedback_a_silent_robot_stops_the_loop_until_it_answers_again():
    stage = _hardware_stage(True)
    for k in range(10):
        stage.add_odom(0.02 * k, (0.0, 0.0))
        (answer,) = stage.add_velocity_reference(0.02 * k, (0.5, 0.3))
        stage.applied(0.02 * k)
    assert not answer.stopped
    stage.applied(0.05)  # a late, older word changes nothing
    for k in range(10, 22):  # 0.24 s without a word from the robot
        stage.add_odom(0.02 * k, (0.0, 0.0))
        (answer,) = stage.add_velocity_reference(0.02 * k, (0.5, 0.3))
    assert answer.reason == NOT_APPLIED and answer.command == (0.0, 0.0)
    stage.applied(0.02 * 21)
    stage.add_odom(0.02 * 22, (0.0, 0.0))
    (answer,) = stage.add_velocity_reference(0.02 * 22, (0.5, 0.3))
    assert not answer.stopped


def test_lock_step_advances_only_on_the_answer_of_the_awaited_instant():
    handshake = LockStep(timeout=2.0, first_timeout=0.1)
    handshake.sent(0.0, wall=9.0)
    assert handshake.expired(wall=9.2) == 0.0  # before a first answer: retried soon
    assert handshake.answers(0.0, wall=9.25)
    handshake.sent(0.005, wall=10.0)
    assert handshake.waiting
    assert not handshake.answers(0.0, wall=10.001)  # a late answer to the previous odom
    assert handshake.answers(0.005, wall=10.002)
    assert not handshake.waiting and handshake.stale == 1
    assert handshake.latencies[-1] == pytest.approx(0.002)
    handshake.sent(0.01, wall=11.0)
    assert handshake.expired(wall=12.5) is None
    assert handshake.expired(wall=13.5) == pytest.approx(0.01)
    assert handshake.expiries[-1] == pytest.approx(0.01) and handshake.waiting  # sent again
    assert handshake.expired(wall=14.0) is None  # the wait starts anew
    assert handshake.answers(0.01, wall=14.1)
    assert handshake.latencies[-1] == pytest.approx(0.6)  # from the repeated odom


@pytest.mark.parametrize('every,expected', [
    (0.0, [0, 1, 2, 3, 4, 5, 6, 7, 8]),
    (0.02, [0, 4, 8]),
    (0.013, [0, 3, 6, 8]),
])
def test_crossed_marks_the_first_instant_past_each_multiple(every, expected):
    assert [k for k in range(9) if crossed(k, 0.005, every)] == expected


def test_velocity_stage_answers_an_instant_sent_again_with_the_same_answer():
    stage = _velocity_stage()
    stage.add_odom(0.0, (0.0, 0.0))
    (first,) = stage.add_velocity_reference(0.0, (0.3, 0.1))
    stage.add_odom(0.005, (0.01, 0.0))
    (second,) = stage.add_velocity_reference(0.005, (0.3, 0.1))
    tau = stage.controller.tau
    # The plant sent odom 0.005 again (its cmd_vel was lost): the same answer, no new step.
    stage.add_odom(0.005, (0.01, 0.0))
    (again,) = stage.add_velocity_reference(0.005, (0.3, 0.1))
    assert again == second and stage.controller.tau == tau
    assert stage.add_velocity_reference(0.0, (0.3, 0.1)) == []  # an older instant: dropped


def test_velocity_stage_integrates_a_late_instant_in_steps_no_longer_than_the_period():
    # config/hardware.yaml's gains: tau' has a -(k1 + k2) tau = -30 tau term, so one
    # forward-Euler step longer than 2 / 30 s overshoots. Taken in one step each, instants
    # 0.15 s apart (under the 0.2 s input_timeout) drove cmd_vel to 1e29 within 100, and the
    # graph on the simulated Uno once asked the bridge for 2e9 counts/s.
    def run(gap: float, steps: int) -> list:
        stage = _hardware_stage(False)
        answers = []
        for k in range(1, steps + 1):
            stage.add_odom(k * gap, (0.3, 0.0))
            answers += stage.add_velocity_reference(k * gap, (0.35, 0.1))
        return answers

    def peak(answers: list) -> float:
        return max(max(abs(c) for c in answer.command) for answer in answers)

    # Instants 0.16 s apart land where eight 0.02 s instants with the same inputs land
    # (both runs start with one control_period step), and never beyond them.
    late, regular = run(0.16, 100), run(0.02, 1 + 99 * 8)
    assert len(late) == 100 and not any(answer.stopped for answer in late)
    assert late[-1].command == pytest.approx(regular[-1].command, rel=1e-9)
    assert peak(late) <= peak(regular) + 1e-9


def test_the_cache_drops_the_least_recently_used_and_builds_once():
    cache = RecentCache(2)
    built = []

    def build(value):
        return lambda: built.append(value) or value

    assert cache.get('a', build(1)) == 1 and cache.get('a', build(9)) == 1
    cache.put('b', 2)
    assert cache.get('a') == 1  # a use: b is now the least recent
    cache.put('c', 3)
    assert 'b' not in cache and 'a' in cache and 'c' in cache and len(cache) == 2
    assert built == [1]
    with pytest.raises(KeyError):
        cache.get('b')
    with pytest.raises(ValueError, match='at least 1'):
        RecentCache(0)

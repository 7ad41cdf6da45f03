"""The loop's supervision against its checked latency (runtime/supervision.py), on given times."""

import math

import pytest

from wmr_backstepping.core.latency import AnswerLatency
from wmr_backstepping.runtime.supervision import LoopSupervisor, stop_intervals

L = 0.08   # [s] the checked command latency (config/hardware.yaml)
T = 0.02   # [s] the period


def run(supervisor, delay, until, start=0.0, lost=lambda k: False):
    """
    Stream odometry at k T and the answer of each at k T + delay(k), checking at each event.

    :returns: (applied, transitions): arrival times of the applied commands, and
        (time, Transition) in order
    """
    events = []
    k = int(round(start / T))
    while k * T <= until:
        events.append((k * T, 'odom', k * T))
        if not lost(k):
            events.append((k * T + delay(k), 'cmd', k * T))
        k += 1
    applied, transitions = [], []
    for time, kind, published in sorted(events):
        if kind == 'cmd' and supervisor.answered(published, time):
            applied.append(time)
        change = supervisor.check(time)
        if change is not None:
            transitions.append((time, change))
    return applied, transitions


def test_a_loop_within_its_latency_applies_every_command_and_never_leaves():
    supervisor = LoopSupervisor(L, T, recover_time=1.0)
    applied, transitions = run(supervisor, lambda k: 0.004 + 0.07 * (k % 7 == 0), 20.0)
    assert transitions == [] and supervisor.within and supervisor.stops == 0
    assert len(applied) == int(round(20.0 / T)) + 1


def test_a_late_command_is_not_applied_and_the_stop_names_the_measured_and_checked_figures():
    supervisor = LoopSupervisor(L, T, recover_time=1.0)
    assert supervisor.answered(0.0, 0.005)
    assert not supervisor.answered(0.02, 0.02 + 0.0801)  # late: ignored, not yet a stop
    assert supervisor.check(0.0999) is None and supervisor.within and supervisor.late == 1
    assert supervisor.answered(0.08, 0.085)  # a timely one takes over
    assert supervisor.check(0.18) is None
    change = supervisor.check(0.18 + 2e-6)  # none since: the acting one is older than L + T
    assert not change.within and change.age == pytest.approx(0.1, abs=1e-5)
    line = change.describe()
    assert 'answers an odometry 100 ms old > 100 ms' in line, line
    assert 'newest command came 5 ms after its odometry' in line, line
    assert 'command latency of 80 ms at a 20 ms period' in line and 'controlled stop' in line
    assert supervisor.check(0.2) is None  # said once
    assert supervisor.stops == 1


def test_missing_commands_leave_the_envelope_once_the_acting_one_is_older_than_l_plus_t():
    supervisor = LoopSupervisor(L, T, recover_time=1.0)
    assert supervisor.answered(1.0, 1.01)
    assert supervisor.check(1.0 + L + T) is None  # the check's own loop reaches L + T
    change = supervisor.check(1.0 + L + T + 2e-6)
    assert not change.within and change.age == pytest.approx(L + T, abs=1e-5)


def test_an_added_delay_stops_the_robot_within_l_plus_two_periods_and_it_resumes_after():
    # 300 ms added from t = 5 s to t = 10 s, as the two-host test does.
    def delay(k):
        return 0.304 if 5.0 <= k * T < 10.0 else 0.004
    supervisor = LoopSupervisor(L, T, recover_time=1.0)
    applied, transitions = run(supervisor, delay, 20.0)
    (out_at, out), (back_at, back) = transitions
    assert not out.within and back.within
    # The last answer in time arrives by 5 s; the acting command is then older than L + T
    # by 5 s + L + T at the latest, checked at the next odometry.
    assert 5.0 < out_at <= 5.0 + L + 2 * T
    # No command applied while out; driving again a recovery time after the last late
    # command (the answer of the odometry of 9.98 s, at 10.284 s).
    assert not any(out_at < t < back_at for t in applied)
    assert 9.98 + 0.304 + 1.0 <= back_at <= 9.98 + 0.304 + 1.0 + T
    assert supervisor.within and supervisor.stops == 1


def test_losses_within_the_envelope_pass_and_a_run_of_them_stops_the_robot():
    supervisor = LoopSupervisor(L, T, recover_time=0.5)
    # every fifth command lost: the acting one reaches 2 T + 4 ms, within L + T
    _, transitions = run(supervisor, lambda k: 0.004, 10.0, lost=lambda k: k % 5 == 0)
    assert transitions == []
    # five in a row lost: the acting command ages to 6 T + 4 ms > L + T
    _, transitions = run(supervisor, lambda k: 0.004, 20.0, start=10.0,
                         lost=lambda k: 600 <= k < 605)
    assert [change.within for _, change in transitions] == [False, True]
    assert transitions[0][0] == pytest.approx(599 * T + L + T, abs=T + 1e-9)


def test_recovery_needs_an_unbroken_run_of_timely_commands():
    supervisor = LoopSupervisor(L, T, recover_time=0.2)
    assert supervisor.answered(0.0, 0.004)
    assert supervisor.check(0.5).within is False
    timely = [0.6 + T * i for i in range(10)]  # 0.18 s of them
    assert not any(supervisor.answered(t - 0.004, t) for t in timely)
    assert not supervisor.answered(0.8 - 0.2, 0.8)  # a late one breaks the run
    again = [0.82 + T * i for i in range(11)]
    decisions = [supervisor.answered(t - 0.004, t) for t in again]
    assert decisions == [False] * 10 + [True]  # 0.2 s after the first of the new run
    back = supervisor.check(again[-1])
    assert back.within and 'commands came within 80 ms' in back.describe()
    # a gap longer than L + T breaks a run too
    assert supervisor.check(2.0).within is False
    assert not supervisor.answered(2.0, 2.004)
    assert not supervisor.answered(2.2, 2.204)  # 0.2 s later, but after a break
    assert supervisor.answered(2.38, 2.404 + 1e-3) is False


def test_zero_and_open_loop_commands_are_applied_and_leave_nothing_to_age():
    supervisor = LoopSupervisor(L, T, recover_time=1.0)
    assert supervisor.answered(0.0, 0.004)
    assert supervisor.answered(None, 0.01, zero=True)  # a stopped controller's zero
    assert supervisor.check(10.0) is None and supervisor.within
    assert supervisor.answered(None, 10.0)  # open loop (the excitation): not held to it
    assert supervisor.check(10.01) is None  # nothing acting ages
    assert supervisor.answered(10.0, 10.004)
    change = supervisor.check(10.2)
    assert not change.within and 'newest command came' in change.describe()
    assert supervisor.answered(9.0, 10.21, zero=True)  # out: zeros still reach the wheels
    assert not supervisor.answered(10.2, 10.21)
    assert not supervisor.answered(None, 10.22)  # and open loop waits for the loop's return


@pytest.mark.parametrize('arguments', [(-0.01, T, 1.0), (L, 0.0, 1.0), (L, T, -1.0),
                                       (math.nan, T, 1.0), (L, math.inf, 1.0)])
def test_bad_figures_are_refused(arguments):
    with pytest.raises(ValueError, match='must be a finite number'):
        LoopSupervisor(*arguments)


def test_late_commands_from_rest_stop_and_say_so_at_once():
    # A link too slow from the start (256 kbit/s): no command ever comes in time to act.
    supervisor = LoopSupervisor(L, T, recover_time=1.0)
    assert not supervisor.answered(0.0, 0.6)
    change = supervisor.check(0.6)
    assert not change.within and change.age == pytest.approx(0.6)
    assert 'commands come 600 ms after their odometry > 80 ms' in change.describe()
    assert supervisor.stops == 1 and supervisor.late == 1


def test_the_stops_are_read_back_from_the_lines_the_supervisor_writes():
    def delay(k):
        return 0.304 if 5.0 <= k * T < 10.0 or k * T >= 15.0 else 0.004
    supervisor = LoopSupervisor(L, T, recover_time=1.0)
    _, transitions = run(supervisor, delay, 20.0)
    (out_at, _), (back_at, _), (again_at, _) = transitions
    lines = [(at, '[WARN] [arduino_bridge]: ' + change.describe()) for at, change in transitions]
    # A second reader's echo of the first stop, and other lines, change nothing.
    lines.insert(1, (out_at + 0.01, 'robot: ' + transitions[0][1].describe()))
    lines.insert(0, (1.0, 'driving'))
    assert stop_intervals(lines, 20.0) == [(out_at, back_at), (again_at, 20.0)]
    assert stop_intervals(lines[:1], 20.0) == []


def test_a_command_older_than_every_kept_odometry_is_late_not_open_loop():
    """The bridge's composition: AnswerLatency finds the odometry, the supervisor judges."""
    latency, supervisor = AnswerLatency(warmup=0.0), LoopSupervisor(L, T, recover_time=1.0)
    wall = 1.797e9  # odometry stamps: the robot's wall clock [s]
    for k in range(600):  # 12 s at 50 Hz: the last 500 stamps kept
        latency.published(wall + k * T, k * T)
    now = 600 * T
    latency.answered_at(wall + 599 * T, now)
    assert supervisor.answered(latency.last_published, now)  # timely: acting
    # One answering the odometry of t = 1 s, 11 s old and no longer kept (a reliable
    # writer's last sample delivered after a long cut): late, never applied open loop.
    assert latency.answered_at(wall + 50 * T, now + 0.001) is None
    assert latency.last_published is not None and now - latency.last_published > 9.9
    assert not supervisor.answered(latency.last_published, now + 0.001)
    # A stamp from before every odometry (a hand-published TwistStamped's zero stamp) is
    # nobody's answer: open loop, as a command without a stamp.
    latency.answered_at(0.0, now + 0.002)
    assert latency.last_published is None

"""
The ROS-free pieces of the two-host split.

The loop latency, odometry gaps, hosts, files, the PC's nodes in one process, the bridge's
lower rates of /tf and joint_states, the corridor.

The graph across two network namespaces is in test_two_hosts.py; these check the parts it
relies on against what they must give by construction.
"""

import math
from pathlib import Path
import random

import numpy as np
import pytest

from wmr_backstepping.analysis.series import RunData
from wmr_backstepping.config.graphs import GRAPHS, host_nodes
from wmr_backstepping.config.parameters import ConfigError, merge_documents, node_parameters
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import node_values, read_parameter_file
from wmr_backstepping.config.specs import NODE_SPECS
from wmr_backstepping.core.latency import AnswerLatency
from wmr_backstepping.core.metrics import corridor_excursion, gaps, path_distance
from wmr_backstepping.core.throttle import StampThrottle
from wmr_backstepping.tools.launcher import (
    group_command, main, node_command)
from wmr_backstepping.tools.split_run import Output, SplitRun

WALL = 1.797e9  # a wall-clock stamp of today [s]: floats keep it to a quarter microsecond


def test_latency_pairs_each_answer_with_its_odometry():
    latency = AnswerLatency(warmup=0.0)
    rng = np.random.default_rng(3)
    expected = []
    for k in range(201):
        stamp = WALL + 0.02 * k
        latency.published(stamp, 10.0 + 0.02 * k)
        if k % 10 == 3:
            continue  # lost: never answered
        delay = float(rng.uniform(0.002, 0.015))  # back before the next odometry
        if k > 0:  # counted from the odometry after the first answer
            expected.append(delay)
        # The answer's stamp went through float seconds and back: off by < 1 us.
        back = stamp + float(rng.uniform(-4e-7, 4e-7))
        assert latency.answered_at(back, 10.0 + 0.02 * k + delay) == pytest.approx(delay)
    summary = latency.summary()
    assert summary['p50'] == pytest.approx(np.percentile(expected, 50))
    assert summary['p99'] == pytest.approx(np.percentile(expected, 99))
    assert summary['max'] == pytest.approx(max(expected))
    assert summary['answered_fraction'] == pytest.approx(180 / 200)
    assert 'p50 {:.1f} ms'.format(1e3 * summary['p50']) in latency.describe()
    assert '180 of 200 odom answered (90.0 %)' in latency.describe()


def test_latency_counts_from_the_first_answer_after_a_warm_up():
    latency = AnswerLatency(warmup=1.0)
    for k in range(300):  # 50 Hz for 6 s; the PC answers from t = 2 s on, 5 ms later
        latency.published(WALL + 0.02 * k, 0.02 * k)
        if k >= 100:
            latency.answered_at(WALL + 0.02 * k, 0.02 * k + (0.3 if k < 110 else 0.005))
    summary = latency.summary()
    # The first second of answers (slow ones: discovery) and everything before is out.
    assert summary['max'] == pytest.approx(0.005)
    # Counted: published from 1 s after the first answer (k = 100 at 2.3 s), k >= 165.
    assert summary['sent'] == 135 and summary['answered_fraction'] == 1.0


def test_latency_counts_a_stamp_once_and_ignores_strangers():
    latency = AnswerLatency(pending=3, warmup=0.0)
    latency.published(WALL - 1, -1.0)
    latency.answered_at(WALL - 1, -0.9)  # the first answer: counting starts
    for k in range(5):
        latency.published(WALL + k, float(k))
    assert latency.answered_at(WALL, 9.0) is None  # fell out of the pending window
    assert latency.last_published is None
    assert latency.answered_at(WALL + 4, 4.5) == pytest.approx(0.5)
    assert latency.last_published == 4.0
    assert latency.answered_at(WALL + 4, 4.6) is None  # answered already
    assert latency.last_published == 4.0  # a repeat still knows its odometry
    assert latency.answered_at(WALL + 4.5, 4.6) is None  # no odometry of that stamp
    assert latency.last_published is None
    assert latency.answered_at(WALL + 3 + 2e-6, 4.6) is None  # beyond the tolerance
    assert (latency.answered, latency.unknown, latency.sent) == (1, 4, 5)
    assert math.isnan(AnswerLatency().summary()['p50'])
    assert 'no odom answered' in AnswerLatency().describe()
    with pytest.raises(ValueError):
        AnswerLatency(window=0)


def test_gaps_find_where_a_periodic_signal_stopped():
    t = np.concatenate((np.arange(0.0, 10.0, 0.02), np.arange(13.0, 20.0, 0.02)))
    t = t + np.random.default_rng(1).uniform(0.0, 0.015, len(t))  # jitter is no gap
    holes = gaps(np.sort(t))
    assert len(holes) == 1
    start, end = holes[0]
    assert 9.98 <= start < 10.0 and 13.0 <= end < 13.02
    assert gaps(np.arange(0.0, 5.0, 0.02)) == []
    assert gaps(np.array([0.0, 1.0])) == []
    # A slow signal's period is not a gap; ten of its periods are.
    assert gaps(np.array([0.0, 0.5, 1.0, 1.5, 2.0, 7.0, 7.5])) == [(2.0, 7.0)]


def test_hosts_split_a_hardware_graph_in_two():
    names = list(GRAPHS['hardware'].nodes)
    robot, pc = host_nodes(names, 'robot'), host_nodes(names, 'pc')
    assert robot == ['arduino_bridge']
    assert sorted(robot + pc) == sorted(names) and not set(robot) & set(pc)
    assert host_nodes(names, 'all') == names
    assert GRAPHS['excite-hardware'].on_host('pc') == ['excitation']
    with pytest.raises(ConfigError, match='only a graph with a robot bridge'):
        GRAPHS['sim'].on_host('robot')


@pytest.mark.parametrize('argv,expected', [
    (['sim', '--host', 'pc'], 'only a graph with a robot bridge'),
    (['hardware', '--host', 'pc', '--duration', '5'],
     '--duration is the run length of arduino_bridge, which --host pc does not start'),
    (['sim', '--single-process', '--record', 'bag'],
     'the end of sim_plant would end the recorder before its last samples'),
    (['hardware', '--host', 'pc', '--single-process', '--separate-processes'],
     'not allowed with argument'),
])
def test_launcher_refuses_a_split_it_cannot_make(capsys, argv, expected):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert expected in capsys.readouterr().err


def test_the_engine_picks_its_files_and_is_refused_where_the_graph_has_none(capsys):
    assert GRAPHS['sim'].scenario_file() == 'paper_circle.yaml'
    assert GRAPHS['sim'].scenario_file('model') == 'paper_circle.yaml'
    assert GRAPHS['sim'].scenario_file('mujoco') == 'mujoco_circle.yaml'
    assert GRAPHS['excite'].scenario_file('mujoco') == 'excite_mujoco.yaml'
    for name in ('mujoco_circle.yaml', 'excite_mujoco.yaml'):
        section = node_parameters(read_parameter_file(name), 'sim_plant')
        assert section['engine'] == 'mujoco', name
    with pytest.raises(ConfigError, match='engine mujoco runs the graphs excite, sim'):
        GRAPHS['planner'].scenario_file('mujoco')
    assert main(['planner', '--engine', 'mujoco']) == 2
    assert 'engine mujoco runs the graphs excite, sim' in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(['hardware', '--engine', 'mujoco'])
    assert exit_info.value.code == 2
    assert 'the hardware graph has none' in capsys.readouterr().err


def test_the_pcs_nodes_start_as_one_process_without_a_rename():
    argv = group_command(['trajectory_generator', 'recorder'], ['a.yaml', 'b.yaml'], '/r1')
    start = argv.index('node_group')
    assert argv[start:start + 4] == ['node_group', 'trajectory_generator', 'recorder',
                                     '--ros-args']
    assert argv[start + 4:] == ['-r', '__ns:=/r1', '--params-file', 'a.yaml',
                                '--params-file', 'b.yaml']
    # A rename would name every node of the group alike; one node's command has it.
    assert not [arg for arg in argv if arg.startswith('__node:=')]
    assert '__node:=recorder' in node_command('recorder', ['a.yaml'])


def test_later_files_win_parameter_by_parameter():
    first = {'/**/a': {'ros__parameters': {'x': 1, 'y': 2}}, 'b': {'ros__parameters': {}}}
    second = {'/**/a': {'ros__parameters': {'y': 3}}, 'c': {'ros__parameters': {'z': 4}}}
    merged = merge_documents([first, second])
    assert merged['/**/a'] == {'ros__parameters': {'x': 1, 'y': 3}}
    assert set(merged) == {'/**/a', 'b', 'c'}
    assert first['/**/a'] == {'ros__parameters': {'x': 1, 'y': 2}}  # inputs untouched


#: Every end of the link's topics: (node, topic, publisher or subscription).
LINK_ENDS = [('arduino_bridge', '/odom', 'publisher'),
             ('arduino_bridge', '/cmd_vel_applied', 'publisher'),
             ('arduino_bridge', '/cmd_vel', 'subscription'),
             ('dynamic_controller', '/cmd_vel', 'publisher'),
             ('excitation', '/cmd_vel', 'publisher'),
             ('web_planner', '/cmd_vel', 'subscription')] + [
    (name, '/odom', 'subscription')
    for name in ('kinematic_controller', 'dynamic_controller', 'excitation', 'web_planner')] + [
    ('dynamic_controller', '/cmd_vel_applied', 'subscription')]


def _link_qos(*scenarios: str) -> dict:
    """Return {(node, topic, end): (reliability, depth)} the files give, in this order."""
    document = merge_documents([read_parameter_file(find_config(name)) for name in scenarios])
    qos = {}
    for name, topic, end in LINK_ENDS:
        values = node_parameters(document, name)
        key = 'qos_overrides.{}.{}.'.format(topic, end)
        qos[name, topic, end] = (values.get(key + 'reliability'), values.get(key + 'depth'))
    return qos


def test_the_wifi_profile_makes_every_end_of_cmd_vel_reliable_but_the_viewer():
    qos = _link_qos('hardware.yaml', 'wifi_qos.yaml')
    # Every end of odom is best effort (a reliable reader would match no publisher);
    # cmd_vel is reliable but for the viewer's; depth 1 everywhere.
    for (name, topic, end), (reliability, depth) in qos.items():
        reliable = topic == '/cmd_vel' and name != 'web_planner'
        assert (reliability, depth) == ('reliable' if reliable else 'best_effort', 1), \
            (name, topic, end)
    # The scenario's own values stand.
    values = node_values(merge_documents([read_parameter_file(find_config(name)) for name in
                                          ('hardware.yaml', 'wifi_qos.yaml')]),
                         'dynamic_controller', NODE_SPECS['dynamic_controller'])
    assert values['input_timeout'] == 0.2


def test_the_hardware_scenario_keeps_only_the_newest_sample_on_the_link():
    # Real time over any link: best effort and depth 1 on every end of odom, cmd_vel and
    # cmd_vel_applied, so nothing waits behind a lost sample for its repair and no reader
    # acknowledges each sample across the link; wifi_qos.yaml makes cmd_vel reliable again.
    assert set(_link_qos('hardware.yaml').values()) == {('best_effort', 1)}
    # Lock-step needs every message: the simulated scenario keeps the nodes' defaults.
    assert set(_link_qos('paper_circle.yaml').values()) == {(None, None)}


def test_the_old_qos_parameters_are_refused_with_the_override_that_replaced_them():
    document = {'/**/dynamic_controller': {'ros__parameters': {'odom_depth': 1}}}
    with pytest.raises(ConfigError, match=r"'odom_depth' was renamed: use "
                       r'qos_overrides\./odom\.<publisher\|subscription>\.depth'):
        node_values(document, 'dynamic_controller', NODE_SPECS['dynamic_controller'])


# -- the lean link: /tf and joint_states below the odometry's rate -----------------------

SAMPLE = 0.02  # the bridge's 50 Hz reports [s]


def _passed(throttle: StampThrottle, stamps) -> np.ndarray:
    return np.array([stamp for stamp in stamps if throttle.due(stamp)])


def test_throttle_zero_passes_every_sample():
    stamps = SAMPLE * np.arange(100)
    assert np.array_equal(_passed(StampThrottle(0.0), stamps), stamps)


def test_throttle_keeps_the_rate_on_average_under_jitter():
    draw = random.Random(3)
    jitter = 0.004
    stamps = [k * SAMPLE + draw.uniform(-jitter, jitter) for k in range(5000)]  # 100 s
    passed = _passed(StampThrottle(10.0), stamps)
    assert len(passed) == pytest.approx(1000, abs=1)
    intervals = np.diff(passed)
    # Within one sample of the period, give or take the jitter of the two stamps.
    assert intervals.min() > 0.1 - SAMPLE - 2 * jitter
    assert intervals.max() < 0.1 + SAMPLE + 2 * jitter
    assert np.mean(intervals) == pytest.approx(0.1, rel=1e-3)


def test_throttle_passes_the_first_sample_and_the_first_after_a_gap_go_at_once():
    throttle = StampThrottle(10.0)
    assert throttle.due(5.0)
    assert not throttle.due(5.02)
    assert throttle.due(5.1)
    assert throttle.due(9.0)  # a gap of seconds (the link was down): no burst follows
    assert [throttle.due(9.0 + k * SAMPLE) for k in range(1, 6)] == [False] * 4 + [True]


def test_throttle_at_a_rate_above_the_sample_rate_passes_every_sample():
    stamps = SAMPLE * np.arange(50)
    assert len(_passed(StampThrottle(200.0), stamps)) == 50


@pytest.mark.parametrize('rate', [-1.0, float('nan'), float('inf')])
def test_throttle_refuses_bad_rates(rate):
    with pytest.raises(ValueError, match='rate must be'):
        StampThrottle(rate)


# -- the corridor around the path --------------------------------------------------------

def _circle(radius: float, count: int) -> np.ndarray:
    angle = np.linspace(0.0, 2.0 * math.pi, count)
    return radius * np.column_stack((np.cos(angle), np.sin(angle)))


def test_path_distance_of_a_segment_its_ends_and_a_single_point():
    path = np.array([[0.0, 0.0], [2.0, 0.0]])
    points = np.array([[1.0, 0.5], [-3.0, 4.0], [5.0, -4.0], [2.0, 0.0]])
    np.testing.assert_allclose(path_distance(points, path), [0.5, 5.0, 5.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(path_distance(points, path[:1]),
                               np.hypot(points[:, 0], points[:, 1]), atol=1e-12)
    # A repeated point (a reference at rest) is a segment of no length.
    np.testing.assert_allclose(path_distance(points, path[[0, 0, 1]]),
                               [0.5, 5.0, 5.0, 0.0], atol=1e-12)


def test_path_distance_to_a_circle_is_the_radial_offset():
    radius, count = 2.0, 2000
    path = _circle(radius, count)
    draw = np.random.default_rng(4)
    r = draw.uniform(0.5, 4.0, 3000)  # more than one chunk of points
    angle = draw.uniform(0.0, 2.0 * math.pi, 3000)
    points = np.column_stack((r * np.cos(angle), r * np.sin(angle)))
    chord = radius * (1.0 - math.cos(math.pi / (count - 1)))  # the polyline's sag
    np.testing.assert_allclose(path_distance(points, path), np.abs(r - radius), atol=chord)


def test_the_corridor_holds_from_the_first_sample_within():
    distance = np.array([1.0, 0.8, 0.4, 0.1, 0.05, 0.3, 0.1])  # started 1 m off its path
    assert corridor_excursion(distance, 0.5) == pytest.approx(0.4)
    assert corridor_excursion(np.append(distance, 0.7), 0.5) == pytest.approx(0.7)  # left
    assert corridor_excursion(np.array([1.0, 0.9]), 0.5) is None  # never within


def test_a_run_is_held_to_the_corridor_once_it_tracks_its_reference_not_once_it_crosses():
    # The reference goes round a 1 m circle. The robot stands on the path, far behind its
    # reference (crossing the path as a converging robot does), overshoots 0.7 m off it,
    # then tracks its reference 5 cm outside the circle.
    t = np.arange(0.0, 20.0, 0.02)
    angle = 0.5 * t
    zeros = np.zeros_like(t)
    reference = {'t': t, 'x': np.cos(angle), 'y': np.sin(angle), 'vx': zeros, 'vy': zeros,
                 'ax': zeros, 'ay': zeros}
    radius = np.where(t < 2.0, 1.0, np.where(t < 4.0, 1.7, 1.05))
    held = np.where(t < 4.0, math.pi, angle)
    odom = {'t': t, 'x': radius * np.cos(held), 'y': radius * np.sin(held), 'yaw': zeros}
    run = SplitRun(0, 0, _log(), _log(), Path('bag'), (), 0.0,
                   _data=RunData(series={'odom': odom, 'reference': reference}))
    assert run.corridor(0.5, a=0.0) == pytest.approx(0.05, abs=1e-3)
    # From the first sample on the path, as before, the overshoot would count.
    distance = path_distance(np.column_stack([odom['x'], odom['y']]),
                             np.column_stack([reference['x'], reference['y']]))
    assert corridor_excursion(distance, 0.1) == pytest.approx(0.7, abs=1e-3)
    # Never that close to its reference: never held.
    far = dict(odom, x=odom['x'] * 2.0, y=odom['y'] * 2.0)
    assert SplitRun(0, 0, _log(), _log(), Path('bag'), (), 0.0,
                    _data=RunData(series={'odom': far, 'reference': reference})).corridor(
        0.5, a=0.0) is None


def _log(*lines):
    """Return a split run's Output holding (arrival time, line) pairs, no process behind."""
    output = Output.__new__(Output)
    output.lines = list(lines)
    return output


def test_the_supervision_stops_are_read_from_the_robots_log():
    robot = _log((1.0, 'driving\n'), (5.0, '[WARN] loop out of its checked envelope: ...\n'),
                 (6.5, '[INFO] loop back within its checked envelope: ...\n'),
                 (9.0, '[WARN] loop out of its checked envelope: ...\n'),
                 (12.0, '[INFO] scenario complete: 12 s on the robot\n'))
    run = SplitRun(0, 0, robot, _log(), Path('bag'), (), 0.0)
    count, stood = run.stops()
    assert count == 2 and stood == pytest.approx(1.5 + 3.0)  # the last until the end
    assert SplitRun(0, 0, _log((1.0, 'driving\n')), _log(), Path('bag'), (), 0.0).stops() == \
        (0, 0.0)

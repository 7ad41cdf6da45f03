"""The four nodes in separate processes over real DDS, in lock-step, on a private domain."""

import subprocess
import threading

from geometry_msgs.msg import TwistStamped, WrenchStamped
from graph_helpers import (
    assert_gone, domain_id, environment, kill_tree, Observer, once_per_stamp, python_module,
    refused_start, run_to_end, started_pids)
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_backstepping.analysis.metrics import distance_error
from wmr_backstepping.config.scenario import load_scenario
from wmr_backstepping.core.model import RobotState
from wmr_backstepping.messages.conversions import (
    from_seconds, odometry_message, odometry_state, reference_sample, to_seconds, twist_stamped)
from wmr_backstepping.nodes.common import InputWatchdog
from wmr_backstepping.runtime.simulator import simulate

A = 0.2  # the kinematic controller's offset in paper_circle.yaml
DEEP = QoSProfile(depth=10000)
#: odom from t = 0 even when this reader matches the plant's writer late (ODOM_QOS).
LATCHED = QoSProfile(depth=10000, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Recording:
    """What an observer received during a lock-step run."""

    def __init__(self, observer: Observer, odom_qos: QoSProfile = DEEP) -> None:
        self.lock = threading.Lock()
        self.odom, self.reference, self.force = [], [], []
        node = observer.node
        node.create_subscription(Odometry, 'odom', self._on_odom, odom_qos)
        node.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_ref, DEEP)
        node.create_subscription(WrenchStamped, 'force_estimate', self._on_force, DEEP)

    def _on_odom(self, msg) -> None:
        with self.lock:
            self.odom.append((to_seconds(msg.header.stamp), odometry_state(msg)))

    def _on_ref(self, msg) -> None:
        with self.lock:
            self.reference.append(reference_sample(msg))

    def _on_force(self, msg) -> None:
        with self.lock:
            self.force.append((to_seconds(msg.header.stamp), msg.wrench.force.x,
                               msg.wrench.torque.z))

    def distance_error(self):
        """Return (t, |h_d - h|) at each odom, with the reference carried to its stamp."""
        refs = sorted(self.reference, key=lambda item: item[0])
        reference = {'t': np.array([stamp for stamp, _ in refs])}
        for key, field, axis in (('x', 'position', 0), ('y', 'position', 1),
                                 ('vx', 'velocity', 0), ('vy', 'velocity', 1),
                                 ('ax', 'acceleration', 0), ('ay', 'acceleration', 1)):
            reference[key] = np.array([getattr(sample, field)[axis] for _, sample in refs])
        states = once_per_stamp(self.odom)
        odom = {'t': np.array([stamp for stamp, _ in states]),
                'x': np.array([state.x for _, state in states]),
                'y': np.array([state.y for _, state in states]),
                'yaw': np.array([state.yaw for _, state in states])}
        times, errors, _ = distance_error(odom, reference, A)
        return times, errors


def run_scenario(tmp_path, duration: float, mode: str, offset: int):
    domain = domain_id(offset)
    observer = Observer(domain)
    recording = Recording(observer, LATCHED)  # sim_plant offers odom transient local
    # Time starts once the observer (this process) subscribes to odom: it sees t = 0.
    argv = python_module('wmr_backstepping.tools.launcher', 'sim', '--duration', str(duration),
                         '--mode', mode, '--set', 'sim_plant:wait_for_nodes:=[test_observer]')
    try:
        process, output = run_to_end(argv, domain, tmp_path, duration * 3 + 60)
    finally:
        observer.close()
    assert process.returncode == 0, output[-3000:]
    assert 'scenario complete' in output, output[-3000:]
    pids = started_pids(output)
    assert len(pids) == 4
    assert_gone(pids)
    return recording, output


@pytest.fixture(scope='module')
def backstepping_run(tmp_path_factory):
    return run_scenario(tmp_path_factory.mktemp('bs'), 70.0, 'backstepping', 1)


def test_estimate_and_error_from_the_topics(backstepping_run):
    recording, output = backstepping_run
    force = np.array(recording.force)
    assert len(force) > 10000  # 200 Hz over 70 s, nearly all received
    t = force[:, 0]
    late = t >= 55.0
    assert late.any()
    warnings = [line for line in output.splitlines() if 'WARN' in line]
    assert '\x1b[' not in output  # a redirected log carries no colour codes
    assert np.all(np.abs(force[late, 1] + 0.5) <= 0.05 * 0.5), warnings
    assert np.all(np.abs(force[late, 2] - 0.02) <= 0.05 * 0.02), warnings
    times, errors = recording.distance_error()
    # The plant waits for the observer's odom subscription: odom from t = 0. The first
    # reference this process gets may be a clock tick later (its reader matches the
    # generator's writer on its own time), still far from the circle.
    assert min(t for t, _ in recording.odom) == 0.0
    assert errors[0] > 0.1  # converging from (2, 3)
    assert times.max() >= 69.0
    assert errors[times >= 60.0].max() < 0.005
    assert errors[(times >= 50.0)].max() < 0.02


def test_lock_step_graph_matches_the_pure_simulator(backstepping_run):
    # Lock-step makes the graph deterministic from t = 0: every force estimate received
    # is the pure simulator's of the same instant (test_lock_step checks odom under load).
    recording, _ = backstepping_run
    scenario = load_scenario('paper_circle.yaml')
    scenario.duration = 70.0
    reference = simulate(scenario)
    force = np.array(sorted(recording.force))
    index = np.round(force[:, 0] / scenario.control_period).astype(int)
    np.testing.assert_allclose(force[:, 0], reference['t'][index], rtol=0, atol=1e-9)
    assert np.abs(force[:, 1] - reference['force_hat'][index]).max() < 1e-9
    assert np.abs(force[:, 2] - reference['torque_hat'][index]).max() < 1e-9
    states = once_per_stamp(recording.odom)
    x = np.array([state.x for _, state in states])
    assert len(x) == 14000 and states[0][0] == 0.0
    assert np.abs(x - reference['odom_x'][:14000]).max() < 1e-9


def test_kinematic_baseline_keeps_an_error(tmp_path):
    recording, _ = run_scenario(tmp_path, 58.0, 'kinematic', 2)
    times, errors = recording.distance_error()
    assert times.max() >= 57.0
    assert errors[(times >= 54.0)].min() > 0.05


def test_a_late_message_of_one_input_does_not_revive_another():
    # Under load a velocity_reference stamped before odom went stale arrived after the
    # watchdog said so: it was taken as the time to judge odom at, cleared the stop, and the
    # held references paired with the old odom until the next check (a nonzero command
    # among the zeros of test_stale_odom_stops_the_robot_and_resumes, in a CI run).
    watchdog = InputWatchdog(None, ['velocity_reference', 'odom'], 'sending zero', 'resumed',
                             stopped=False, timeout=0.2)
    watchdog.seen('odom', 10.0)
    watchdog.seen('velocity_reference', 10.24)
    assert watchdog.check(10.25) == 'odom stale for more than 0.20 s'
    watchdog.seen('velocity_reference', 10.1)  # late delivery
    assert watchdog.stale_reason == 'odom stale for more than 0.20 s'
    watchdog.seen('velocity_reference', 10.27)
    assert watchdog.stale_reason == 'odom stale for more than 0.20 s'
    watchdog.seen('odom', 10.28)  # odom is back
    assert watchdog.stale_reason is None
    # The late reference did not make the references look older than they are.
    assert watchdog.check(10.46) is None


def _feed_dynamic_controller(observer: Observer, domain: int, state: dict, *parameters: str):
    """
    Start dynamic_controller and feed it odom and a velocity reference at 100 Hz.

    :param observer: the test's node
    :param domain: its ROS_DOMAIN_ID
    :param state: odom is sent while ``state['odom']`` is true
    :param parameters: ``name:=value`` for the node
    :returns: (the node's process, the feeding timer)
    """
    node = observer.node
    odom_pub = node.create_publisher(Odometry, 'odom', 10)
    ref_pub = node.create_publisher(TwistStamped, 'velocity_reference', 10)
    argv = ['--ros-args']
    for parameter in parameters:
        argv += ['-p', parameter]
    process = subprocess.Popen(
        python_module('wmr_backstepping.nodes.dynamic_controller', *argv),
        env=environment(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, start_new_session=True)

    def tick() -> None:
        stamp = node.get_clock().now().to_msg()
        if state['odom']:
            odom_pub.publish(odometry_message(stamp, RobotState(0.0, 0.0, 0.0, 0.1, 0.0),
                                              'odom', 'base_link'))
        ref_pub.publish(twist_stamped(stamp, 'base_link', 0.3, 0.1))

    return process, node.create_timer(0.01, tick)


def test_stale_odom_stops_the_robot_and_resumes(tmp_path):
    domain = domain_id(3)
    observer = Observer(domain)
    node = observer.node
    commands = []
    node.create_subscription(TwistStamped, 'cmd_vel', lambda m: commands.append(
        (node.get_clock().now().nanoseconds * 1e-9, m.twist.linear.x, m.twist.angular.z)), DEEP)
    state = {'odom': True}
    process, timer = _feed_dynamic_controller(observer, domain, state, 'input_timeout:=0.2',
                                              'mode:=inverse_dynamics')
    try:
        assert observer.wait_for(lambda: len(commands) > 50, 20.0)
        assert abs(commands[-1][1]) > 0.05  # driving
        stopped_at = node.get_clock().now().nanoseconds * 1e-9
        state['odom'] = False
        assert observer.wait_for(
            lambda: commands[-1][0] > stopped_at and commands[-1][1:] == (0.0, 0.0), 2.0)
        zero_since = next(t for t, u, w in commands if t > stopped_at and (u, w) == (0.0, 0.0))
        assert zero_since - stopped_at <= 0.2 + 0.1  # the timeout, plus delivery
        count = len(commands)
        assert observer.wait_for(lambda: len(commands) > count + 20, 2.0)
        assert all((u, w) == (0.0, 0.0) for _, u, w in commands[count:])
        state['odom'] = True
        assert observer.wait_for(lambda: abs(commands[-1][1]) > 0.05, 3.0)  # resumed
    finally:
        timer.cancel()
        kill_tree(process)
        observer.close()
    output = process.stdout.read()
    assert 'sending zero' in output and 'inputs present' in output


def test_with_command_feedback_the_controller_steps_only_while_its_commands_are_applied():
    domain = domain_id(6)
    observer = Observer(domain)
    node = observer.node
    commands = []
    state = {'echo': False, 'odom': True}
    applied_pub = node.create_publisher(TwistStamped, 'cmd_vel_applied', 10)

    def on_cmd(msg) -> None:
        commands.append((node.get_clock().now().nanoseconds * 1e-9, msg.twist.linear.x,
                         msg.twist.angular.z))
        if state['echo']:  # as the bridge does: the command, with its stamp
            applied_pub.publish(msg)

    node.create_subscription(TwistStamped, 'cmd_vel', on_cmd, DEEP)
    process, timer = _feed_dynamic_controller(observer, domain, state, 'input_timeout:=0.2',
                                              'command_feedback:=true')
    try:
        # Nobody applies the commands: zero, and nothing winds up.
        assert observer.wait_for(lambda: len(commands) > 50, 20.0)
        assert all((u, w) == (0.0, 0.0) for _, u, w in commands)
        state['echo'] = True
        assert observer.wait_for(lambda: abs(commands[-1][1]) > 0.05, 3.0)  # controlling
        silent_at = node.get_clock().now().nanoseconds * 1e-9
        state['echo'] = False
        assert observer.wait_for(
            lambda: commands[-1][0] > silent_at + 0.3 and commands[-1][1:] == (0.0, 0.0), 3.0)
        state['echo'] = True  # the robot answers again: a clean restart
        assert observer.wait_for(lambda: abs(commands[-1][1]) > 0.05, 3.0)
    finally:
        timer.cancel()
        kill_tree(process)
        observer.close()
    output = process.stdout.read()
    assert output.count('waiting for the robot to apply cmd_vel') == 1, output  # INFO, once
    assert 'sending zero: the robot applies no cmd_vel' in output, output  # WARN: it stopped
    assert 'inputs present: controlling' in output, output
    assert_gone([process.pid])


@pytest.mark.parametrize('content,expected', [
    ('dynamic_controller:\n  ros__parameters:\n    k1: [-1.0, 14.0]\n', "'k1' must be >="),
    ('/**:\n  ros__parameters:\n    control_period: 0.01\n', 'diverge at control_period 0.01'),
    ('dynamic_controller:\n  ros__parameters:\n    mode: pid\n', "'mode' must be one of"),
    ('dynamic_controller: [\n', 'cannot start'),
    ('dynamic_controller:\n  ros__parameters:\n    max_linear: 0.5\n',
     "'max_linear' was renamed: use"),
])
def test_bad_parameter_file_gives_one_error_line(tmp_path, content, expected):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    assert expected in refused_start(
        python_module('wmr_backstepping.nodes.dynamic_controller', '--ros-args',
                      '--params-file', str(path)), domain_id(4))


def test_launcher_refuses_a_bad_file_before_starting(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('sim_plant: [\n')
    result = subprocess.run(python_module('wmr_backstepping.tools.launcher', 'sim', '--params',
                                          str(path)),
                            env=environment(domain_id(5)), capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert 'not valid YAML' in result.stderr
    assert 'started' not in result.stdout


@pytest.mark.parametrize('setting,expected', [
    ('sim_plant:raduis:=2.0', 'sim_plant: unknown parameter(s): raduis'),
    ('dynamic_controller:gama:=1.0', 'gama (did you mean gamma?)'),
    ('dynamc_controller:gamma:=1.0', '--set names no node of this graph: dynamc_controller'),
    ('kinematic_controller:a:=-1.0', "kinematic_controller: parameter 'a' must be >= "),
])
def test_launcher_refuses_a_bad_setting_before_starting(setting, expected):
    result = subprocess.run(
        python_module('wmr_backstepping.tools.launcher', 'sim', '--set', setting),
        env=environment(domain_id(5)), capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        'wmr_launch: error: ' + result.stderr.split('error: ', 1)[1].strip()]
    assert expected in result.stderr
    assert 'started' not in result.stdout


def test_stamp_round_trip():
    assert to_seconds(from_seconds(12.345678901)) == pytest.approx(12.345678901, abs=1e-9)

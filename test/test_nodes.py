"""The four nodes in separate processes over real DDS, in lock-step, on a private domain."""

import subprocess
import threading

from builtin_interfaces.msg import Time
from geometry_msgs.msg import TwistStamped, WrenchStamped
from graph_helpers import (
    assert_gone, domain_id, environment, kill_tree, Observer, once_per_stamp, python_module,
    refused_start, run_to_end, started_pids)
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile
from rosgraph_msgs.msg import Clock
from short_paper import PUSH_AT, PUSH_SETTING, short_paper_simulation, SHORT_RUN
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_backstepping.analysis.metrics import distance_error
from wmr_backstepping.config.scenario import load_scenario
from wmr_backstepping.core.model import RobotState
from wmr_backstepping.messages.conversions import (
    from_seconds, odometry_message, odometry_state, reference_samples, to_seconds, twist_stamped)

A = 0.2  # the kinematic controller's offset in paper_circle.yaml
DEEP = QoSProfile(depth=10000)
#: odom from t = 0 even when this reader matches the plant's writer late (ODOM_QOS).
LATCHED = QoSProfile(depth=10000, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Longest wait for one event (a process's start and match, an answer, the last message of
#: a run) [s]: a guard against a hang only; what the tests bound is in sim time.
LIVENESS = 30.0


class Recording:
    """
    What an observer received during a run of the paper circle.

    In a lock-step run of paper_circle.yaml (``scenario``) the reference it is compared with
    is the scenario's trajectory evaluated at each stamp: the observer's reference reader
    matches the generator's writer on its own time (the plant waits only for its odom
    reader), so the reference messages it receives may begin at any instant of the run. In
    real time (``scenario`` None: the trajectory starts when the generator does) each odom
    is compared with the received reference of its stamp.

    :param observer: the test's node
    :param odom_qos: the QoS of its odom reader
    :param scenario: the lock-step run's scenario file, or None
    """

    def __init__(self, observer: Observer, odom_qos: QoSProfile = DEEP,
                 scenario: str = 'paper_circle.yaml') -> None:
        self.lock = threading.Condition()
        self.odom, self.reference, self.force = [], [], []
        self._newest_odom = -1.0  # [s]
        self.scenario = None if scenario is None else load_scenario(scenario)
        node = observer.node
        node.create_subscription(Odometry, 'odom', self._on_odom, odom_qos)
        node.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_ref, DEEP)
        node.create_subscription(WrenchStamped, 'force_estimate', self._on_force, DEEP)

    def _on_odom(self, msg) -> None:
        stamp = to_seconds(msg.header.stamp)
        with self.lock:
            self.odom.append((stamp, odometry_state(msg)))
            self._newest_odom = max(self._newest_odom, stamp)
            self.lock.notify_all()

    def _on_ref(self, msg) -> None:
        with self.lock:
            self.reference.extend(reference_samples(msg))  # the preview points too

    def _on_force(self, msg) -> None:
        with self.lock:
            self.force.append((to_seconds(msg.header.stamp), msg.wrench.force.x,
                               msg.wrench.torque.z))

    @property
    def newest(self) -> float:
        """Return the newest odom stamp received [s] (-1 before the first)."""
        return self._newest_odom

    def received(self, stamp: float) -> bool:
        """
        Wait until the odom of ``stamp`` (or a later one) is in the recording.

        On a busy machine this process may still be taking a backlog of the run when the run
        ends: the wait goes on while odom keeps coming, and ends LIVENESS after the last one.
        """
        with self.lock:
            while True:
                count = len(self.odom)
                if self.lock.wait_for(lambda: self._newest_odom >= stamp - 1e-6, LIVENESS):
                    return True
                if len(self.odom) == count:
                    return False

    def desired(self, time: float):
        """Return the scenario's reference h_d at a clock time [s]."""
        return self.scenario.trajectory.sample(time - self.scenario.trajectory_start)

    def reference_deviation(self) -> float:
        """
        Return the largest difference between a received reference point and h_d of its stamp.

        :returns: the largest difference of position, velocity or acceleration
        """
        assert self.reference, 'no reference received'
        return max(abs(got - want)
                   for instant, sample in self.reference
                   for field in ('position', 'velocity', 'acceleration')
                   for got, want in zip(getattr(sample, field),
                                        getattr(self.desired(instant), field)))

    def distance_error(self):
        """Return (t, |h_d - h|) at each odom stamp, h_d of that stamp (see the class)."""
        states = once_per_stamp(self.odom)
        times = np.array([stamp for stamp, _ in states])
        if self.scenario is not None:
            pairs = [(stamp, self.desired(stamp)) for stamp in times]
        else:
            with self.lock:
                pairs = sorted(self.reference, key=lambda item: item[0])
        reference = {'t': np.array([stamp for stamp, _ in pairs])}
        for key, field, axis in (('x', 'position', 0), ('y', 'position', 1),
                                 ('vx', 'velocity', 0), ('vy', 'velocity', 1),
                                 ('ax', 'acceleration', 0), ('ay', 'acceleration', 1)):
            reference[key] = np.array([getattr(sample, field)[axis] for _, sample in pairs])
        odom = {'t': times,
                'x': np.array([state.x for _, state in states]),
                'y': np.array([state.y for _, state in states]),
                'yaw': np.array([state.yaw for _, state in states])}
        times, errors, used = distance_error(odom, reference, A)
        if self.scenario is not None:
            assert used.all()  # every odom stamp has the reference of its own instant
        return times, errors


def run_scenario(tmp_path, duration: float, mode: str, offset: int, settings=(),
                 single_process: bool = False):
    """
    Run paper_circle.yaml's graph in lock-step with this process observing from t = 0.

    :param settings: further ``--set NODE:NAME:=VALUE`` of the launcher
    :param single_process: every node in one process (``--single-process``, node_group)
    :returns: (the Recording, the launcher's output)
    """
    domain = domain_id(offset)
    observer = Observer(domain, events=True)
    recording = Recording(observer, LATCHED)  # sim_plant offers odom transient local
    # Time starts once the observer (this process) subscribes to odom: it sees t = 0.
    argv = python_module('wmr_backstepping.tools.launcher', 'sim', '--duration', str(duration),
                         '--mode', mode, '--set', 'sim_plant:wait_for_nodes:=[test_observer]')
    for setting in settings:
        argv += ['--set', setting]
    if single_process:
        argv.append('--single-process')
    try:
        process, output = run_to_end(argv, domain, tmp_path, duration * 3 + 60)
        assert process.returncode == 0, output[-3000:]
        assert 'scenario complete' in output, output[-3000:]
        # The launcher ends with the plant, while this process may still be taking what the
        # plant sent: the recording is whole once the odom of the last instant is in.
        last = duration - recording.scenario.control_period
        assert recording.received(last), \
            'no odom of the last instant ({:g} s): {} odom, the newest {:g} s; observer: {!r}; ' \
            '{}'.format(last, len(recording.odom), recording.newest, observer.failure,
                        [line for line in output.splitlines() if 'WARN' in line][-5:])
    finally:
        observer.close()
    pids = started_pids(output)
    assert len(pids) == (1 if single_process else 4)
    assert_gone(pids)
    return recording, output


@pytest.fixture(scope='module')
def backstepping_run(tmp_path_factory):
    return run_scenario(tmp_path_factory.mktemp('bs'), SHORT_RUN, 'backstepping', 1,
                        [PUSH_SETTING])


def test_estimate_and_error_from_the_topics(backstepping_run):
    recording, output = backstepping_run
    force = np.array(recording.force)
    assert len(force) > 0.7 * SHORT_RUN / 0.005  # 200 Hz, nearly all received
    t = force[:, 0]
    late = t >= PUSH_AT + 5.0
    assert late.any()
    warnings = [line for line in output.splitlines() if 'WARN' in line]
    assert '\x1b[' not in output  # a redirected log carries no colour codes
    assert np.all(np.abs(force[late, 1] + 0.5) <= 0.05 * 0.5), warnings
    assert np.all(np.abs(force[late, 2] - 0.02) <= 0.05 * 0.02), warnings
    # The reference the graph sends is the scenario's, stamp for stamp, however late this
    # process began to receive it.
    assert recording.reference_deviation() < 1e-9
    times, errors = recording.distance_error()
    # The plant waits for the observer's odom subscription: odom from t = 0, each compared
    # with h_d of its own stamp.
    assert min(t for t, _ in recording.odom) == 0.0
    assert times[0] == 0.0
    assert errors[0] > 0.1  # converging from (2, 3)
    assert times.max() >= SHORT_RUN - 1.0
    assert errors[(times >= 15.0) & (times < PUSH_AT)].max() < 0.005  # on the circle
    assert errors[times >= PUSH_AT + 5.0].max() < 0.005  # the push compensated
    assert errors[times >= PUSH_AT].max() < 0.02


def test_lock_step_graph_matches_the_pure_simulator(backstepping_run):
    # Lock-step makes the graph deterministic from t = 0: every odom and force estimate
    # received is the pure simulator's of the same instant (test_lock_step: under a CPU hog).
    recording, _ = backstepping_run
    reference = short_paper_simulation()
    period = 0.005
    force = np.array(sorted(recording.force))
    index = np.round(force[:, 0] / period).astype(int)
    np.testing.assert_allclose(force[:, 0], reference['t'][index], rtol=0, atol=1e-9)
    assert np.abs(force[:, 1] - reference['force_hat'][index]).max() < 1e-9
    assert np.abs(force[:, 2] - reference['torque_hat'][index]).max() < 1e-9
    states = once_per_stamp(recording.odom)
    steps = int(round(SHORT_RUN / period))
    assert len(states) == steps and states[0][0] == 0.0
    np.testing.assert_allclose([stamp for stamp, _ in states], reference['t'][:steps],
                               rtol=0, atol=1e-9)
    for field in ('x', 'y', 'u', 'w'):
        got = np.array([getattr(state, field) for _, state in states])
        assert np.abs(got - reference['odom_' + field][:steps]).max() < 1e-9, field
    heading = np.array([state.yaw for _, state in states]) - reference['odom_yaw'][:steps]
    assert np.abs(np.arctan2(np.sin(heading), np.cos(heading))).max() < 1e-9


def test_kinematic_baseline_keeps_an_error_all_nodes_in_one_process(tmp_path):
    # One process, one participant (node_group): the same lock-step graph, the same result.
    recording, output = run_scenario(tmp_path, SHORT_RUN, 'kinematic', 2, [PUSH_SETTING],
                                     single_process=True)
    assert 'started node_group' in output, output[-3000:]
    assert recording.reference_deviation() < 1e-9
    times, errors = recording.distance_error()
    assert times.max() >= SHORT_RUN - 1.0
    assert errors[(times >= 14.0) & (times < PUSH_AT)].max() < 0.01  # tracking before the push
    assert errors[(times >= PUSH_AT + 4.0)].min() > 0.05


#: Sim time of the watchdog tests: instant n is T0 + n STEP [ns].
T0 = 1_000_000_000
STEP = 10_000_000
#: The controller's input_timeout in these tests [ns] (a multiple of STEP: a stamp exactly
#: TIMEOUT old may count as stale or not, so the bounds allow one STEP more).
TIMEOUT = 200_000_000
INPUT_TIMEOUT = 'input_timeout:={:g}'.format(TIMEOUT * 1e-9)


def _time(nanoseconds: int) -> Time:
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class SimTimeController:
    """
    dynamic_controller on simulated time that the test owns.

    At each instant the test publishes ``/clock``, then ``odom`` (unless withheld) and
    ``velocity_reference`` stamped with it, and waits for the controller's ``cmd_vel``
    stamped with it before the next: the answer to the reference, or, while an input is
    stale, the zero its watchdog sends at the node clock (the watchdog runs on the steady
    clock but judges and stamps by the node clock, which stands at the instant until the
    test moves it on). Commands are kept with their stamps, in arrival order.

    :param observer: the test's node
    :param domain: its ROS_DOMAIN_ID
    :param parameters: ``name:=value`` for the node (``use_sim_time`` is set here)
    :param feedback: also echo commands on ``cmd_vel_applied`` while :attr:`echo` is set
    """

    def __init__(self, observer: Observer, domain: int, *parameters: str,
                 feedback: bool = False) -> None:
        node = observer.node
        self.condition = threading.Condition()
        self.commands = []  # (stamp [ns], u, w) in arrival order
        self.echoed = []  # stamps [ns] of the commands sent back on cmd_vel_applied
        self.echo = False
        self.instant = T0 - STEP
        self.last_odom = None  # stamp of the last odom sent [ns]
        self._newest = -1  # the newest command stamp [ns]
        matched = PublisherEventCallbacks(matched=self._notify)
        reliable = QoSProfile(depth=1000)
        self._publishers = [node.create_publisher(msg_type, topic, reliable,
                                                  event_callbacks=matched)
                            for msg_type, topic in ((Clock, '/clock'), (Odometry, 'odom'),
                                                    (TwistStamped, 'velocity_reference'))]
        self._clock_pub, self._odom_pub, self._ref_pub = self._publishers
        self._applied_pub = None
        if feedback:
            self._applied_pub = node.create_publisher(TwistStamped, 'cmd_vel_applied', reliable,
                                                      event_callbacks=matched)
            self._publishers.append(self._applied_pub)
        self._cmd_sub = node.create_subscription(
            TwistStamped, 'cmd_vel', self._on_cmd, DEEP,
            event_callbacks=SubscriptionEventCallbacks(matched=self._notify))
        argv = ['--ros-args', '-p', 'use_sim_time:=true']
        for parameter in parameters:
            argv += ['-p', parameter]
        self.process = subprocess.Popen(
            python_module('wmr_backstepping.nodes.dynamic_controller', *argv),
            env=environment(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, start_new_session=True)

    def _notify(self, _info) -> None:
        with self.condition:
            self.condition.notify_all()

    def _on_cmd(self, msg: TwistStamped) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.condition:
            if self.echo:  # as the bridge does: the command, with its stamp
                self._applied_pub.publish(msg)
                self.echoed.append(stamp)
            self.commands.append((stamp, msg.twist.linear.x, msg.twist.angular.z))
            self._newest = max(self._newest, stamp)
            self.condition.notify_all()

    def matched(self) -> bool:
        """Wait until the controller reads every topic of the test and it reads cmd_vel."""
        with self.condition:
            return self.condition.wait_for(
                lambda: all(pub.get_subscription_count() > 0 for pub in self._publishers) and
                self._cmd_sub.get_publisher_count() > 0, LIVENESS)

    def set_echo(self, echo: bool) -> None:
        """Start or stop applying the commands (between two instants)."""
        with self.condition:
            self.echo = echo

    def step(self, odom: bool = True) -> int:
        """
        Move time on by STEP and send the inputs of the new instant.

        :param odom: send odom (else it is withheld)
        :returns: the instant [ns]
        """
        self.instant += STEP
        stamp = _time(self.instant)
        self._clock_pub.publish(Clock(clock=stamp))
        if odom:
            self._odom_pub.publish(odometry_message(stamp, RobotState(0.0, 0.0, 0.0, 0.1, 0.0),
                                                    'odom', 'base_link'))
            self.last_odom = self.instant
        self._ref_pub.publish(twist_stamped(stamp, 'base_link', 0.3, 0.1))
        return self.instant

    def answered(self, instant: int) -> bool:
        """Wait until a command stamped at ``instant`` (or later) has arrived."""
        with self.condition:
            return self.condition.wait_for(lambda: self._newest >= instant, LIVENESS)

    def run(self, count: int) -> list:
        """
        Run ``count`` instants with both inputs, each until it is answered.

        :returns: the instants [ns]
        """
        instants = []
        for _ in range(count):
            instants.append(self.step())
            assert self.answered(instants[-1]), 'no cmd_vel for {} ns'.format(instants[-1])
        return instants

    def stamped(self, instants) -> list:
        """Return the commands stamped at these instants, in arrival order."""
        wanted = set(instants)
        with self.condition:
            return [command for command in self.commands if command[0] in wanted]

    def stop(self) -> str:
        """Stop the node and return its output."""
        kill_tree(self.process)
        return self.process.stdout.read()


def _zero(command) -> bool:
    return command[1:] == (0.0, 0.0)


def test_stale_odom_stops_the_robot_and_resumes():
    domain = domain_id(3)
    observer = Observer(domain)
    controller = SimTimeController(observer, domain, INPUT_TIMEOUT, 'mode:=inverse_dynamics')
    try:
        assert controller.matched()
        driving = controller.run(60)
        last_odom = controller.last_odom
        absent = []
        for _ in range(50):  # odom withheld, velocity_reference still sent
            absent.append(controller.step(odom=False))
            # Until odom is TIMEOUT old nothing is due (each reference waits for its odom);
            # from then on each instant holds until the watchdog's zero of it.
            if absent[-1] - last_odom > TIMEOUT:
                assert controller.answered(absent[-1]), 'no zero for {} ns'.format(absent[-1])
        resumed = controller.run(40)  # odom is back
    finally:
        output = controller.stop()
        observer.close()
    commands = list(controller.commands)
    assert [stamp for stamp, _, _ in commands[:len(driving)]] == driving  # one answer each
    assert abs(commands[len(driving) - 1][1]) > 0.05  # driving
    later = commands[len(driving):]
    zeros = [index for index, command in enumerate(later) if _zero(command)]
    assert zeros
    first = zeros[0]
    # The first zero is the watchdog's, stamped with the node clock when it saw odom stale;
    # control before it can only answer an instant whose odom was fresh enough.
    assert TIMEOUT <= later[first][0] - last_odom <= TIMEOUT + STEP
    assert all(stamp - last_odom <= TIMEOUT for stamp, _, _ in later[:first])
    # From then on, whatever answers an instant before odom returned is zero...
    stale = [command for command in later[first:] if command[0] < resumed[0]]
    assert all(_zero(command) for command in stale)
    # ... and every instant judged stale got one.
    assert {stamp for stamp in absent if stamp - last_odom > TIMEOUT} <= \
        {stamp for stamp, _, _ in stale}
    # Odom is back: each instant is answered with control again. Its answer is the last
    # command of its stamp: the watchdog may send a zero of an instant whose odom it has not
    # read yet, never after.
    back = controller.stamped(resumed)
    answers = {stamp: (u, w) for stamp, u, w in back}
    assert sorted(answers) == resumed
    assert all(answer != (0.0, 0.0) for answer in answers.values())
    assert abs(answers[resumed[-1]][0]) > 0.05  # resumed
    # A clean restart: the same inputs give the commands of the start (to the rounding of dt,
    # a difference of stamps further from zero).
    control = [command[1:] for command in back if not _zero(command)]
    np.testing.assert_allclose(control, [command[1:] for command in commands[:len(control)]],
                               rtol=0, atol=1e-9)
    assert 'sending zero' in output and 'inputs present' in output


def test_with_command_feedback_the_controller_steps_only_while_its_commands_are_applied():
    domain = domain_id(6)
    observer = Observer(domain)
    controller = SimTimeController(observer, domain, INPUT_TIMEOUT, 'command_feedback:=true',
                                   feedback=True)
    try:
        assert controller.matched()
        unapplied = controller.run(30)  # nobody applies the commands
        controller.set_echo(True)
        applied = controller.run(40)
        controller.set_echo(False)
        silent = controller.run(40)
        controller.set_echo(True)  # the robot answers again: a clean restart
        restarted = controller.run(40)
    finally:
        output = controller.stop()
        observer.close()
    instants = unapplied + applied + silent + restarted
    # The inputs are never stale: exactly one answer per instant, each in turn.
    assert [stamp for stamp, _, _ in controller.commands] == instants
    assert controller.echoed == applied + restarted
    # Zero, and nothing winds up, until the robot says it applied a command.
    assert all(_zero(command) for command in controller.stamped(unapplied))
    for phase in (applied, restarted):
        # Zero until then (the first echoed command is a zero), control from the first
        # instant after the robot's first word reaches the controller, within the timeout.
        commands = controller.stamped(phase)
        assert _zero(commands[0])
        control = [index for index, command in enumerate(commands) if not _zero(command)]
        assert control
        first = control[0]
        assert 0 < commands[first][0] - phase[0] <= TIMEOUT
        assert not any(_zero(command) for command in commands[first:])  # controlling
        assert abs(commands[-1][1]) > 0.05
    # No word from the robot for longer than input_timeout: zero again.
    commands = controller.stamped(silent)
    zeros = [index for index, command in enumerate(commands) if _zero(command)]
    assert zeros
    first = zeros[0]
    assert TIMEOUT <= commands[first][0] - applied[-1] <= TIMEOUT + STEP
    assert all(_zero(command) for command in commands[first:])
    assert output.count('waiting for the robot to apply cmd_vel') == 1, output  # INFO, once
    assert 'sending zero: the robot applies no cmd_vel' in output, output  # WARN: it stopped
    assert 'inputs present: controlling' in output, output
    assert_gone([controller.process.pid])


@pytest.mark.parametrize('content,expected', [
    ('dynamic_controller:\n  ros__parameters:\n    k1: [-1.0, 14.0]\n', "'k1' must be >="),
    ('/**:\n  ros__parameters:\n    control_period: 0.01\n', 'diverge at control_period 0.01'),
    ('dynamic_controller:\n  ros__parameters:\n    mode: pid\n', "'mode' must be one of"),
    ('dynamic_controller: [\n', 'cannot start'),
    ('dynamic_controller:\n  ros__parameters:\n    max_linear: 0.5\n',
     "'max_linear' was renamed: use"),
    ('/**:\n  ros__parameters:\n    cmd_vel_depth: 1\n', "'cmd_vel_depth' was renamed: use "
     'qos_overrides./cmd_vel.<publisher|subscription>.depth'),
    ('dynamic_controller:\n  ros__parameters:\n    qos_overrides:\n      /odom:\n'
     '        subscription: {reliability: sometimes}\n',
     'QoS override of odom: Unexpected QoS override for policy `reliability`: `sometimes`'),
    ('dynamic_controller:\n  ros__parameters:\n    qos_overrides:\n      /cmd_vel:\n'
     '        publisher: {depth: 0}\n',
     'QoS override of cmd_vel: depth must be 1-10000 for keep_last, not 0'),
])
def test_bad_parameter_file_gives_one_error_line(tmp_path, content, expected):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    assert expected in refused_start(
        python_module('wmr_backstepping.nodes.dynamic_controller', '--ros-args',
                      '--params-file', str(path)), domain_id(4))


def test_a_qos_override_of_no_endpoint_is_refused(tmp_path):
    # ROS 2's overrides name the fully resolved topic: in a namespace, /odom is no topic of
    # the node's, and would configure nothing.
    path = tmp_path / 'qos.yaml'
    path.write_text('/**/kinematic_controller:\n  ros__parameters:\n    qos_overrides:\n'
                    '      /odom:\n        subscription: {reliability: best_effort}\n')
    result = subprocess.run(
        python_module('wmr_backstepping.nodes.kinematic_controller', '--ros-args',
                      '--params-file', str(path), '-r', '__ns:=/robot1'),
        env=environment(domain_id(4)), capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr + result.stdout
    assert result.stderr.strip().splitlines()[-1] == (
        '[kinematic_controller] error: /robot1/kinematic_controller: QoS override(s) of no '
        'endpoint of this node: qos_overrides./odom.subscription.reliability (did you mean '
        'qos_overrides./robot1/odom.subscription.reliability?) (it overrides only '
        'qos_overrides./robot1/odom.subscription; topics are fully resolved, namespace '
        'included)'), result.stderr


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

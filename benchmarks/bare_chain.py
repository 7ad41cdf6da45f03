"""
The floor of the lock-step topic contract: the graph's four processes with no computation.

``python benchmarks/bare_chain.py [--duration S] [--executor E] [--robots N]`` starts four
bare rclpy processes with the graph's node names, topics, message types, QoS, rates and
executor, and prints the same timing statistics as ``sim_plant`` (``stats_file``). With
``--robots N`` > 1 it is the floor of ``wmr_launch sim --robots N``: one plant process
holding N robot channels (topics ``robotK/odom``, ``robotK/cmd_vel``, ...; one ``/clock``)
that advances once every robot's ``cmd_vel`` of the instant has arrived (each robot its own
expiry and resend), and per robot the three other processes in the namespace ``/robotK``.
One step:

- ``sim_plant`` (wall clock) publishes ``odom`` stamped with its instant, then, on
  the 20 ms grid, ``/clock`` (published for the next instant before it advances),
  ``disturbance`` and ``joint_states``; it advances one 5 ms period when the ``cmd_vel``
  carrying its last odom's stamp arrives (on a wall-clock timeout, 0.1 s until the first
  answer, 2 s after, it sends the same odom again; counted);
- ``trajectory_generator`` (sim time) publishes a 5-point ``reference`` once per clock
  value, from a timer of one control period on the node clock (as the graph does);
- ``kinematic_controller`` (sim time) answers each ``odom`` with ``velocity_reference``
  of the same stamp and takes ``reference``;
- ``dynamic_controller`` (sim time) answers each ``velocity_reference``, paired with the
  ``odom`` of the same stamp, with ``cmd_vel`` and ``force_estimate``.

Messages are built once and only their stamps change: no model, no controller, no
parameters beyond ``use_sim_time``. The real-time factor and the ``odom -> cmd_vel``
latency are taken where ``sim_plant`` takes them. Each process is a separate Python
process (``--role``) in its own session, all stopped (process group) at the end.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional

from wmr_backstepping.runtime.lockstep import percentiles

#: Control period [ns] (``control_period`` 5 ms).
PERIOD_NS = 5000000

#: Steps per ``clock_period``, ``disturbance_period`` and ``joint_states_period`` (20 ms).
EVERY = 4

#: Points of a reference (the stamp's and ``preview_steps`` = 4 more).
POINTS = 5

#: Wall time the plant waits for an answer before it sends the same odom again
#: (``lock_step_timeout``).
TIMEOUT = 2.0

#: Until the first answer, the same odom is sent again after this long (as sim_plant) [s].
FIRST_TIMEOUT = 0.1

#: Roles in start order, the plant (whose exit ends the run) last.
ROLES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant')

_NS = 1000000000


def _sim_time_overrides():
    from rclpy.parameter import Parameter

    return [Parameter('use_sim_time', Parameter.Type.BOOL, True)]


def _stamped(message_type, frame_id: str):
    message = message_type()
    message.header.frame_id = frame_id
    return message


def robot_names(robots: int) -> List[str]:
    """
    Return the robots' names, as ``wmr_launch sim --robots N`` gives them.

    :param robots: how many robots
    :returns: ``['']`` (no prefix, no namespace) for one, else ``robot1`` ... ``robotN``
    """
    if robots <= 1:
        return ['']
    return ['robot{}'.format(k) for k in range(1, robots + 1)]


def make_plant(duration: float, stats_file: str, robots: int = 1):
    """
    Build the bare plant: the handshake, the publications on their grids, no model.

    :param duration: simulated time after which it writes the statistics and shuts down [s]
    :param stats_file: where the statistics go (JSON, the keys of ``sim_plant``'s)
    :param robots: robot channels (topics ``robotK/...`` when more than one)
    :returns: the node
    """
    from geometry_msgs.msg import TwistStamped, WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import JointState

    from wmr_backstepping.nodes.sim_plant import ODOM_QOS  # the graph's odom QoS

    class BareChannel:
        """One robot of the bare plant: its topics, messages and handshake."""

        def __init__(self, node: Node, name: str) -> None:
            prefix = name + '/' if name else ''
            self.node = node
            self.odom_topic = prefix + 'odom'
            self.cmd_vel_topic = prefix + 'cmd_vel'
            node.create_subscription(TwistStamped, self.cmd_vel_topic, self._on_cmd, 10)
            self.odom_pub = node.create_publisher(Odometry, self.odom_topic, ODOM_QOS)
            self.joint_pub = node.create_publisher(JointState, prefix + 'joint_states', 10)
            self.disturbance_pub = node.create_publisher(
                WrenchStamped, prefix + 'disturbance', 10)
            self.odom = _stamped(Odometry, prefix + 'odom')
            self.odom.child_frame_id = prefix + 'base_link'
            self.joints = JointState(name=['left_wheel_joint', 'right_wheel_joint'],
                                     position=[0.0, 0.0], velocity=[0.0, 0.0])
            self.disturbance = _stamped(WrenchStamped, prefix + 'base_link')
            self.awaited: Optional[tuple] = None
            self.sent_wall = 0.0
            self.answered = False
            self.latencies: List[float] = []
            self.expiries: List[float] = []  # instants whose answer did not come [s]
            self.stale = 0

        def _on_cmd(self, msg) -> None:
            wall = time.monotonic()
            stamp = msg.header.stamp
            if self.awaited is None or (stamp.sec, stamp.nanosec) != self.awaited:
                self.stale += 1
                return
            self.awaited = None
            self.answered = True
            self.latencies.append(wall - self.sent_wall)
            self.node.answered(wall)

        def publish_odom(self, sec: int, nanosec: int) -> None:
            stamp = self.odom.header.stamp
            stamp.sec, stamp.nanosec = sec, nanosec
            self.odom_pub.publish(self.odom)
            self.awaited = (sec, nanosec)
            self.sent_wall = time.monotonic()

        def publish_sensors(self, sec: int, nanosec: int) -> None:
            for message, publisher in ((self.disturbance, self.disturbance_pub),
                                       (self.joints, self.joint_pub)):
                message.header.stamp.sec, message.header.stamp.nanosec = sec, nanosec
                publisher.publish(message)

        def ready(self) -> bool:
            # The graph's sim_plant: odom's writer matches every reader the graph shows.
            subscribers = self.node.get_subscriptions_info_by_topic(self.odom_topic)
            return bool(subscribers) and self.node.count_publishers(self.cmd_vel_topic) > 0 \
                and self.odom_pub.get_subscription_count() >= len(subscribers)

        def expired(self, wall: float) -> bool:
            timeout = TIMEOUT if self.answered else FIRST_TIMEOUT
            if self.awaited is None or wall - self.sent_wall <= timeout:
                return False
            self.expiries.append(self.awaited[0] + self.awaited[1] / _NS)
            self.sent_wall = wall
            return True

    class BarePlant(Node):
        """The lock-step plant without a plant, for one robot or several."""

        def __init__(self) -> None:
            super().__init__('sim_plant')
            self.steps = int(round(duration * _NS / PERIOD_NS))
            self.step = 0
            self.channels = [BareChannel(self, name) for name in robot_names(robots)]
            self.clock_pub = self.create_publisher(
                ClockMsg, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            self.clock = ClockMsg()
            self.clock_step = -1
            self.started_wall: Optional[float] = None
            self.finished_wall: Optional[float] = None
            self.first_answer_wall: Optional[float] = None
            self.create_timer(0.01, self._watch, clock=Clock(clock_type=ClockType.STEADY_TIME))

        def answered(self, wall: float) -> None:
            if self.first_answer_wall is None:
                self.first_answer_wall = wall
            # The last robot's answer of the instant moves them all (as sim_plant).
            if not any(channel.awaited is not None for channel in self.channels):
                self._advance()

        def _advance(self) -> None:
            if self.finished_wall is not None:
                return
            self._publish_clock(self.step + 1)
            self.step += 1
            if self.step >= self.steps:
                self._finish()
                return
            self._publish_measurement()

        def _publish_measurement(self) -> None:
            sec, nanosec = divmod(self.step * PERIOD_NS, _NS)
            for channel in self.channels:  # odom first: it is what the controllers answer
                channel.publish_odom(sec, nanosec)
            self._publish_clock(self.step)
            if self.step % EVERY == 0:
                for channel in self.channels:
                    channel.publish_sensors(sec, nanosec)

        def _publish_clock(self, step: int) -> None:
            if step > self.clock_step and step % EVERY == 0:
                self.clock_step = step
                self.clock.clock.sec, self.clock.clock.nanosec = divmod(step * PERIOD_NS, _NS)
                self.clock_pub.publish(self.clock)

        def _watch(self) -> None:
            if self.finished_wall is not None:
                return
            if self.started_wall is None:
                if all(channel.ready() for channel in self.channels):
                    self.started_wall = time.monotonic()
                    self._publish_measurement()
                return
            clock_sent = False
            for channel in self.channels:
                if not channel.expired(time.monotonic()):
                    continue
                # As the graph's plant: that odom (and /clock, once) again, the wait anew.
                if self.clock_step >= 0 and not clock_sent:
                    self.clock_pub.publish(self.clock)
                    clock_sent = True
                channel.odom_pub.publish(channel.odom)

        def _finish(self) -> None:
            self.finished_wall = time.monotonic()
            wall = self.finished_wall - self.started_wall
            simulated = self.step * PERIOD_NS / _NS
            running = self.finished_wall - (self.first_answer_wall or self.finished_wall)
            count = len(self.channels)
            expiries = sorted(t for channel in self.channels for t in channel.expiries)
            stats = {'simulated_s': simulated, 'wall_s': wall,
                     'real_time_factor': simulated / wall,
                     'steady_real_time_factor': (simulated - PERIOD_NS / _NS) / running
                     if running > 0 else float('inf'), 'steps': self.step,
                     'robots': count, 'robot_steps_per_s': count * self.step / wall,
                     'lock_step_timeouts': len(expiries), 'timeout_instants': expiries,
                     'stale_commands': sum(channel.stale for channel in self.channels),
                     'odom_to_cmd_vel': percentiles(
                         [x for channel in self.channels for x in channel.latencies])}
            with open(stats_file, 'w', encoding='utf-8') as stream:
                json.dump(stats, stream, indent=2)
            self.context.try_shutdown()

    return BarePlant()


def make_trajectory(namespace: str = ''):
    """
    Build the bare trajectory generator: a 5-point reference once per clock value.

    :param namespace: the node's namespace (a robot's, ``/robotK``; '' = none)
    :returns: the node
    """
    from geometry_msgs.msg import Transform, Twist
    from rclpy.node import Node
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    class BareTrajectory(Node):
        """A fixed reference, restamped."""

        def __init__(self) -> None:
            super().__init__('trajectory_generator', namespace=namespace or None,
                             parameter_overrides=_sim_time_overrides())
            self.publisher = self.create_publisher(MultiDOFJointTrajectory, 'reference', 10)
            self.message = _stamped(MultiDOFJointTrajectory, 'odom')
            self.message.joint_names = ['h']
            for index in range(POINTS):
                point = MultiDOFJointTrajectoryPoint(
                    transforms=[Transform()], velocities=[Twist()], accelerations=[Twist()])
                point.time_from_start.nanosec = index * PERIOD_NS
                self.message.points.append(point)
            self.last: Optional[int] = None
            self.create_timer(PERIOD_NS / _NS, self._tick)

        def _tick(self) -> None:
            nanoseconds = self.get_clock().now().nanoseconds
            if nanoseconds == self.last:  # the timer catching up after a 20 ms clock step
                return
            self.last = nanoseconds
            stamp = self.message.header.stamp
            stamp.sec, stamp.nanosec = divmod(nanoseconds, _NS)
            self.publisher.publish(self.message)

    return BareTrajectory()


def make_kinematic(namespace: str = ''):
    """
    Build the bare kinematic controller: each odom answered at once, same stamp.

    :param namespace: the node's namespace (a robot's, ``/robotK``; '' = none)
    :returns: the node
    """
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    class BareKinematic(Node):
        """Relay odom -> velocity_reference."""

        def __init__(self) -> None:
            super().__init__('kinematic_controller', namespace=namespace or None,
                             parameter_overrides=_sim_time_overrides())
            self.publisher = self.create_publisher(TwistStamped, 'velocity_reference', 10)
            self.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_reference,
                                     10)
            self.create_subscription(Odometry, 'odom', self._on_odom, 10)
            self.answer = _stamped(TwistStamped, 'base_link')
            self.reference = None

        def _on_reference(self, msg) -> None:
            self.reference = msg

        def _on_odom(self, msg) -> None:
            self.answer.header.stamp = msg.header.stamp
            self.publisher.publish(self.answer)

    return BareKinematic()


def make_dynamic(namespace: str = ''):
    """
    Build the bare dynamic controller: each velocity_reference paired with its odom.

    :param namespace: the node's namespace (a robot's, ``/robotK``; '' = none)
    :returns: the node
    """
    from geometry_msgs.msg import TwistStamped, WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    class BareDynamic(Node):
        """Relay (odom, velocity_reference) of one stamp -> cmd_vel, force_estimate."""

        def __init__(self) -> None:
            super().__init__('dynamic_controller', namespace=namespace or None,
                             parameter_overrides=_sim_time_overrides())
            self.cmd_pub = self.create_publisher(TwistStamped, 'cmd_vel', 10)
            self.force_pub = self.create_publisher(WrenchStamped, 'force_estimate', 10)
            self.create_subscription(Odometry, 'odom', self._on_odom, 10)
            self.create_subscription(TwistStamped, 'velocity_reference', self._on_reference,
                                     10)
            self.cmd = _stamped(TwistStamped, 'base_link')
            self.force = _stamped(WrenchStamped, 'base_link')
            self.odoms = set()
            self.references = set()

        def _pair(self, stamp, mine: set, theirs: set) -> None:
            key = (stamp.sec, stamp.nanosec)
            if key not in theirs:
                if len(mine) > 100:  # unanswered instants (a timeout): forget them
                    mine.clear()
                mine.add(key)
                return
            theirs.discard(key)
            self.cmd.header.stamp = stamp
            self.cmd_pub.publish(self.cmd)
            self.force.header.stamp = stamp
            self.force_pub.publish(self.force)

        def _on_odom(self, msg) -> None:
            self._pair(msg.header.stamp, self.odoms, self.references)

        def _on_reference(self, msg) -> None:
            self._pair(msg.header.stamp, self.references, self.odoms)

    return BareDynamic()


def serve(role: str, executor: str, duration: float, stats_file: str, robots: int = 1,
          namespace: str = '') -> int:
    """
    Run one process of the chain until its context shuts down.

    :param role: one of :data:`ROLES`
    :param executor: ``events`` (spun with ``spin_once`` as the nodes do) or
        ``single_threaded``
    :param duration: simulated time (the plant) [s]
    :param stats_file: statistics file (the plant)
    :param robots: robot channels (the plant)
    :param namespace: the node's namespace (the relays: a robot's, ``/robotK``; '' = none)
    :returns: exit status
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = None
    try:
        if role == 'sim_plant':
            node = make_plant(duration, stats_file, robots)
        else:
            node = {'trajectory_generator': make_trajectory,
                    'kinematic_controller': make_kinematic,
                    'dynamic_controller': make_dynamic}[role](namespace)
        if executor == 'events':
            from rclpy.experimental import EventsExecutor

            spinner = EventsExecutor(context=node.context)
            spinner.add_node(node)
            try:
                while node.context.ok():
                    spinner.spin_once(timeout_sec=1.0)
            finally:
                spinner.shutdown()
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if node is None or node.context.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run(duration: float, executor: str = 'events', domain: Optional[int] = None,
        timeout: Optional[float] = None, env: Optional[Dict[str, str]] = None,
        robots: int = 1) -> dict:
    """
    Run the bare chain once (3 N + 1 processes) and return the plant's statistics.

    With ``robots`` N > 1, as ``wmr_launch sim --robots N``: one plant process with the
    robot channels ``robot1`` ... ``robotN`` (topics ``robotK/odom``, ..., one ``/clock``)
    and, per robot, the three relay processes in the namespace ``/robotK``.

    :param duration: simulated time [s]
    :param executor: executor of every process
    :param domain: ROS_DOMAIN_ID of the processes (the environment's when None)
    :param timeout: wall-time limit [s] (10 x ``duration`` x ``robots`` + 60 when None)
    :param env: environment of the processes (this process's when None)
    :param robots: how many robots
    :returns: the statistics (keys of ``sim_plant``'s ``stats_file``)
    :raises RuntimeError: a process failed or the run took too long
    """
    from wmr_backstepping.tools.launcher import stop_all

    env = dict(os.environ if env is None else env)
    if domain is not None:
        env['ROS_DOMAIN_ID'] = str(domain)
    limit = duration * 10 * robots + 60 if timeout is None else timeout
    # Process name -> command-line tail: the relays of every robot, the plant last.
    commands: Dict[str, List[str]] = {}
    for name in robot_names(robots):
        for role in ROLES[:-1]:
            commands[name + '/' + role if name else role] = \
                ['--role', role, '--namespace', '/' + name if name else '']
    commands['sim_plant'] = ['--role', 'sim_plant', '--robots', str(robots)]
    processes: Dict[str, subprocess.Popen] = {}
    with tempfile.TemporaryDirectory(prefix='bare_chain_') as folder:
        stats_file = os.path.join(folder, 'stats.json')
        logs = {}
        try:
            for key, tail in commands.items():
                logs[key] = open(os.path.join(folder, key.replace('/', '.') + '.log'), 'w+',
                                 encoding='utf-8')
                processes[key] = subprocess.Popen(
                    [sys.executable, os.path.abspath(__file__)] + tail +
                    ['--executor', executor, '--duration', str(duration),
                     '--stats', stats_file],
                    env=env, stdout=subprocess.DEVNULL, stderr=logs[key],
                    start_new_session=True)
            deadline = time.monotonic() + limit
            while processes['sim_plant'].poll() is None:
                failed = [r for r, p in processes.items() if p.poll() not in (None, 0)]
                if failed or time.monotonic() > deadline:
                    break
                time.sleep(0.05)
        finally:
            stop_all(processes)
            for stream in logs.values():
                stream.flush()
                stream.close()
        if not os.path.exists(stats_file):
            report = []
            for key in commands:
                path = os.path.join(folder, key.replace('/', '.') + '.log')
                tail = []
                if os.path.exists(path):
                    with open(path, encoding='utf-8') as stream:
                        tail = stream.read().strip().splitlines()[-3:]
                report.append('{} (status {}): {}'.format(
                    key, processes[key].returncode if key in processes else '-',
                    ' / '.join(tail)))
            raise RuntimeError('bare chain produced no statistics: ' + '; '.join(report))
        with open(stats_file, encoding='utf-8') as stream:
            return json.load(stream)


def main() -> int:
    """
    Run the chain (or, with ``--role``, one of its processes).

    :returns: exit status
    """
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='simulated seconds')
    parser.add_argument('--executor', choices=('events', 'single_threaded'),
                        default='events', help='executor of every process')
    parser.add_argument('--robots', type=int, default=1,
                        help='robots (one plant, three relays per robot in /robotK)')
    parser.add_argument('--role', choices=ROLES, help=argparse.SUPPRESS)
    parser.add_argument('--namespace', default='', help=argparse.SUPPRESS)
    parser.add_argument('--stats', default='', help=argparse.SUPPRESS)
    options = parser.parse_args()
    if options.robots < 1:
        parser.error('--robots must be at least 1')
    if options.role:
        return serve(options.role, options.executor, options.duration, options.stats,
                     options.robots, options.namespace)
    stats = run(options.duration, options.executor, robots=options.robots)
    latency = stats['odom_to_cmd_vel']
    print('bare chain, {}, {} robot(s): {:.1f} s simulated in {:.2f} s: real-time factor '
          '{:.2f} ({:.0f} robot-steps/s); odom -> cmd_vel p50 {:.3f} ms, p99 {:.3f} ms, max '
          '{:.2f} ms ({} answers, {} timeouts)'.format(
              options.executor, stats['robots'], stats['simulated_s'], stats['wall_s'],
              stats['real_time_factor'], stats['robot_steps_per_s'], latency['p50_ms'],
              latency['p99_ms'], latency['max_ms'], latency['count'],
              stats['lock_step_timeouts']))
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""
``sim_plant``: the simulated robots, ``cmd_vel`` -> ``odom``, ``joint_states``, ``disturbance``.

An adapter around :class:`~wmr_backstepping.runtime.plant.Plant` (the pure simulator's
plant), or with ``engine: mujoco`` around
:class:`~wmr_backstepping.runtime.engine.EnginePlant` (the robot in the MuJoCo physics
engine), one per robot. With ``robots`` empty it simulates one robot on ``odom``,
``cmd_vel``, ...; with ``robots: [robot1, robot2, ...]`` each robot has its own topics
``<robot>/odom``, ``<robot>/cmd_vel``, ... and frames ``<robot>/odom``,
``<robot>/base_link``, like one simulator serving many robots. It can own time
(``publish_clock``: one ``/clock`` for them all, the other nodes use sim time). In lock-step
it advances every robot one ``control_period`` only once the ``cmd_vel`` stamped with its
last ``odom``'s stamp has arrived for every robot (or after ``lock_step_timeout`` of wall
time, reported every time, that robot's odom is sent again), so the closed loops across
processes are deterministic under any load; otherwise it runs on the wall clock. With
``duration`` > 0 the plant ends the scenario (and exits) when it is reached.
"""

import dataclasses
import json
import math
import re
import sys
from typing import Any, Dict, List, Optional

from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import SIM_PLANT
from wmr_backstepping.core.disturbance import PushedLoad
from wmr_backstepping.core.model import RobotState
from wmr_backstepping.messages.conversions import (
    command_velocities, fill_odometry, from_seconds, joint_state, odometry_message, to_seconds,
    wrench_stamped)
from wmr_backstepping.nodes.clocks import SteadyClock
from wmr_backstepping.nodes.odom_tf import OdomBroadcaster
from wmr_backstepping.nodes.parameters import builds, declare_parameters
from wmr_backstepping.nodes.process import run_node
from wmr_backstepping.runtime.engine import make_plant
from wmr_backstepping.runtime.lockstep import crossed, LockStep, percentiles
from wmr_backstepping.runtime.plant import Measurement, PlantConfig, PlantDiverged


#: odom keeps its last 1000 messages (5 s at 200 Hz) for late readers: a recorder or viewer
#: whose reader matches this writer after the run started (the plant sees only that the
#: reader exists) still gets every odom from t = 0 when it asks for transient local, as
#: the recorder does. Volatile readers (the controllers) are unaffected.
ODOM_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: At the end of a run, wait at most this long, in all, for every reader to acknowledge
#: [s, wall]: a reader learns that it missed a sample (a full socket buffer on a busy
#: machine) from the writer's next heartbeat, every 3 s by Fast DDS's default, and the
#: repair follows.
FINAL_ACK_WAIT = 10.0
#: ... and a reader of a node named in ``wait_for_nodes`` (a recorder, a test's observer),
#: which asked for the whole run, as long as this while that node is still in the graph
#: [s, wall]: a starved process takes several heartbeats to be repaired of a backlog.
NAMED_ACK_WAIT = 120.0
#: The slice of one wait for acknowledgements between two looks at the graph [s, wall].
ACK_POLL = 0.5

#: A robot name: ROS name tokens separated by '/', used as a namespace and a tf prefix.
_ROBOT_NAME = re.compile(r'^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$')


def robot_poses(values: Dict[str, Any]) -> List[RobotState]:
    """
    Return the initial state of each robot (one when ``robots`` is empty).

    :param values: parameter values
    :returns: the states, in the order of ``robots``
    :raises ValueError: ``initial_poses`` does not hold one [x, y, yaw] per robot
    """
    count = max(1, len(values['robots']))
    poses = list(values['initial_poses'])
    if not poses:
        return [scenario.initial_state(values)] * count
    if len(poses) != 3 * count:
        raise ValueError('initial_poses must hold one [x, y, yaw] per robot, flattened: {} '
                         'values for {} robot(s), got {}'.format(3 * count, count, len(poses)))
    return [RobotState(*poses[3 * k:3 * k + 3]) for k in range(count)]


def check_plant(values: Dict[str, Any]) -> None:
    """
    Check a whole parameter set of the plant.

    :param values: parameter values
    :raises ValueError: a bad combination
    """
    if values['lock_step'] and not values['cmd_vel_stamped']:
        raise ValueError('lock_step needs cmd_vel_stamped: true (a plain Twist carries no '
                         'stamp to match with the odom it answers)')
    robots = values['robots']
    for name in robots:
        if not _ROBOT_NAME.match(name):
            raise ValueError('robots: {!r} is not a relative ROS name (letters, digits, _, '
                             'tokens separated by /)'.format(name))
    if len(set(robots)) != len(robots):
        raise ValueError('robots must not name a robot twice: {}'.format(robots))
    robot_poses(values)
    scenario.plant_config(values)
    scenario.check_engine(values)


class RobotChannel:
    """
    One simulated robot of the plant: its model, topics, lock-step handshake and messages.

    :param node: the plant node (it creates the publishers and the subscription)
    :param name: the robot's name, prefix of its topics and frames; '' = no prefix
    :param config: what the robot is
    :param values: the plant's parameter values
    :param odom_tf: the plant's ``/tf`` broadcaster (each odometry's pose, prefixed frames)
    """

    def __init__(self, node: Node, name: str, config: PlantConfig,
                 values: Dict[str, Any], odom_tf: OdomBroadcaster) -> None:
        self.name = name
        self.odom_tf = odom_tf
        prefix = name + '/' if name else ''
        self.load = PushedLoad(config.disturbance)
        self.plant = make_plant(dataclasses.replace(config, disturbance=self.load),
                                values['engine'], values['control_period'])
        self.lock_step: Optional[LockStep] = None
        if values['lock_step']:
            self.lock_step = LockStep(values['lock_step_timeout'])
        self.odom_topic = prefix + 'odom'
        self.cmd_vel_topic = prefix + 'cmd_vel'
        self.base_frame_id = prefix + values['base_frame_id']
        self.subscription = node.create_subscription(
            TwistStamped if values['cmd_vel_stamped'] else Twist, self.cmd_vel_topic,
            self._on_cmd, 10)
        # A push (web_planner, a test): force.x along the heading [N], torque.z [N m]; zero
        # removes it. Added to the configured load from the next integration step.
        self.push_subscription = node.create_subscription(
            WrenchStamped, prefix + 'push', self._on_push, 10)
        self._node = node
        self.odom_pub = node.create_publisher(Odometry, self.odom_topic, ODOM_QOS)
        self.joint_pub = node.create_publisher(JointState, prefix + 'joint_states', 10)
        self.disturbance_pub = node.create_publisher(WrenchStamped, prefix + 'disturbance', 10)
        # One odom message, refilled at every instant (the last one sent again on an expiry).
        self.odom = odometry_message(from_seconds(0.0), self.plant.state,
                                     prefix + values['odom_frame_id'], self.base_frame_id)
        self.disturbance_sent: Optional[tuple] = None  # last published load
        self.braking = False

    @property
    def label(self) -> str:
        """Return the robot's name for log lines ('' for the single unnamed robot)."""
        return '{}: '.format(self.name) if self.name else ''

    def _on_cmd(self, msg) -> None:
        self._node._on_cmd(msg, self)

    def _on_push(self, msg: WrenchStamped) -> None:
        push = (msg.wrench.force.x, msg.wrench.torque.z)
        if not all(math.isfinite(value) for value in push):
            self._node.get_logger().warning('{}refusing a non-finite push {}'.format(
                self.label, push), throttle_duration_sec=2.0)
            return
        if push != self.load.push:
            self._node.get_logger().info('{}push: force {:g} N, torque {:g} N m'.format(
                self.label, *push))
        self.load.push = push

    def publish_odom(self, stamp, measurement: Measurement, wall: float) -> None:
        """
        Publish the odometry of this instant (kept: sent again on an expiry).

        :param stamp: the instant's stamp
        :param measurement: what the sensors report
        :param wall: the wall time now [s]
        """
        self.odom_pub.publish(fill_odometry(self.odom, stamp, measurement.state))
        if self.lock_step is not None:
            self.lock_step.sent(to_seconds(stamp), wall)
        self.odom_tf.send(self.odom)  # after the odom: off the odom -> cmd_vel path

    def publish_sensors(self, stamp, measurement: Measurement, load_due: bool,
                        joints_due: bool, joints: List[str]) -> None:
        """
        Publish the true load (when due or changed) and the wheel states (when due).

        :param stamp: the instant's stamp
        :param measurement: what the sensors report
        :param load_due: the disturbance's publication period has come round
        :param joints_due: the joint states' publication period has come round
        :param joints: the wheel joint names
        """
        load = measurement.load
        if load != self.disturbance_sent or load_due:
            self.disturbance_sent = load
            self.disturbance_pub.publish(wrench_stamped(stamp, self.base_frame_id, *load))
        if joints_due:
            self.joint_pub.publish(joint_state(stamp, joints, measurement.wheel_angles,
                                               measurement.wheel_speeds))

    def publishers(self) -> list:
        """Return the publishers whose readers get the last instants at the end."""
        return [self.odom_pub, self.joint_pub, self.disturbance_pub]


class SimPlant(Node):
    """The simulated robots: their channels, the clock and the run's statistics."""

    def __init__(self, **node_options) -> None:
        super().__init__('sim_plant', **node_options)
        self.params = declare_parameters(self, SIM_PLANT, builds(check_plant))
        values = self.params.as_dict()
        self.period = values['control_period']
        self.step_index = 0
        self._joints = [values['left_wheel_joint'], values['right_wheel_joint']]
        base = scenario.plant_config(values)
        names = list(values['robots']) or ['']
        # One /tf for every robot: their frames are prefixed with their names.
        odom_tf = OdomBroadcaster(self, values['enable_odom_tf'])
        # Shared dynamics, disturbance and limits; each robot its pose and its noise.
        self.channels = [
            RobotChannel(self, name, dataclasses.replace(
                base, initial_state=pose, seed=base.seed + index), values, odom_tf)
            for index, (name, pose) in enumerate(zip(names, robot_poses(values)))]
        self.clock_pub = None
        self.clock_step = -1  # last control instant published on /clock
        # The last /clock sent (sent again on expiry); not `_clock`, which is rclpy's own.
        self._clock_message: Optional[ClockMsg] = None
        if values['publish_clock']:
            self.clock_pub = self.create_publisher(
                ClockMsg, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

        # The host's time of the lock-step expiry, the real-time loop and the run statistics.
        self.steady = SteadyClock()
        self.started_wall: Optional[float] = None
        self._first_answer_wall: Optional[float] = None  # the loop runs from here on
        self.finished = False
        #: Exit status of the process: 1 once the run was stopped by a diverged model.
        self.exit_status = 0
        if values['lock_step']:
            self.create_timer(0.01, self._lock_step_watch, clock=self.steady.ros_clock)
        else:
            self.create_timer(self.period, self._real_time_tick, clock=self.steady.ros_clock)
        mode = 'lock-step' if values['lock_step'] else 'real-time'
        for channel in self.channels:
            state = channel.plant.state
            self.get_logger().info('{}{} plant at ({:g}, {:g}), period {:g} s'.format(
                channel.label, mode, state.x, state.y, self.period))

    # -- time -----------------------------------------------------------------------------

    @property
    def sim_time(self) -> float:
        """Return the plant's time [s] (every robot's)."""
        return self.channels[0].plant.time

    def _stamp(self):
        if self.clock_pub is not None:
            return from_seconds(self.sim_time)
        return self.get_clock().now().to_msg()

    def _wall(self) -> float:
        return self.steady.now()

    def _crossed(self, every: float, step: Optional[int] = None) -> bool:
        return crossed(self.step_index if step is None else step, self.period, every)

    # -- commands -------------------------------------------------------------------------

    def _on_cmd(self, msg, channel: Optional[RobotChannel] = None) -> None:
        channel = channel or self.channels[0]
        handshake = channel.lock_step
        if handshake is not None:
            wall = self._wall()
            if not handshake.answers(to_seconds(msg.header.stamp), wall):
                return  # an answer to another instant: ignored
            if self._first_answer_wall is None:
                self._first_answer_wall = wall
            self._take(channel, command_velocities(msg))
            # The last robot's answer of the instant moves them all.
            if not any(other.lock_step.waiting for other in self.channels):
                self.advance()
            return
        self._take(channel, command_velocities(msg))

    def _take(self, channel: RobotChannel, command) -> None:
        if channel.plant.command(command) is None:
            self.get_logger().warning('{}refusing a non-finite cmd_vel {}'.format(
                channel.label, command), throttle_duration_sec=2.0)

    # -- stepping -------------------------------------------------------------------------

    def advance(self) -> None:
        """Advance every robot one control period and publish (answers, a tick, a timeout)."""
        if self.finished:
            return
        # Time moves on before the state does: the work /clock triggers (the trajectory
        # generator's tick, every node's time source) overlaps the integration instead of
        # competing with the odom -> cmd_vel path.
        self._publish_clock(self.step_index + 1)
        for channel in self.channels:
            try:
                channel.plant.advance(self.period)
            except PlantDiverged as exc:  # never out of the callback: stop the run, status 1
                self._diverged(channel, exc)
                return
        self.step_index += 1
        for channel in self.channels:
            if channel.plant.braking != channel.braking:
                channel.braking = channel.plant.braking
                if channel.braking:
                    self.get_logger().warning('{}no cmd_vel for {:g} s: braking'.format(
                        channel.label, self.params['cmd_vel_timeout']))
        self._publish_or_finish()

    def _diverged(self, channel: RobotChannel, exc: PlantDiverged) -> None:
        """Stop the run with one line naming the divergence (exit status 1)."""
        self.get_logger().error('{}{}: stopping the run'.format(channel.label, exc))
        self.exit_status = 1
        self._finish(stopped=True)

    def publish_measurement(self) -> None:
        """Publish what the sensors report now: odom, /clock, disturbance, joint_states."""
        stamp = self._stamp()
        measurements = []
        for channel in self.channels:
            try:
                measurements.append(channel.plant.measure())
            except PlantDiverged as exc:  # wheel angles beyond the floats: one line, status 1
                self._diverged(channel, exc)
                return
        # odom first: it is what the controllers answer.
        for channel, measurement in zip(self.channels, measurements):
            channel.publish_odom(stamp, measurement, self._wall())
        self._publish_clock(self.step_index)
        load_due = self._crossed(self.params['disturbance_period'])
        joints_due = self._crossed(self.params['joint_states_period'])
        for channel, measurement in zip(self.channels, measurements):
            channel.publish_sensors(stamp, measurement, load_due, joints_due, self._joints)

    def _publish_clock(self, step: int) -> None:
        """Publish ``/clock`` at control instant ``step``, once, on its grid, when owning time."""
        if self.clock_pub is not None and step > self.clock_step and \
                self._crossed(self.params['clock_period'], step):
            self.clock_step = step
            self._clock_message = ClockMsg(clock=from_seconds(step * self.period))
            self.clock_pub.publish(self._clock_message)

    def _elapsed_wall(self) -> float:
        """Return the wall time since the run started [s] (0 before)."""
        return self._wall() - (self.started_wall or self._wall())

    def _report_progress(self) -> None:
        period = self.params['progress_period']
        if period > 0.0 and self.step_index > 0 and self._crossed(period):
            duration = self.params['duration']
            self.get_logger().info('progress: {:5.1f} / {} s simulated ({:.0f} s wall)'.format(
                self.sim_time, '{:g}'.format(duration) if duration > 0.0 else '-',
                self._elapsed_wall()))

    def _publish_or_finish(self) -> None:
        self._report_progress()
        duration = self.params['duration']
        if duration > 0.0 and self.sim_time >= duration - 1e-9:
            self._finish()
            return
        self.publish_measurement()

    def statistics(self) -> Dict[str, Any]:
        """Return the timing of the run: real-time factor, lock-step latencies and expiries."""
        wall = self._elapsed_wall()
        handshakes = [channel.lock_step for channel in self.channels
                      if channel.lock_step is not None]
        # Once the loop runs: without the start-up, where the graph may still be connecting.
        running = self._wall() - (self._first_answer_wall or self._wall())
        robots = len(self.channels)
        return {'simulated_s': self.sim_time, 'wall_s': wall,
                'real_time_factor': self.sim_time / wall if wall > 0 else math.inf,
                'steady_real_time_factor': (self.sim_time - self.period) / running
                if running > 0 else math.inf,
                'steps': self.step_index,
                'robots': robots,
                'robot_steps_per_s': robots * self.step_index / wall if wall > 0 else math.inf,
                'lock_step_timeouts': sum(len(h.expiries) for h in handshakes),
                'stale_commands': sum(h.stale for h in handshakes),
                'odom_to_cmd_vel': percentiles([latency for h in handshakes
                                                for latency in h.latencies])}

    def _finish(self, stopped: bool = False) -> None:
        self.finished = True
        stats = self.statistics()
        latency = stats['odom_to_cmd_vel']
        robots = '' if stats['robots'] == 1 else ' for {} robots ({:.0f} robot-steps/s)'.format(
            stats['robots'], stats['robot_steps_per_s'])
        self.get_logger().info(
            'scenario {}: {:.1f} s simulated in {:.1f} s (x{:.1f}){}; odom->cmd_vel '
            'p50 {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms; {} lock-step timeouts'.format(
                'stopped' if stopped else 'complete', self.sim_time, stats['wall_s'],
                stats['real_time_factor'], robots, latency.get('p50_ms', 0.0),
                latency.get('p99_ms', 0.0), latency.get('max_ms', 0.0),
                stats['lock_step_timeouts']))
        if self.params['stats_file']:
            with open(self.params['stats_file'], 'w', encoding='utf-8') as stream:
                json.dump(stats, stream, indent=2)
        # Recorders and viewers get the last instants before the writers go away: a
        # reliable writer that exits drops what its slower readers have not acknowledged.
        # The deadlines run from the end's start for all of them: a reader that died costs
        # them once (and one ACK_POLL slice per further topic), not once per topic.
        start = self._wall()
        for channel in self.channels:
            for publisher in channel.publishers():
                if not self._wait_for_acks(publisher, start):
                    self.get_logger().warning('{}a reader of {} did not acknowledge the last '
                                              'samples within {:g} s of the end'.format(
                                                  channel.label, publisher.topic_name,
                                                  self._wall() - start))
        # End the run: spin returns in every node of this context (a clean exit 0).
        self.context.try_shutdown()

    def _wait_for_acks(self, publisher, start: float) -> bool:
        """
        Wait until the publisher's readers acknowledged all, within the end's deadlines.

        :param publisher: one of a channel's publishers
        :param start: when the end began [s, wall]
        :returns: whether every reader acknowledged
        """
        named = set(self.params['wait_for_nodes'])
        while True:
            if publisher.wait_for_all_acked(Duration(seconds=ACK_POLL)):
                return True
            waited = self._wall() - start
            if waited < FINAL_ACK_WAIT:
                continue
            readers = {info.node_name for info in
                       self.get_subscriptions_info_by_topic(publisher.topic_name)}
            if waited >= NAMED_ACK_WAIT or not readers & named:
                return False

    def _connected(self, channel: RobotChannel) -> bool:
        """Whether a robot's controllers (and every node in ``wait_for_nodes``) are connected."""
        subscribers = self.get_subscriptions_info_by_topic(channel.odom_topic)
        if not subscribers or self.count_publishers(channel.cmd_vel_topic) == 0:
            return False
        # Every odom reader the graph shows is matched by this writer: the first odom
        # reaches them all.
        if channel.odom_pub.get_subscription_count() < len(subscribers):
            return False
        return set(self.params['wait_for_nodes']) <= {info.node_name for info in subscribers}

    def _ready(self) -> bool:
        """Whether every robot's controllers (and ``wait_for_nodes``) are connected."""
        if self.clock_pub is not None and self.clock_pub.get_subscription_count() < len(
                self.get_subscriptions_info_by_topic('/clock')):
            # As for odom: a /clock reader the graph shows but this writer has not matched
            # yet would miss the first instants (a recorder or an observer from t = 0).
            return False
        return all(self._connected(channel) for channel in self.channels)

    def _lock_step_watch(self) -> None:
        if self.started_wall is None:
            if not self._ready():
                return
            self.started_wall = self._wall()
            self.get_logger().info('controllers connected: starting lock-step')
            self._publish_or_finish()
            return
        clock_sent = False
        for channel in self.channels:
            handshake = channel.lock_step
            answered = handshake.answered
            instant = handshake.expired(self._wall())
            if instant is None:
                continue
            self.get_logger().warning(
                '{}no cmd_vel stamped {:.3f} s within {:g} s{}: sending that odom again ({} '
                'expiries so far)'.format(
                    channel.label, instant,
                    handshake.timeout if answered else handshake.first_timeout,
                    '' if answered else ' (graph still connecting)',
                    len(handshake.expiries)))
            if self._clock_message is not None and not clock_sent:
                # The clock too: a node that missed it has no reference for this instant.
                self.clock_pub.publish(self._clock_message)
                clock_sent = True
            channel.odom_pub.publish(channel.odom)

    def _real_time_tick(self) -> None:
        if self.started_wall is None:
            self.started_wall = self._wall()
            self._publish_or_finish()
            return
        self.advance()


#: The node class, for running several nodes in one process.
NODE_CLASS = SimPlant


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(SimPlant, args, 'sim_plant', __doc__, SIM_PLANT))


if __name__ == '__main__':
    main()

"""
``sim_plant``: the simulated robot, ``cmd_vel`` -> ``odom``, ``joint_states``, ``disturbance``.

An adapter around :class:`~wmr_backstepping.runtime.plant.Plant` (the pure simulator's
plant). It can own time (``publish_clock``: ``/clock``, the other nodes use sim time). In
lock-step it advances one ``control_period`` only once the ``cmd_vel`` stamped with its last
``odom``'s stamp has arrived (or after ``lock_step_timeout`` of wall time, reported every
time), so the closed loop across processes is deterministic under any load; otherwise it
runs on the wall clock. With ``duration`` > 0 the plant ends the scenario (and exits) when
it is reached.
"""

import json
import math
import sys
import time
from typing import Any, Dict, List, Optional

from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import SIM_PLANT
from wmr_backstepping.messages.conversions import (
    command_velocities, fill_odometry, from_seconds, joint_state, odometry_message, to_seconds,
    wrench_stamped)
from wmr_backstepping.nodes.common import builds, declare_parameters, run_node
from wmr_backstepping.runtime.lockstep import crossed, LockStep, percentiles
from wmr_backstepping.runtime.plant import Plant, PlantDiverged


#: odom keeps its last 1000 messages (5 s at 200 Hz) for late readers: a recorder or viewer
#: whose reader matches this writer after the run started (the plant sees only that the
#: reader exists) still gets every odom from t = 0 when it asks for transient local, as
#: the recorder does. Volatile readers (the controllers) are unaffected.
ODOM_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


#: At the end of a run, wait at most this long for every reader to acknowledge [s, wall].
FINAL_ACK_WAIT = 2.0


def check_plant(values: Dict[str, Any]) -> None:
    """
    Check a whole parameter set of the plant.

    :param values: parameter values
    :raises ValueError: a bad combination
    """
    if values['lock_step'] and not values['cmd_vel_stamped']:
        raise ValueError('lock_step needs cmd_vel_stamped: true (a plain Twist carries no '
                         'stamp to match with the odom it answers)')
    scenario.plant_config(values)


class SimPlant(Node):
    """The simulated robot."""

    def __init__(self, **node_options) -> None:
        super().__init__('sim_plant', **node_options)
        self.params = declare_parameters(self, SIM_PLANT, builds(check_plant))
        values = self.params.as_dict()
        self.plant = Plant(scenario.plant_config(values))
        self.period = values['control_period']
        self.step_index = 0
        self.lock_step: Optional[LockStep] = None
        if values['lock_step']:
            self.lock_step = LockStep(values['lock_step_timeout'])
        self._joints = [values['left_wheel_joint'], values['right_wheel_joint']]

        self.create_subscription(TwistStamped if values['cmd_vel_stamped'] else Twist,
                                 'cmd_vel', self._on_cmd, 10)
        self.odom_pub = self.create_publisher(Odometry, 'odom', ODOM_QOS)
        self.joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self.disturbance_pub = self.create_publisher(WrenchStamped, 'disturbance', 10)
        self.clock_pub = None
        self.clock_step = -1  # last control instant published on /clock
        # The last /clock sent (sent again on expiry); not `_clock`, which is rclpy's own.
        self._clock_message: Optional[ClockMsg] = None
        self.disturbance_sent: Optional[tuple] = None  # last published load
        if values['publish_clock']:
            self.clock_pub = self.create_publisher(
                ClockMsg, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.started_wall: Optional[float] = None
        self._first_answer_wall: Optional[float] = None  # the loop runs from here on
        # One odom message, refilled at every instant (the last one sent again on an expiry).
        self._odom = odometry_message(from_seconds(0.0), self.plant.state,
                                      values['odom_frame_id'], values['base_frame_id'])
        self.finished = False
        #: Exit status of the process: 1 once the run was stopped by a diverged model.
        self.exit_status = 0
        self._braking = False
        if self.lock_step is not None:
            self.create_timer(0.01, self._lock_step_watch, clock=self._steady)
        else:
            self.create_timer(self.period, self._real_time_tick, clock=self._steady)
        state = self.plant.state
        self.get_logger().info('{} plant at ({:g}, {:g}), period {:g} s'.format(
            'lock-step' if self.lock_step else 'real-time', state.x, state.y, self.period))

    # -- time -----------------------------------------------------------------------------

    @property
    def sim_time(self) -> float:
        """Return the plant's time [s]."""
        return self.plant.time

    def _stamp(self):
        if self.clock_pub is not None:
            return from_seconds(self.sim_time)
        return self.get_clock().now().to_msg()

    @staticmethod
    def _wall() -> float:
        return time.monotonic()  # the steady clock, without an rclpy call per message

    def _crossed(self, every: float, step: Optional[int] = None) -> bool:
        return crossed(self.step_index if step is None else step, self.period, every)

    # -- commands -------------------------------------------------------------------------

    def _on_cmd(self, msg) -> None:
        if self.lock_step is not None:
            wall = self._wall()
            if not self.lock_step.answers(to_seconds(msg.header.stamp), wall):
                return  # an answer to another instant: ignored
            if self._first_answer_wall is None:
                self._first_answer_wall = wall
            self._take(command_velocities(msg))
            self.advance()
            return
        self._take(command_velocities(msg))

    def _take(self, command) -> None:
        if self.plant.command(command) is None:
            self.get_logger().warning('refusing a non-finite cmd_vel {}'.format(command),
                                      throttle_duration_sec=2.0)

    # -- stepping -------------------------------------------------------------------------

    def advance(self) -> None:
        """Advance one control period and publish (an answering cmd_vel, a tick, a timeout)."""
        if self.finished:
            return
        # Time moves on before the state does: the work /clock triggers (the trajectory
        # generator's tick, every node's time source) overlaps the integration instead of
        # competing with the odom -> cmd_vel path.
        self._publish_clock(self.step_index + 1)
        try:
            self.plant.advance(self.period)
        except PlantDiverged as exc:  # never out of the callback: stop the run, status 1
            self.get_logger().error('{}: stopping the run'.format(exc))
            self.exit_status = 1
            self._finish(stopped=True)
            return
        self.step_index += 1
        if self.plant.braking != self._braking:
            self._braking = self.plant.braking
            if self._braking:
                self.get_logger().warning('no cmd_vel for {:g} s: braking'.format(
                    self.params['cmd_vel_timeout']))
        self._publish_or_finish()

    def publish_measurement(self) -> None:
        """Publish what the sensors report now: odom, /clock, disturbance, joint_states."""
        stamp = self._stamp()
        measurement = self.plant.measure()
        # odom first: it is what the controllers answer (kept: sent again on an expiry).
        self.odom_pub.publish(fill_odometry(self._odom, stamp, measurement.state))
        if self.lock_step is not None:
            self.lock_step.sent(to_seconds(stamp), self._wall())
        self._publish_clock(self.step_index)
        load = measurement.load
        if load != self.disturbance_sent or self._crossed(self.params['disturbance_period']):
            self.disturbance_sent = load
            self.disturbance_pub.publish(wrench_stamped(stamp, self.params['base_frame_id'],
                                                        *load))
        if self._crossed(self.params['joint_states_period']):
            self.joint_pub.publish(joint_state(stamp, self._joints, measurement.wheel_angles,
                                               measurement.wheel_speeds))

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
        handshake = self.lock_step
        # Once the loop runs: without the start-up, where the graph may still be connecting.
        running = self._wall() - (self._first_answer_wall or self._wall())
        return {'simulated_s': self.sim_time, 'wall_s': wall,
                'real_time_factor': self.sim_time / wall if wall > 0 else math.inf,
                'steady_real_time_factor': (self.sim_time - self.period) / running
                if running > 0 else math.inf,
                'steps': self.step_index,
                'lock_step_timeouts': len(handshake.expiries) if handshake else 0,
                'stale_commands': handshake.stale if handshake else 0,
                'odom_to_cmd_vel': percentiles(handshake.latencies if handshake else [])}

    def _finish(self, stopped: bool = False) -> None:
        self.finished = True
        stats = self.statistics()
        latency = stats['odom_to_cmd_vel']
        self.get_logger().info(
            'scenario {}: {:.1f} s simulated in {:.1f} s (x{:.1f}); odom->cmd_vel '
            'p50 {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms; {} lock-step timeouts'.format(
                'stopped' if stopped else 'complete', self.sim_time, stats['wall_s'],
                stats['real_time_factor'], latency.get('p50_ms', 0.0),
                latency.get('p99_ms', 0.0), latency.get('max_ms', 0.0),
                stats['lock_step_timeouts']))
        if self.params['stats_file']:
            with open(self.params['stats_file'], 'w', encoding='utf-8') as stream:
                json.dump(stats, stream, indent=2)
        # Recorders and viewers get the last instants before the writers go away: a
        # reliable writer that exits drops what its slower readers have not acknowledged.
        for publisher in (self.odom_pub, self.joint_pub, self.disturbance_pub):
            publisher.wait_for_all_acked(Duration(seconds=FINAL_ACK_WAIT))
        # End the run: spin returns in every node of this context (a clean exit 0).
        self.context.try_shutdown()

    def _ready(self) -> bool:
        """Whether the controllers (and every node in ``wait_for_nodes``) are connected."""
        subscribers = self.get_subscriptions_info_by_topic('odom')
        if not subscribers or self.count_publishers('cmd_vel') == 0:
            return False
        # Every odom reader the graph shows is matched by this writer: the first odom
        # reaches them all.
        if self.odom_pub.get_subscription_count() < len(subscribers):
            return False
        return set(self.params['wait_for_nodes']) <= {info.node_name for info in subscribers}

    def _lock_step_watch(self) -> None:
        if self.started_wall is None:
            if not self._ready():
                return
            self.started_wall = self._wall()
            self.get_logger().info('controllers connected: starting lock-step')
            self._publish_or_finish()
            return
        handshake = self.lock_step
        answered = handshake.answered
        instant = handshake.expired(self._wall())
        if instant is not None:
            self.get_logger().warning(
                'no cmd_vel stamped {:.3f} s within {:g} s{}: sending that odom again ({} '
                'expiries so far)'.format(
                    instant, handshake.timeout if answered else handshake.first_timeout,
                    '' if answered else ' (graph still connecting)',
                    len(handshake.expiries)))
            if self._clock_message is not None:
                # The clock too: a node that missed it has no reference for this instant.
                self.clock_pub.publish(self._clock_message)
            self.odom_pub.publish(self._odom)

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

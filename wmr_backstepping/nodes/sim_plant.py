"""
``sim_plant``: the simulated robot, ``cmd_vel`` -> ``odom``, ``joint_states``, ``disturbance``.

Integrates the model with RK4 at ``integration_step`` (1 kHz or finer) and publishes every
``control_period``. It can own time (``publish_clock``: ``/clock``, the other nodes use sim
time). In lock-step it advances one period only once the command answering its last
``odom`` has arrived (or after ``lock_step_timeout`` of wall time), so the closed loop
across processes is deterministic and faster than real time; otherwise it runs on the
wall clock. The last command is held at most ``cmd_timeout``, then the robot brakes. With
``duration`` > 0 the plant ends the scenario (and exits) when it is reached.
"""

from collections import deque
import json
import math
import sys
from typing import Deque, List, Optional, Tuple

from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import SIM_PLANT
from wmr_backstepping.core.model import rk4_step, RobotState
from wmr_backstepping.core.odometry import DiffDriveKinematics, DiffDriveOdometry
from wmr_backstepping.messages.conversions import (
    command_velocities, from_seconds, joint_state, odometry_message, wrench_stamped)
from wmr_backstepping.nodes.common import builds, declare_parameters, run_node

Command = Tuple[float, float]

#: Wheel joint names in ``joint_states``.
WHEEL_JOINTS = ['left_wheel_joint', 'right_wheel_joint']


def percentiles(samples: List[float]) -> dict:
    """
    Summarize latencies.

    :param samples: latencies [s]
    :returns: p50, p99 and max [ms] and the count
    """
    if not samples:
        return {'count': 0}
    data = np.array(samples) * 1e3
    return {'count': len(samples), 'p50_ms': float(np.percentile(data, 50)),
            'p99_ms': float(np.percentile(data, 99)), 'max_ms': float(data.max())}


class SimPlant(Node):
    """The simulated robot."""

    def __init__(self, **node_options) -> None:
        super().__init__('sim_plant', **node_options)
        self.params = declare_parameters(
            self, SIM_PLANT, builds(scenario.robot_parameters, scenario.disturbance))
        values = self.params.as_dict()
        self.robot = scenario.robot_parameters(values)
        self.disturbance = scenario.disturbance(values)
        self.state: RobotState = scenario.initial_state(values)
        self.period = values['control_period']
        self.substeps = max(1, int(math.ceil(self.period / values['integration_step'] - 1e-9)))
        self.step_index = 0
        self.kinematics = DiffDriveKinematics(values['wheel_radius'], values['track'],
                                              max(1, values['encoder_ticks']), 1)
        self.wheels = [0.0, 0.0]  # true wheel angles [rad]
        self.encoder: Optional[DiffDriveOdometry] = None
        if values['encoder_ticks'] > 0:
            self.encoder = DiffDriveOdometry(self.kinematics)
            self.encoder.reset_pose(self.state.x, self.state.y, self.state.yaw)
        self.rng = np.random.default_rng(values['seed'])
        self.pending: Deque[Tuple[float, Command]] = deque()  # (apply time, command)
        self.command: Command = (0.0, 0.0)
        self.command_time: Optional[float] = None  # sim time the held command arrived
        self.braking = False

        stamped = values['cmd_vel_stamped']
        self.create_subscription(TwistStamped if stamped else Twist, 'cmd_vel', self._on_cmd, 10)
        self.odom_pub = self.create_publisher(Odometry, 'odom', 10)
        self.joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self.disturbance_pub = self.create_publisher(WrenchStamped, 'disturbance', 10)
        self.clock_pub = None
        self.clock_step = -1  # last control instant published on /clock
        self.disturbance_sent: Optional[Tuple[float, float]] = None  # last published load
        if values['publish_clock']:
            self.clock_pub = self.create_publisher(
                ClockMsg, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.waiting = False
        self.sent_wall = 0.0
        self.started_wall: Optional[float] = None
        self.ready_since: Optional[float] = None
        self.latencies: List[float] = []
        self.timeouts = 0
        self.finished = False
        if values['lock_step']:
            self.create_timer(0.01, self._lock_step_watch, clock=self._steady)
        else:
            self.create_timer(self.period, self._real_time_tick, clock=self._steady)
        self.get_logger().info('{} plant at ({:g}, {:g}), period {:g} s, {} RK4 steps/period'
                               .format('lock-step' if values['lock_step'] else 'real-time',
                                       self.state.x, self.state.y, self.period, self.substeps))

    # -- time -------------------------------------------------------------------------

    @property
    def sim_time(self) -> float:
        """Return the plant's time [s]."""
        return self.step_index * self.period

    def _stamp(self):
        if self.clock_pub is not None:
            return from_seconds(self.sim_time)
        return self.get_clock().now().to_msg()

    def _wall(self) -> float:
        return self._steady.now().nanoseconds * 1e-9

    # -- commands ---------------------------------------------------------------------

    def _on_cmd(self, msg) -> None:
        command = self._limit(command_velocities(msg))
        self.pending.append((self.sim_time + self.params['command_latency'], command))
        if self.waiting:
            self.latencies.append(self._wall() - self.sent_wall)
            self.waiting = False
            self._advance()

    def _limit(self, command: Command) -> Command:
        limits = (self.params['max_linear'], self.params['max_angular'])
        return tuple(max(-lim, min(lim, c)) if lim > 0.0 else c
                     for c, lim in zip(command, limits))

    def _current_command(self, t: float) -> Command:
        while self.pending and self.pending[0][0] <= t + 1e-12:
            _, self.command = self.pending.popleft()
            self.command_time = t
        if self.command_time is None or t - self.command_time > self.params['cmd_timeout']:
            if not self.braking and self.command_time is not None:
                self.get_logger().warning('no cmd_vel for {:g} s: braking'.format(
                    self.params['cmd_timeout']))
            self.braking = self.command_time is not None
            return (0.0, 0.0)
        self.braking = False
        return self.command

    # -- stepping ---------------------------------------------------------------------

    def _integrate(self) -> None:
        t0 = self.sim_time
        command = self._current_command(t0)
        h = self.period / self.substeps
        r, track = self.kinematics.wheel_radius, self.kinematics.track
        for i in range(self.substeps):
            start = self.state
            self.state = rk4_step(self.robot, start, command, h, t0 + i * h, self.disturbance)
            # Wheel angles from the mean body velocities over the substep.
            u = 0.5 * (start.u + self.state.u)
            w = 0.5 * (start.w + self.state.w)
            self.wheels[0] += h * (u - 0.5 * track * w) / r
            self.wheels[1] += h * (u + 0.5 * track * w) / r
        self.step_index += 1

    def _measured(self, t: float) -> Tuple[RobotState, List[float]]:
        """Return the state as the sensors see it, and the wheel angles reported."""
        wheels = list(self.wheels)
        measured = self.state
        if self.encoder is not None:
            per_rad = self.kinematics.counts_per_rad
            wheels = [math.floor(angle * per_rad) / per_rad for angle in wheels]
            self.encoder.update(t, wheels[0], wheels[1])
            measured = RobotState(self.encoder.x, self.encoder.y, self.encoder.yaw,
                                  self.encoder.linear, self.encoder.angular)
        noise = self.params['velocity_noise']
        if noise[0] > 0.0 or noise[1] > 0.0:
            measured = RobotState(measured.x, measured.y, measured.yaw,
                                  measured.u + self.rng.normal(0.0, noise[0]),
                                  measured.w + self.rng.normal(0.0, noise[1]))
        return measured, wheels

    def _publish(self) -> None:
        t = self.sim_time
        stamp = self._stamp()
        measured, wheels = self._measured(t)
        # odom first: it is what the controllers answer (they align the reference by stamp).
        self.sent_wall = self._wall()
        self.odom_pub.publish(odometry_message(stamp, measured, self.params['odom_frame'],
                                               self.params['base_frame']))
        self._publish_clock(self.step_index)
        load = self.disturbance(t, self.state)
        if load != self.disturbance_sent or self._crossed(self.params['disturbance_period']):
            self.disturbance_sent = load
            self.disturbance_pub.publish(wrench_stamped(stamp, self.params['base_frame'],
                                                        *load))
        if not self._crossed(self.params['joint_states_period']):
            return
        self.joint_pub.publish(joint_state(
            stamp, WHEEL_JOINTS, wheels, self.kinematics.body_to_wheels(measured.u, measured.w)))

    def _publish_clock(self, step: int) -> None:
        """Publish ``/clock`` at control instant ``step``, once, on its grid, when owning time."""
        if self.clock_pub is not None and step > self.clock_step and \
                self._crossed(self.params['clock_period'], step):
            self.clock_step = step
            self.clock_pub.publish(ClockMsg(clock=from_seconds(step * self.period)))

    def _advance(self) -> None:
        if self.finished:
            return
        # Time moves on before the state does: the work /clock triggers (the trajectory
        # generator's tick, every node's time source) overlaps the integration instead of
        # competing with the odom -> cmd_vel path.
        self._publish_clock(self.step_index + 1)
        self._integrate()
        self._publish_or_finish()

    def _crossed(self, period: float, step: Optional[int] = None) -> bool:
        """
        Tell whether control instant ``step`` is the first at or past a multiple of ``period``.

        :param period: publication period [s]; <= 0 means every instant
        :param step: control instant; the current one when None
        :returns: True at instant 0, at every instant when ``period`` <= 0, else once a period
        """
        step = self.step_index if step is None else step
        if period <= 0.0 or step == 0:
            return True
        return int(step * self.period / period + 1e-9) > \
            int((step - 1) * self.period / period + 1e-9)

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
        self._publish()
        if self.params['lock_step']:
            self.waiting = True

    def _finish(self) -> None:
        self.finished = True
        wall = self._elapsed_wall()
        stats = {'simulated_s': self.sim_time, 'wall_s': wall,
                 'real_time_factor': self.sim_time / wall if wall > 0 else math.inf,
                 'steps': self.step_index, 'lock_step_timeouts': self.timeouts,
                 'odom_to_cmd_vel': percentiles(self.latencies)}
        latency = stats['odom_to_cmd_vel']
        self.get_logger().info(
            'scenario complete: {:.1f} s simulated in {:.1f} s (x{:.1f}); odom->cmd_vel '
            'p50 {:.2f} ms, p99 {:.2f} ms, max {:.2f} ms; {} lock-step timeouts'.format(
                self.sim_time, wall, stats['real_time_factor'], latency.get('p50_ms', 0.0),
                latency.get('p99_ms', 0.0), latency.get('max_ms', 0.0), self.timeouts))
        if self.params['stats_file']:
            with open(self.params['stats_file'], 'w', encoding='utf-8') as stream:
                json.dump(stats, stream, indent=2)
        # End the run: spin returns in every node of this context (a clean exit 0).
        self.context.try_shutdown()

    def _ready(self) -> bool:
        """Whether the controllers are connected (lock-step must not start into the void)."""
        return self.count_subscribers('odom') > 0 and self.count_publishers('cmd_vel') > 0

    def _lock_step_watch(self) -> None:
        now = self._wall()
        if self.started_wall is None:
            if not self._ready():
                self.ready_since = None
                return
            if self.ready_since is None:
                self.ready_since = now
            if now - self.ready_since < self.params['start_delay']:
                return
            self.started_wall = now
            self.get_logger().info('controllers connected: starting lock-step')
            self._publish_or_finish()
            return
        if self.waiting and now - self.sent_wall > self.params['lock_step_timeout']:
            self.timeouts += 1
            self.get_logger().warning('no cmd_vel within {:g} s of odom at t = {:.3f} s: '
                                      'advancing'.format(self.params['lock_step_timeout'],
                                                         self.sim_time),
                                      throttle_duration_sec=5.0)
            self.waiting = False
            self._advance()

    def _real_time_tick(self) -> None:
        if self.started_wall is None:
            self.started_wall = self._wall()
            self._publish_or_finish()
            return
        self._advance()


#: The node class, for running several nodes in one process.
NODE_CLASS = SimPlant


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(SimPlant, args, 'sim_plant', __doc__, SIM_PLANT))


if __name__ == '__main__':
    main()

"""
``arduino_bridge``: the real robot, ``cmd_vel`` -> wheel targets, encoder counts -> ``odom``.

Takes ``sim_plant``'s place in the graph with the same topics: ``cmd_vel`` in, ``odom``
and ``joint_states`` out, plus ``diagnostics`` (link state, frame rate, bad and dropped
frames, reconnects, last error). The serial link (:class:`SerialLink`) runs its own I/O
thread: it hands each encoder sample over through a lock-protected queue and a guard
condition, so the executor is never blocked on the device. Odometry is integrated along
exact arcs with velocities from the MCU's clock; ``odom`` is stamped with the node clock.
When the link is down no ``odom`` is published (nothing is invented) and the link
reconnects by itself; why it is down is logged (WARN, throttled). A ``cmd_vel`` whose
wheel targets cannot be sent is ignored (not finite) or clamped (beyond what the protocol
carries), with a throttled warning. Wheel targets go to zero when ``cmd_vel`` is older than
``cmd_vel_timeout``; on shutdown the bridge sends stop before closing the device. A run
with ``duration`` that never reached the robot ends with exit status 1, not "complete".
The bridge also times the loop through the controllers (and the network, when they run on
another host): from each odometry's publish to the arrival of the ``cmd_vel`` carrying its
stamp, in ``diagnostics`` and in its closing line (``core/latency.py``). The QoS of ``odom``
and ``cmd_vel`` are parameters (``config/wifi_qos.yaml`` for a lossy link). Each ``cmd_vel``
sent to the wheels is echoed on ``cmd_vel_applied`` (what was sent, after clamping, with the
command's stamp), so a controller knows its commands reach the robot. ``/tf`` and
``joint_states`` go with every odometry, or at most ``odom_tf_rate`` and ``joint_states_rate``
times a second (a thin link to the PC: the loop needs ``odom`` only).
"""

import collections
import math
import sys
import threading
from typing import Any, Deque, Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.specs import ARDUINO_BRIDGE
from wmr_backstepping.core.clock import StampMapper
from wmr_backstepping.core.latency import AnswerLatency
from wmr_backstepping.core.model import RobotState
from wmr_backstepping.core.odometry import DiffDriveKinematics, DiffDriveOdometry
from wmr_backstepping.core.throttle import StampThrottle
from wmr_backstepping.hardware.link import (
    EncoderSample, LinkState, LinkStats, PidGains, SerialLink)
from wmr_backstepping.messages.conversions import (
    command_velocities, fill_twist_stamped, from_seconds, joint_state, odometry_message,
    to_seconds)
from wmr_backstepping.nodes.clocks import SteadyClock
from wmr_backstepping.nodes.odom_tf import OdomBroadcaster
from wmr_backstepping.nodes.parameters import builds, declare_parameters
from wmr_backstepping.nodes.process import run_node
from wmr_backstepping.nodes.qos import link_publisher, link_subscription, SUPERVISION_QOS
from wmr_backstepping.runtime.supervision import LoopSupervisor, OUT_OF_ENVELOPE

#: Samples held for the executor at most; older ones are dropped (and counted).
SAMPLE_BACKLOG = 1000

#: Shortest interval between two warnings of the same kind [s].
WARN_PERIOD = 5.0

#: Diagnostic level of each link state.
LEVELS = {
    LinkState.OK: DiagnosticStatus.OK,
    LinkState.CONNECTING: DiagnosticStatus.WARN,
    LinkState.STALE: DiagnosticStatus.WARN,
    LinkState.DISCONNECTED: DiagnosticStatus.ERROR,
}


def kinematics(values: Dict[str, Any]) -> DiffDriveKinematics:
    """
    Build the robot geometry from parameters.

    :param values: parameter values
    :returns: the kinematics
    :raises ValueError: on a bad radius, wheel separation, ticks or quadrature factor
    """
    return DiffDriveKinematics(values['wheel_radius'], values['wheel_separation'],
                               values['ticks_per_turn'], values['quadrature_factor'])


def make_link(values: Dict[str, Any], on_sample=None, on_state=None,
              clock=None) -> SerialLink:
    """
    Build (not start) the serial link from parameters.

    :param values: parameter values
    :param on_sample: sample callback (I/O thread)
    :param on_state: state callback (I/O thread)
    :param clock: the link's clock (default: the host's steady clock)
    :returns: the link
    :raises ValueError: on a bad port, protocol, baud or rate
    """
    return SerialLink(values['port'], values['protocol'], baud=values['baud'] or None,
                      on_sample=on_sample, on_state=on_state,
                      sample_rate=values['sample_rate'],
                      command_timeout=values['cmd_vel_timeout'],
                      reply_timeout=values['reply_timeout'], clock=clock)


def pid_gains(values: Dict[str, Any]) -> Optional[PidGains]:
    """
    Build the wheel PID gains from parameters.

    :param values: parameter values
    :returns: the gains, or None when ``wheel_pid`` is empty (the firmware's own)
    :raises ValueError: on a length other than 0 or 4, or gains the protocol refuses
    """
    gains = list(values['wheel_pid'])
    if not gains:
        return None
    if len(gains) != 4:
        raise ValueError('wheel_pid must have 4 elements or none, got {}'.format(len(gains)))
    if values['protocol'] == 'wmr':
        result = PidGains(kp=gains[0], ki=gains[1], kd=gains[2], kf=gains[3])
    else:
        result = PidGains(kp=gains[0], ki=gains[1], kd=gains[2], ko=gains[3])
    SerialLink('loop://', values['protocol']).set_pid(result)  # the link's own checks
    return result


def _ms(seconds: Optional[float]) -> str:
    """Return seconds as milliseconds for a diagnostic value ('' when not known)."""
    return '' if seconds is None or not math.isfinite(seconds) else '{:.1f}'.format(
        seconds * 1e3)


def diagnostic_status(name: str, hardware_id: str, stats: LinkStats) -> DiagnosticStatus:
    """
    Summarize the link's health as one diagnostic status.

    :param name: status name
    :param hardware_id: the device
    :param stats: the link's counters
    :returns: the status: DISCONNECTED is ERROR, CONNECTING and STALE are WARN
    """
    values = {
        'state': stats.state.value, 'protocol': stats.protocol, 'url': stats.url,
        'frame_rate_hz': '{:.1f}'.format(stats.frame_rate), 'samples': str(stats.samples),
        'frames_ok': str(stats.frames_ok), 'frames_bad': str(stats.frames_bad),
        'frames_dropped': str(stats.frames_dropped), 'timeouts': str(stats.timeouts),
        'reconnects': str(stats.reconnects), 'mcu_resets': str(stats.mcu_resets),
        'mcu_rx_errors': str(stats.mcu_rx_errors), 'firmware': stats.firmware,
        'last_error': stats.last_error, 'pid': stats.pid_status,
        'last_sample_age_s': '' if stats.last_sample_age is None
        else '{:.3f}'.format(stats.last_sample_age),
    }
    message = 'link {}'.format(stats.state.value)
    if stats.state != LinkState.OK and stats.last_error:
        message += ': ' + stats.last_error
    return DiagnosticStatus(level=LEVELS[stats.state], name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in values.items()])


class ArduinoBridge(Node):
    """The robot's MCU as a node."""

    def __init__(self) -> None:
        super().__init__('arduino_bridge')
        self.params = declare_parameters(self, ARDUINO_BRIDGE,
                                         builds(kinematics, make_link, pid_gains))
        values = self.params.as_dict()
        self.kinematics = kinematics(values)
        self.odometry = DiffDriveOdometry(self.kinematics, values['velocity_rolling_window_size'])
        self.odometry.reset_pose(values['initial_x'], values['initial_y'],
                                 values['initial_yaw'])
        self.stamps = StampMapper()
        self._lock = threading.Lock()
        self._samples: Deque[EncoderSample] = collections.deque()
        self._backlog_dropped = 0
        self._closed = False
        # The link's clock and this node's for everything timed on the host (the link's
        # timeouts, sample arrivals, the loop latency, cmd_vel_timeout, duration).
        self.steady = SteadyClock()
        self._last_cmd: Optional[float] = None  # steady time of the last cmd_vel
        self._commanding = False
        self._started = self.steady.now()
        self.finished = False
        self.exit_status = 0
        self._connected = False  # the link reached OK at least once
        self._down_reason = ''
        self._down_warned = -math.inf

        stamped = values['cmd_vel_stamped']
        link_subscription(self, TwistStamped if stamped else Twist, 'cmd_vel', self._on_cmd)
        # Announced before odom: whoever discovers odom has discovered this one too.
        self.applied_pub = link_publisher(self, TwistStamped, 'cmd_vel_applied')
        self._applied = TwistStamped()  # refilled for every echo
        self.odom_pub = link_publisher(self, Odometry, 'odom')
        # The round trip over the network, odom out to the cmd_vel of its stamp back.
        self.latency = AnswerLatency()
        self.joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.odom_tf = OdomBroadcaster(self, values['enable_odom_tf'])
        self._tf_due = StampThrottle(values['odom_tf_rate'])
        self._joints_due = StampThrottle(values['joint_states_rate'])
        self._echo_due = StampThrottle(values['cmd_vel_applied_rate'])
        # The I/O thread only appends and triggers; the executor does the rest.
        self._wake = self.create_guard_condition(self._drain)
        self.create_timer(values['diagnostics_period'], self._publish_diagnostics,
                          clock=self.steady.ros_clock)
        self.create_timer(0.05, self._watch, clock=self.steady.ros_clock)
        # The loop held to the latency its gain/rate check accepted (runtime/supervision.py).
        self.supervisor = None
        if values['supervise_loop']:
            if not stamped:
                raise ConfigError('supervise_loop needs cmd_vel_stamped: true (a plain Twist '
                                  'does not say which odometry it answers)')
            self.supervisor = LoopSupervisor(values['stability_command_latency'],
                                             1.0 / values['sample_rate'],
                                             values['supervision_recover_time'])
            # Each stop and return as a line, for the PC's dynamic controller to log.
            self.supervision_pub = self.create_publisher(String, 'loop_supervision',
                                                         SUPERVISION_QOS)
        self.link = make_link(values, self._on_sample, self._on_state, self.steady)
        gains = pid_gains(values)
        self._pid_status = ''
        if gains is not None:
            self.link.set_pid(gains)  # replayed on every connection
        self.link.start()
        self.get_logger().info('{} link on {} (wheel radius {:g} m, wheel separation {:g} m, '
                               '{} counts/turn)'
                               .format(values['protocol'], values['port'],
                                       self.kinematics.wheel_radius, self.kinematics.track,
                                       self.kinematics.counts_per_turn))

    # -- I/O thread -------------------------------------------------------------------

    def _on_sample(self, sample: EncoderSample) -> None:
        with self._lock:
            if self._closed:
                return
            if len(self._samples) >= SAMPLE_BACKLOG:
                self._samples.popleft()
                self._backlog_dropped += 1
            self._samples.append(sample)
            self._wake.trigger()

    def _on_state(self, state: LinkState) -> None:
        reason = self.link.stats().last_error if state == LinkState.DISCONNECTED else ''
        with self._lock:
            if self._closed:
                return
            now = self.steady.now()
            retrying = state in (LinkState.CONNECTING, LinkState.DISCONNECTED) \
                and self._down_reason != ''
            if not retrying or now - self._down_warned >= WARN_PERIOD:
                # Each retry of a device that stays away would log two lines.
                self.get_logger().info('link {}'.format(state.value))
            if state == LinkState.OK:
                self._connected = True
                self._down_reason = ''
            if reason and (reason != self._down_reason
                           or now - self._down_warned >= WARN_PERIOD):
                # The same reason at most every WARN_PERIOD; a new one at once.
                self._down_reason = reason
                self._down_warned = now
                self.get_logger().warning('link to {} down: {}'.format(
                    self.params['port'], reason))

    # -- executor ---------------------------------------------------------------------

    def _on_cmd(self, msg) -> None:
        stamp = to_seconds(msg.header.stamp) if hasattr(msg, 'header') else None
        arrival = self.steady.now()
        if stamp is not None:
            self.latency.answered_at(stamp, arrival)
        linear, angular = command_velocities(msg)
        if not (math.isfinite(linear) and math.isfinite(angular)):
            self.get_logger().warning('ignoring a non-finite cmd_vel', throttle_duration_sec=5.0)
            return
        if self.supervisor is not None:
            apply = self.supervisor.answered(
                self.latency.last_published, arrival, zero=linear == 0.0 and angular == 0.0)
            self._supervise(arrival)
            if not apply:
                self._last_cmd = arrival  # it came: not the cmd_vel_timeout's stop
                return
        left, right = self.kinematics.body_to_counts_per_s(linear, angular)
        if not (math.isfinite(left) and math.isfinite(right)):
            self.get_logger().warning(
                'ignoring a cmd_vel whose wheel targets overflow (linear {:g} m/s, angular '
                '{:g} rad/s)'.format(linear, angular), throttle_duration_sec=WARN_PERIOD)
            return
        limit = self.link.max_wheel_speed
        if abs(left) > limit or abs(right) > limit:
            self.get_logger().warning(
                'cmd_vel beyond what the {} protocol carries ({:g} counts/s): wheel targets '
                'clamped'.format(self.link.protocol_name, limit),
                throttle_duration_sec=WARN_PERIOD)
            left = max(-limit, min(limit, left))
            right = max(-limit, min(limit, right))
        try:
            self.link.set_wheel_speeds(left, right)
        except ValueError as error:  # never in a callback's traceback: refuse it
            self.get_logger().warning('ignoring a cmd_vel: {}'.format(error),
                                      throttle_duration_sec=WARN_PERIOD)
            return
        self._last_cmd = self.steady.now()
        within = self.supervisor is None or self.supervisor.within
        if self.link.state == LinkState.OK and within:  # on its way to the wheels, not queued
            if stamp is None:  # a plain Twist: stamped on arrival
                stamp = self.get_clock().now().nanoseconds * 1e-9
            if self._echo_due.due(stamp):
                applied = self.kinematics.wheels_to_body(
                    left / self.kinematics.counts_per_rad,
                    right / self.kinematics.counts_per_rad)
                self.applied_pub.publish(fill_twist_stamped(
                    self._applied, stamp, self.params['base_frame_id'], *applied))
        if not self._commanding:
            self._commanding = True
            self.get_logger().info('cmd_vel received: driving')

    def _drain(self) -> None:
        with self._lock:
            samples = list(self._samples)
            self._samples.clear()
        if not samples:
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        steady = self.steady.now()
        for sample in samples:
            # Arrival on the node clock: now, less the time the sample waited here.
            stamp = self.stamps.stamp(sample.time, now - (steady - sample.host_time))
            if self.odometry.update_ticks(sample.time, sample.left, sample.right):
                self._publish(from_seconds(stamp))

    def _publish(self, stamp) -> None:
        odo = self.odometry
        state = RobotState(odo.x, odo.y, odo.yaw, odo.linear, odo.angular)
        odom = odometry_message(
            stamp, state, self.params['odom_frame_id'], self.params['base_frame_id'],
            self.params['pose_covariance_diagonal'], self.params['twist_covariance_diagonal'])
        self.odom_pub.publish(odom)
        seconds = to_seconds(stamp)
        published = self.steady.now()
        self.latency.published(seconds, published)
        if self.supervisor is not None:
            self._supervise(published)
        if self._tf_due.due(seconds):
            self.odom_tf.send(odom)
        if self._joints_due.due(seconds):
            self.joint_pub.publish(joint_state(
                stamp, [self.params['left_wheel_joint'], self.params['right_wheel_joint']],
                [odo.left_position, odo.right_position], [odo.left_speed, odo.right_speed]))

    def _supervise(self, now: float) -> None:
        """Age the acting command; on leaving the envelope stop the wheels, and say so."""
        change = self.supervisor.check(now)
        if change is None:
            return
        line = change.describe()
        self.supervision_pub.publish(String(data=line))
        if change.within:
            self.get_logger().info(line)
            return
        self.get_logger().warning(line)
        try:
            self.link.set_wheel_speeds(0.0, 0.0)
        except ValueError:  # zero is always in range
            pass

    def _watch(self) -> None:
        now = self.steady.now()
        pid_status = self.link.stats().pid_status
        if pid_status != self._pid_status:
            self._pid_status = pid_status
            if pid_status == 'acknowledged':
                self.get_logger().info('wheel PID gains {} acknowledged by the MCU'.format(
                    list(self.params['wheel_pid'])))
            elif pid_status.startswith('refused') or pid_status == 'no ACK':
                self.get_logger().warning('wheel PID gains not set on the MCU: {}'.format(
                    pid_status))
        if self._commanding and self._last_cmd is not None and \
                now - self._last_cmd > self.params['cmd_vel_timeout']:
            # The link already zeroes expired targets; log the stop once.
            self._commanding = False
            self.get_logger().warning('no cmd_vel for {:g} s: wheel targets zero'.format(
                self.params['cmd_vel_timeout']))
        duration = self.params['duration']
        if duration > 0.0 and not self.finished and now - self._started >= duration:
            self.finished = True
            self.link.stop()
            with self._lock:
                connected = self._connected
            if connected:
                self.get_logger().info('scenario complete: {:.1f} s on the robot; {}'.format(
                    duration, self.latency.describe()))
            else:
                self.exit_status = 1
                reason = self.link.stats().last_error or 'no reply'
                self.get_logger().error(
                    'scenario not complete: the link to {} never connected in {:.1f} s '
                    '({})'.format(self.params['port'], duration, reason))
            self.context.try_shutdown()

    def _publish_diagnostics(self) -> None:
        stats = self.link.stats()
        status = diagnostic_status('arduino_bridge: serial link', stats.url, stats)
        with self._lock:
            dropped = self._backlog_dropped
        status.values.append(KeyValue(key='backlog_dropped', value=str(dropped)))
        latency = self.latency.summary()
        for key, value in (('cmd_vel_latency_p50_ms', latency['p50'] * 1e3),
                           ('cmd_vel_latency_p99_ms', latency['p99'] * 1e3),
                           ('odom_answered_percent', latency['answered_fraction'] * 1e2)):
            status.values.append(KeyValue(key=key, value='{:.1f}'.format(value)))
        if self.supervisor is not None:
            supervisor = self.supervisor
            status.values.extend([
                KeyValue(key='loop_within_envelope', value=str(supervisor.within).lower()),
                KeyValue(key='loop_age_ms', value=_ms(supervisor.age)),
                KeyValue(key='loop_envelope_ms', value=_ms(supervisor.envelope)),
                KeyValue(key='newest_cmd_vel_latency_ms', value=_ms(supervisor.newest)),
                KeyValue(key='checked_latency_ms', value=_ms(supervisor.latency)),
                KeyValue(key='late_cmd_vel_ignored', value=str(supervisor.late)),
                KeyValue(key='loop_stops', value=str(supervisor.stops))])
            if not supervisor.within and status.level == DiagnosticStatus.OK:
                status.level = DiagnosticStatus.WARN
                status.message += '; {}: stopped'.format(OUT_OF_ENVELOPE)
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def destroy_node(self) -> None:
        """Send stop to the MCU and close the link, then destroy the node."""
        with self._lock:
            self._closed = True
        self.link.close()
        super().destroy_node()


#: The node class, for running several nodes in one process.
NODE_CLASS = ArduinoBridge


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(ArduinoBridge, args, 'arduino_bridge', __doc__, ARDUINO_BRIDGE))


if __name__ == '__main__':
    main()

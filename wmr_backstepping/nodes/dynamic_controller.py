"""
``dynamic_controller``: ``velocity_reference`` + ``odom`` -> ``cmd_vel`` and ``force_estimate``.

Runs on the arrival of each ``velocity_reference`` (stamped with the odometry it answers),
with ``dt`` from successive stamps, so sim time and lock-step work. ``mode`` selects the
backstepping controller with force estimator (default) or a baseline. The gain/rate pair is
checked at start-up and on every parameter change; a pair whose sampled loop would diverge
is refused with what to change. When an input goes stale it sends zero (throttled
warning) and restarts cleanly when inputs return.
"""

import sys
from typing import List, Optional

from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from wmr_backstepping import scenario
from wmr_backstepping.core.dynamic import make_controller
from wmr_backstepping.core.stability import check_gain_rate
from wmr_backstepping.nodes.common import declare_parameters, run_node
from wmr_backstepping.nodes.conversions import to_seconds, twist, twist_stamped, wrench_stamped
from wmr_backstepping.specs import DYNAMIC_CONTROLLER


def check_configuration(values) -> Optional[str]:
    """
    Check a whole parameter set: model, gains and the sampled loop's stability.

    :param values: parameter values
    :returns: None, or the reason for refusing
    """
    try:
        robot = scenario.robot_parameters(values)
        check_gain_rate(values['mode'], robot.dynamics, scenario.dynamic_gains(values),
                        values['control_period'], values['max_linear'], values['max_angular'])
    except ValueError as exc:
        return str(exc)
    return None


class DynamicControllerNode(Node):
    """The velocity loop as a node."""

    def __init__(self) -> None:
        super().__init__('dynamic_controller')
        self.params = declare_parameters(self, DYNAMIC_CONTROLLER, check_configuration,
                                         self._on_change)
        self.robot = scenario.robot_parameters(self.params.as_dict())
        self.controller = self._build()
        stamped = self.params['cmd_vel_stamped']
        self.cmd_pub = self.create_publisher(TwistStamped if stamped else Twist, 'cmd_vel', 10)
        self.force_pub = self.create_publisher(WrenchStamped, 'force_estimate', 10)
        self.create_subscription(Odometry, 'odom', self._on_odom, 10)
        self.create_subscription(TwistStamped, 'velocity_reference', self._on_reference, 10)
        self._odom: Optional[Odometry] = None
        self._last_stamp: Optional[float] = None
        self._frame = 'base_link'
        # Staleness is judged on the node clock: wall time on a robot, sim time in lock-step
        # (where a paused plant is not a fault: it brakes on its own cmd_timeout).
        self._last_input_time: Optional[float] = None
        self._last_odom_time: Optional[float] = None
        self._stopped = False
        self.create_timer(self.params['input_timeout'] / 4.0, self._watchdog)
        self.get_logger().info('mode {}, control period {:g} s'.format(
            self.params['mode'], self.params['control_period']))

    def _build(self):
        values = self.params.as_dict()
        return make_controller(values['mode'], self.robot.dynamics,
                               scenario.dynamic_gains(values))

    def _on_change(self, changed) -> None:
        previous = self.controller
        self.controller = self._build()
        if 'mode' not in changed:  # new gains: keep the controller's states
            self.controller.reset(previous.tau, previous.d_hat)
        self.get_logger().info('parameters changed: {}'.format(', '.join(sorted(changed))))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg: Odometry) -> None:
        self._last_odom_time = self._now()
        self._odom = msg
        self._frame = msg.child_frame_id or 'base_link'

    def _publish(self, stamp, command, force) -> None:
        if self.params['cmd_vel_stamped']:
            self.cmd_pub.publish(twist_stamped(stamp, self._frame, *command))
        else:
            self.cmd_pub.publish(twist(*command))
        self.force_pub.publish(wrench_stamped(stamp, self._frame, *force))

    def _on_reference(self, msg: TwistStamped) -> None:
        self._last_input_time = self._now()
        odom = self._odom
        stamp = to_seconds(msg.header.stamp)
        timeout = self.params['input_timeout']
        if odom is None or abs(stamp - to_seconds(odom.header.stamp)) > timeout:
            self._stop(msg.header.stamp, 'no odom matching velocity_reference')
            return
        if self._last_stamp is None or stamp - self._last_stamp > timeout:
            dt = self.params['control_period']  # first sample, or restart after a gap
            self.controller.reset(d_hat=self.controller.d_hat)  # the load likely persists
        else:
            dt = stamp - self._last_stamp
            if dt <= 0.0:
                return  # duplicate or reordered sample
        self._last_stamp = stamp
        if self._stopped:
            self.get_logger().info('inputs present: controlling')
            self._stopped = False
        v_c = (msg.twist.linear.x, msg.twist.angular.z)
        v = (odom.twist.twist.linear.x, odom.twist.twist.angular.z)
        command = self.controller.step(v_c, v, dt)
        self._publish(msg.header.stamp, command, self.controller.force_estimate(self.robot))

    def _stop(self, stamp, reason: str) -> None:
        if not self._stopped:
            self.get_logger().warning('sending zero: {}'.format(reason))
            self._stopped = True
        else:
            self.get_logger().warning('stopped: {}'.format(reason), throttle_duration_sec=5.0)
        self._last_stamp = None
        self._publish(stamp, (0.0, 0.0), self.controller.force_estimate(self.robot))

    def _watchdog(self) -> None:
        now, timeout = self._now(), self.params['input_timeout']
        for name, last in (('velocity_reference', self._last_input_time),
                           ('odom', self._last_odom_time)):
            if last is not None and now - last > timeout:
                self._stop(self.get_clock().now().to_msg(),
                           '{} stale for more than {:.2f} s'.format(name, timeout))
                return


#: The node class, for running several nodes in one process.
NODE_CLASS = DynamicControllerNode


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(DynamicControllerNode, args, 'dynamic_controller', __doc__,
                      DYNAMIC_CONTROLLER))


if __name__ == '__main__':
    main()

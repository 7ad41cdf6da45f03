"""
``dynamic_controller``: ``velocity_reference`` + ``odom`` -> ``cmd_vel`` and ``force_estimate``.

Runs on the arrival of each ``velocity_reference`` (stamped with the odometry it answers),
paired with the ``odom`` of that stamp (waiting for it, up to ``input_timeout`` of wall time,
when it has not been taken yet), with ``dt`` from successive stamps, so sim time and
lock-step work. ``mode`` selects the
backstepping controller with force estimator (default) or a baseline. The gain/rate pair is
checked at start-up and on every parameter change; a pair whose sampled loop would diverge
is refused with what to change. When an input goes stale it sends zero (throttled
warning) and restarts cleanly when inputs return.
"""

from collections import deque
import sys
from typing import Deque, List, Optional, Tuple

from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import DYNAMIC_CONTROLLER
from wmr_backstepping.core.dynamic import make_controller
from wmr_backstepping.core.stability import check_gain_rate
from wmr_backstepping.messages.conversions import to_seconds, twist, twist_stamped, wrench_stamped
from wmr_backstepping.nodes.common import (
    builds, declare_parameters, HeldInput, InputWatchdog, run_node)

#: Odometry messages kept for pairing velocity references by stamp.
ODOM_HISTORY = 50


def check_stability(values) -> float:
    """
    Check a whole parameter set: model, gains and the sampled loop's stability.

    :param values: parameter values
    :returns: the worst spectral radius of the sampled loop
    :raises ValueError: a bad model or gains, or a gain/rate pair that diverges
    """
    robot = scenario.robot_parameters(values)
    return check_gain_rate(values['mode'], robot.dynamics, scenario.dynamic_gains(values),
                           values['control_period'], values['max_linear'],
                           values['max_angular'])


class DynamicControllerNode(Node):
    """The velocity loop as a node."""

    def __init__(self) -> None:
        super().__init__('dynamic_controller')
        self.params = declare_parameters(self, DYNAMIC_CONTROLLER, builds(check_stability),
                                         self._on_change)
        self.robot = scenario.robot_parameters(self.params.as_dict())
        self.controller = self._build()
        stamped = self.params['cmd_vel_stamped']
        self.cmd_pub = self.create_publisher(TwistStamped if stamped else Twist, 'cmd_vel', 10)
        self.force_pub = self.create_publisher(WrenchStamped, 'force_estimate', 10)
        self.create_subscription(Odometry, 'odom', self._on_odom, 10)
        self.create_subscription(TwistStamped, 'velocity_reference', self._on_reference, 10)
        # Recent (stamp, measured velocity), so each v_c is paired with the odom it answers.
        self._odoms: Deque[Tuple[float, Tuple[float, float]]] = deque(maxlen=ODOM_HISTORY)
        self._held = HeldInput(self, lambda: self.params['input_timeout'], self._step)
        self._last_stamp: Optional[float] = None
        self._frame = 'base_link'
        self.watchdog = InputWatchdog(self, ['velocity_reference', 'odom'], 'sending zero',
                                      'inputs present: controlling', stopped=False)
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

    def _on_odom(self, msg: Odometry) -> None:
        self.watchdog.seen('odom')
        self._odoms.append((to_seconds(msg.header.stamp),
                            (msg.twist.twist.linear.x, msg.twist.twist.angular.z)))
        self._frame = msg.child_frame_id or 'base_link'
        released = self._held.take_reached(self._odoms[-1][0])
        if released is not None:
            self._step(released)

    def _odom_for(self, stamp: float) -> Optional[Tuple[float, Tuple[float, float]]]:
        """Return the latest kept (stamp, velocity) at or before ``stamp``."""
        for item in reversed(self._odoms):
            if item[0] <= stamp + 1e-9:
                return item
        return None

    def _publish(self, stamp, command, force) -> None:
        if self.params['cmd_vel_stamped']:
            self.cmd_pub.publish(twist_stamped(stamp, self._frame, *command))
        else:
            self.cmd_pub.publish(twist(*command))
        self.force_pub.publish(wrench_stamped(stamp, self._frame, *force))

    def _on_reference(self, msg: TwistStamped) -> None:
        self.watchdog.seen('velocity_reference')
        stamp = to_seconds(msg.header.stamp)
        if self._odoms and self._odoms[-1][0] < stamp - 1e-9:
            # The odom this answers has not been taken yet (callbacks do not run in arrival
            # order): wait for it rather than pair v_c with the previous velocity.
            previous = self._held.hold(msg)
            if previous is not None:
                self._step(previous)
            return
        self._step(msg)

    def _step(self, msg: TwistStamped) -> None:
        """Answer one velocity reference with the odometry of its stamp."""
        stamp = to_seconds(msg.header.stamp)
        timeout = self.params['input_timeout']
        odom = self._odom_for(stamp)
        if odom is None or stamp - odom[0] > timeout:
            self._stop(msg.header.stamp, 'no odom matching velocity_reference')
            return
        reason = self.watchdog.stale(timeout)
        if reason is not None:  # stamps can still pair after the watchdog stopped the robot
            self._stop(msg.header.stamp, reason)
            return
        if self._last_stamp is None or stamp - self._last_stamp > timeout:
            dt = self.params['control_period']  # first sample, or restart after a gap
            self.controller.reset(d_hat=self.controller.d_hat)  # the load likely persists
        else:
            dt = stamp - self._last_stamp
            if dt <= 0.0:
                return  # duplicate or reordered sample
        self._last_stamp = stamp
        self.watchdog.resume()
        v_c = (msg.twist.linear.x, msg.twist.angular.z)
        command = self.controller.step(v_c, odom[1], dt)
        self._publish(msg.header.stamp, command, self.controller.force_estimate(self.robot))

    def _stop(self, stamp, reason: str) -> None:
        self.watchdog.stop(reason)
        self._last_stamp = None
        self._publish(stamp, (0.0, 0.0), self.controller.force_estimate(self.robot))

    def _watchdog(self) -> None:
        reason = self.watchdog.stale(self.params['input_timeout'])
        if reason is not None:
            self._stop(self.get_clock().now().to_msg(), reason)


#: The node class, for running several nodes in one process.
NODE_CLASS = DynamicControllerNode


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(DynamicControllerNode, args, 'dynamic_controller', __doc__,
                      DYNAMIC_CONTROLLER))


if __name__ == '__main__':
    main()

"""
``dynamic_controller``: ``velocity_reference`` + ``odom`` -> ``cmd_vel`` and ``force_estimate``.

An adapter around :class:`~wmr_backstepping.runtime.stages.VelocityStage`: each
``velocity_reference`` (stamped with the odometry it answers) is paired with the ``odom`` of
that stamp, held until it is there, with ``dt`` from successive stamps, so sim time and
lock-step work. ``cmd_vel`` carries the same stamp. ``mode`` selects the backstepping
controller with force estimator (default) or a baseline. The gain/rate pair is checked at
start-up and on every parameter change, with the command latency and measurement path it is
told (``stability_command_latency``, ``stability_measurement``); a pair whose sampled loop
would diverge is refused with what to change. When an input goes stale (``input_timeout`` on
the node clock) it sends zero (throttled warning) and restarts cleanly when inputs return.
With ``command_feedback`` it also takes the robot's ``cmd_vel_applied`` and steps only while
the robot applies its commands (the states of the law would otherwise wind up against a robot
that does not get them), sending zero until it does.
"""

import sys
from typing import Any, Dict, Iterable, List, Optional

from geometry_msgs.msg import Twist, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import String

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import DYNAMIC_CONTROLLER
from wmr_backstepping.core.dynamic import make_controller
from wmr_backstepping.core.stability import check_gain_rate
from wmr_backstepping.messages.conversions import (
    fill_twist, fill_twist_stamped, fill_wrench_stamped, to_seconds)
from wmr_backstepping.nodes.clocks import node_seconds
from wmr_backstepping.nodes.parameters import builds, declare_parameters
from wmr_backstepping.nodes.process import run_node
from wmr_backstepping.nodes.qos import link_publisher, link_subscription, SUPERVISION_QOS
from wmr_backstepping.runtime.stages import Answer, NOT_YET_APPLIED, VelocityStage
from wmr_backstepping.runtime.supervision import OUT_OF_ENVELOPE
from wmr_backstepping.runtime.watchdog import InputWatchdog


def check_stability(values: Dict[str, Any]) -> float:
    """
    Check a whole parameter set: model, gains and the sampled loop's stability.

    The sampled loop includes the command latency (``stability_command_latency``) and the
    measurement path (``stability_measurement``) the node is told about.

    :param values: parameter values
    :returns: the worst spectral radius of the sampled loop
    :raises ValueError: a bad model or gains, or a gain/rate pair that diverges
    """
    robot = scenario.robot_parameters(values)
    linear, angular = values['stability_velocity_range']
    return check_gain_rate(values['mode'], robot.dynamics, scenario.dynamic_gains(values),
                           values['control_period'], linear, angular,
                           latency=values['stability_command_latency'],
                           measurement=values['stability_measurement'])


class DynamicControllerNode(Node):
    """The velocity loop as a node."""

    def __init__(self) -> None:
        super().__init__('dynamic_controller')
        self.params = declare_parameters(self, DYNAMIC_CONTROLLER, builds(check_stability),
                                         self._on_change)
        values = self.params.as_dict()
        # Inputs before outputs: a lock-step plant starts once it sees cmd_vel's publisher.
        link_subscription(self, Odometry, 'odom', self._on_odom)
        self.create_subscription(TwistStamped, 'velocity_reference', self._on_reference, 10)
        if values['command_feedback']:
            link_subscription(self, TwistStamped, 'cmd_vel_applied', self._on_applied)
            # The robot's own account of why it stops applying them (arduino_bridge's
            # supervision: the figures measured and checked).
            self.create_subscription(String, 'loop_supervision', self._on_supervision,
                                     SUPERVISION_QOS)
        stamped = values['cmd_vel_stamped']
        self.cmd_pub = link_publisher(self, TwistStamped if stamped else Twist, 'cmd_vel')
        self.force_pub = self.create_publisher(WrenchStamped, 'force_estimate', 10)
        self._frame = 'base_link'
        timeout = values['input_timeout']
        self.watchdog = InputWatchdog(self.get_logger(), ['velocity_reference', 'odom'],
                                      'sending zero', 'inputs present: controlling',
                                      stopped=False, timeout=timeout)
        self.stage = VelocityStage(self._build(), scenario.robot_parameters(values),
                                   values['control_period'], timeout,
                                   veto=lambda: self.watchdog.stale_reason,
                                   command_feedback=values['command_feedback'])
        # On the steady clock: a sim-clock timer costs work at every /clock value.
        self.create_timer(timeout / 4.0, self._watchdog,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._command = TwistStamped() if stamped else Twist()  # refilled for every answer
        self._force = WrenchStamped()
        self.get_logger().info('mode {}, control period {:g} s'.format(
            values['mode'], values['control_period']))

    def _build(self):
        values = self.params.as_dict()
        return make_controller(values['mode'], scenario.robot_parameters(values).dynamics,
                               scenario.dynamic_gains(values))

    def _on_change(self, changed) -> None:
        previous = self.stage.controller
        self.stage.controller = self._build()
        self.stage.input_timeout = self.watchdog.timeout = self.params['input_timeout']
        if 'mode' not in changed:  # new gains: keep the controller's states
            self.stage.controller.reset(previous.tau, previous.d_hat)
        self.get_logger().info('parameters changed: {}'.format(', '.join(sorted(changed))))

    def _on_odom(self, msg: Odometry) -> None:
        stamp = to_seconds(msg.header.stamp)
        self.watchdog.seen('odom', stamp)
        self._frame = msg.child_frame_id or 'base_link'
        twist_in = msg.twist.twist
        self._publish(self.stage.add_odom(stamp, (twist_in.linear.x, twist_in.angular.z)))

    def _on_reference(self, msg: TwistStamped) -> None:
        stamp = to_seconds(msg.header.stamp)
        self.watchdog.seen('velocity_reference', stamp)
        v_c = (msg.twist.linear.x, msg.twist.angular.z)
        self._publish(self.stage.add_velocity_reference(stamp, v_c))

    def _on_applied(self, msg: TwistStamped) -> None:
        self.stage.applied(to_seconds(msg.header.stamp))

    def _on_supervision(self, msg: String) -> None:
        if msg.data.startswith(OUT_OF_ENVELOPE):
            self.get_logger().warning('robot: {}'.format(msg.data))
        else:
            self.get_logger().info('robot: {}'.format(msg.data))

    def _publish(self, answers: Iterable[Answer]) -> None:
        for answer in answers:
            # The command first: the plant waits for it; the rest is off the path.
            if isinstance(self._command, TwistStamped):
                fill_twist_stamped(self._command, answer.time, self._frame, *answer.command)
            else:
                fill_twist(self._command, *answer.command)
            self.cmd_pub.publish(self._command)
            self.force_pub.publish(fill_wrench_stamped(self._force, answer.time, self._frame,
                                                       *answer.force))
            if answer.reason == NOT_YET_APPLIED:  # every start with command_feedback
                self.get_logger().info(answer.reason, once=True)
            else:
                self.watchdog.account(answer.reason)

    def _watchdog(self) -> None:
        now = node_seconds(self)
        self._publish(self.stage.expire(now))
        reason = self.watchdog.check(now)
        if reason is not None:
            self._publish([self.stage.stop(now, reason)])


#: The node class, for running several nodes in one process.
NODE_CLASS = DynamicControllerNode


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(DynamicControllerNode, args, 'dynamic_controller', __doc__,
                      DYNAMIC_CONTROLLER))


if __name__ == '__main__':
    main()

"""
``kinematic_controller``: ``reference`` + ``odom`` -> ``velocity_reference`` (v_c).

An adapter around :class:`~wmr_backstepping.runtime.stages.PositionStage`: each ``odom`` is
answered with the reference of its own instant (carried forward with its derivatives
between reference points), and ``velocity_reference`` is stamped with the odometry stamp so
the velocity loop can pair them. In lock-step an odom waits for the reference of its
instant (the simulated clock stands still meanwhile); in real time it is answered at once.
When ``odom`` or ``reference`` goes stale (older than ``input_timeout`` on the node clock)
it publishes zero and warns (throttled), and resumes when they return.
"""

import sys
from typing import Iterable, List, Optional

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import KINEMATIC_CONTROLLER
from wmr_backstepping.core.kinematic import KinematicController
from wmr_backstepping.messages.conversions import (
    fill_twist_stamped, odometry_state, reference_samples, to_seconds)
from wmr_backstepping.nodes.clocks import node_seconds
from wmr_backstepping.nodes.parameters import builds, declare_parameters
from wmr_backstepping.nodes.process import run_node
from wmr_backstepping.nodes.qos import link_subscription
from wmr_backstepping.runtime.stages import Answer, PositionStage
from wmr_backstepping.runtime.watchdog import InputWatchdog


class KinematicControllerNode(Node):
    """The position loop as a node."""

    def __init__(self) -> None:
        super().__init__('kinematic_controller')
        self.params = declare_parameters(
            self, KINEMATIC_CONTROLLER, builds(scenario.kinematic_gains), self._on_change)
        values = self.params.as_dict()
        self.stage = PositionStage(scenario.kinematic_gains(values), values['input_timeout'],
                                   values['lock_step'])
        self.publisher = self.create_publisher(TwistStamped, 'velocity_reference', 10)
        self.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_reference, 10)
        link_subscription(self, Odometry, 'odom', self._on_odom)
        self._frame = 'base_link'
        self.watchdog = InputWatchdog(self.get_logger(), ['odom'], 'stopping',
                                      'inputs present: tracking', stopped=True,
                                      timeout=values['input_timeout'])
        # On the steady clock: a sim-clock timer costs work at every /clock value.
        self.create_timer(values['input_timeout'] / 4.0, self._watchdog,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._message = TwistStamped()  # refilled for every answer

    def _on_change(self, changed) -> None:
        values = self.params.as_dict()
        self.stage.controller = KinematicController(scenario.kinematic_gains(values))
        self.stage.input_timeout = self.watchdog.timeout = values['input_timeout']

    def _on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            points = reference_samples(msg)
        except ValueError as exc:
            self.get_logger().warning('ignoring reference: {}'.format(exc),
                                      throttle_duration_sec=2.0)
            return
        self._publish(self.stage.add_reference(points))

    def _on_odom(self, msg: Odometry) -> None:
        stamp = to_seconds(msg.header.stamp)
        self.watchdog.seen('odom', stamp)
        self._frame = msg.child_frame_id or 'base_link'
        self._publish(self.stage.add_odom(stamp, odometry_state(msg)))

    def _publish(self, answers: Iterable[Answer]) -> None:
        for answer in answers:
            self.publisher.publish(fill_twist_stamped(self._message, answer.time, self._frame,
                                                      *answer.command))
            self.watchdog.account(answer.reason)

    def _watchdog(self) -> None:
        now = node_seconds(self)
        self._publish(self.stage.expire(now))
        reason = self.watchdog.check(now)
        if reason is not None:
            self._publish([Answer(now, (0.0, 0.0), reason)])


#: The node class, for running several nodes in one process.
NODE_CLASS = KinematicControllerNode


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(KinematicControllerNode, args, 'kinematic_controller', __doc__,
                      KINEMATIC_CONTROLLER))


if __name__ == '__main__':
    main()

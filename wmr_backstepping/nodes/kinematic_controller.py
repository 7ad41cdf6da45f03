"""
``kinematic_controller``: ``reference`` + ``odom`` -> ``velocity_reference`` (v_c).

Runs on the arrival of each ``odom``: the last reference is carried to the odometry stamp
with its derivatives, and ``velocity_reference`` is stamped with the odometry stamp so the
velocity loop can pair them. When ``odom`` or ``reference`` goes stale (older than
``input_timeout``) it publishes zero and warns (throttled), and resumes when they return.
"""

import sys
from typing import List, Optional

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_backstepping import scenario
from wmr_backstepping.core.kinematic import KinematicController
from wmr_backstepping.core.trajectory import extrapolate
from wmr_backstepping.nodes.common import declare_parameters, run_node
from wmr_backstepping.nodes.conversions import (
    odometry_state, reference_sample, to_seconds, twist_stamped)
from wmr_backstepping.specs import KINEMATIC_CONTROLLER


def _check(values) -> Optional[str]:
    try:
        scenario.kinematic_gains(values)
    except ValueError as exc:
        return str(exc)
    return None


class KinematicControllerNode(Node):
    """The position loop as a node."""

    def __init__(self) -> None:
        super().__init__('kinematic_controller')
        self.params = declare_parameters(self, KINEMATIC_CONTROLLER, _check, self._on_change)
        self.controller = KinematicController(scenario.kinematic_gains(self.params.as_dict()))
        self.publisher = self.create_publisher(TwistStamped, 'velocity_reference', 10)
        self.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_reference, 10)
        self.create_subscription(Odometry, 'odom', self._on_odom, 10)
        self._reference = None
        self._odom_frame = 'base_link'
        # Staleness is judged on the node clock: wall time on a robot, sim time in lock-step
        # (where a paused plant is not a fault: it brakes on its own cmd_timeout).
        self._last_odom_time: Optional[float] = None
        self._stopped = True
        self.create_timer(self.params['input_timeout'] / 4.0, self._watchdog)

    def _on_change(self, changed) -> None:
        self.controller = KinematicController(scenario.kinematic_gains(self.params.as_dict()))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            self._reference = reference_sample(msg)
        except ValueError as exc:
            self.get_logger().warning('ignoring reference: {}'.format(exc),
                                      throttle_duration_sec=2.0)

    def _on_odom(self, msg: Odometry) -> None:
        self._last_odom_time = self._now()
        self._odom_frame = msg.child_frame_id or 'base_link'
        stamp = to_seconds(msg.header.stamp)
        timeout = self.params['input_timeout']
        if self._reference is None or stamp - self._reference[0] > timeout:
            self._stop(msg.header.stamp, 'no reference for {:.2f} s'.format(timeout)
                       if self._reference is not None else 'no reference yet')
            return
        ref_stamp, sample = self._reference
        desired = extrapolate(sample, stamp - ref_stamp)
        state = odometry_state(msg)
        u_c, w_c = self.controller.compute(state.x, state.y, state.yaw, desired.position,
                                           desired.velocity)
        if self._stopped:
            self.get_logger().info('inputs present: tracking')
            self._stopped = False
        self.publisher.publish(twist_stamped(msg.header.stamp, self._odom_frame, u_c, w_c))

    def _stop(self, stamp, reason: str) -> None:
        if not self._stopped:
            self.get_logger().warning('stopping: {}'.format(reason))
            self._stopped = True
        else:
            self.get_logger().warning('stopped: {}'.format(reason), throttle_duration_sec=5.0)
        self.publisher.publish(twist_stamped(stamp, self._odom_frame, 0.0, 0.0))

    def _watchdog(self) -> None:
        if self._last_odom_time is None:
            return
        if self._now() - self._last_odom_time > self.params['input_timeout']:
            self._stop(self.get_clock().now().to_msg(),
                       'odom stale for more than {:.2f} s'.format(self.params['input_timeout']))


#: The node class, for running several nodes in one process.
NODE_CLASS = KinematicControllerNode


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(KinematicControllerNode, args, 'kinematic_controller', __doc__,
                      KINEMATIC_CONTROLLER))


if __name__ == '__main__':
    main()

"""
``kinematic_controller``: ``reference`` + ``odom`` -> ``velocity_reference`` (v_c).

Runs on the arrival of each ``odom``: the last reference is carried to the odometry stamp
with its derivatives, and ``velocity_reference`` is stamped with the odometry stamp so the
velocity loop can pair them. With ``reference_wait`` > 0 (lock-step scenarios) an odom
newer than the last reference waits, up to that much wall time, for the reference of its
own instant, so the result does not depend on process scheduling. When ``odom`` or
``reference`` goes stale (older than ``input_timeout``) it publishes zero and warns
(throttled), and resumes when they return.
"""

import bisect
import sys
from typing import List, Optional, Tuple

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import KINEMATIC_CONTROLLER
from wmr_backstepping.core.kinematic import KinematicController
from wmr_backstepping.core.trajectory import extrapolate, TrajectorySample
from wmr_backstepping.messages.conversions import (
    odometry_state, reference_samples, to_seconds, twist_stamped)
from wmr_backstepping.nodes.common import (
    builds, declare_parameters, HeldInput, InputWatchdog, run_node)

#: Reference points kept for answering odometry by its own instant.
REFERENCE_HISTORY = 200


class KinematicControllerNode(Node):
    """The position loop as a node."""

    def __init__(self) -> None:
        super().__init__('kinematic_controller')
        self.params = declare_parameters(
            self, KINEMATIC_CONTROLLER, builds(scenario.kinematic_gains), self._on_change)
        self.controller = KinematicController(scenario.kinematic_gains(self.params.as_dict()))
        self.publisher = self.create_publisher(TwistStamped, 'velocity_reference', 10)
        self.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_reference, 10)
        self.create_subscription(Odometry, 'odom', self._on_odom, 10)
        self._times: List[float] = []  # instants of the kept reference points [s]
        self._samples: List[TrajectorySample] = []
        self._odom_frame = 'base_link'
        self.watchdog = InputWatchdog(self, ['odom'], 'stopping', 'inputs present: tracking',
                                      stopped=True)
        self.create_timer(self.params['input_timeout'] / 4.0, self._watchdog)
        # An odom newer than the last reference, held until the reference of its instant
        # arrives (lock-step determinism).
        self._held: Optional[HeldInput] = None
        if self.params['reference_wait'] > 0.0:
            self._held = HeldInput(self, lambda: self.params['reference_wait'],
                                   self._reference_late)

    def _on_change(self, changed) -> None:
        self.controller = KinematicController(scenario.kinematic_gains(self.params.as_dict()))

    def _on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            points = reference_samples(msg)
        except ValueError as exc:
            self.get_logger().warning('ignoring reference: {}'.format(exc),
                                      throttle_duration_sec=2.0)
            return
        # Keep recent points by instant, so an odom answered after a newer reference message
        # still gets the point of its own instant (callbacks are not run in arrival order).
        for time, sample in points:
            index = bisect.bisect_left(self._times, time - 1e-9)
            if index < len(self._times) and abs(self._times[index] - time) <= 1e-9:
                self._samples[index] = sample
            else:
                self._times.insert(index, time)
                self._samples.insert(index, sample)
        del self._times[:-REFERENCE_HISTORY], self._samples[:-REFERENCE_HISTORY]
        released = self._held.take_reached(self._times[-1]) if self._held is not None else None
        if released is not None:
            self._answer(released)

    def _reference_for(self, stamp: float) -> Optional[Tuple[float, TrajectorySample]]:
        """Return the latest kept (time, sample) at or before ``stamp`` (else the oldest)."""
        if not self._times:
            return None
        index = max(bisect.bisect_right(self._times, stamp + 1e-9) - 1, 0)
        return self._times[index], self._samples[index]

    def _reference_late(self, msg: Odometry) -> None:
        self.get_logger().warning(
            'reference late at t = {:.3f} s: carrying the last one forward'.format(
                to_seconds(msg.header.stamp)), throttle_duration_sec=5.0)
        self._answer(msg)

    def _on_odom(self, msg: Odometry) -> None:
        self.watchdog.seen('odom')
        self._odom_frame = msg.child_frame_id or 'base_link'
        stamp = to_seconds(msg.header.stamp)
        latest = self._times[-1] if self._times else None
        # Wait only for a reference that is running late; before the first one there is
        # nothing to wait for (at t = 0 of a lock-step run the first tick is one period on).
        if self._held is not None and latest is not None and \
                stamp - self.params['input_timeout'] <= latest < stamp - 1e-9:
            self._held.hold(msg)  # a newer odom replaces it (lock-step sends none meanwhile)
            return
        self._answer(msg)

    def _answer(self, msg: Odometry) -> None:
        """Publish the velocity reference answering one odom."""
        stamp = to_seconds(msg.header.stamp)
        timeout = self.params['input_timeout']
        reference = self._reference_for(stamp)
        if reference is None or stamp - reference[0] > timeout:
            self._stop(msg.header.stamp, 'no reference for {:.2f} s'.format(timeout)
                       if reference is not None else 'no reference yet')
            return
        ref_stamp, sample = reference
        desired = extrapolate(sample, stamp - ref_stamp)
        state = odometry_state(msg)
        u_c, w_c = self.controller.compute(state.x, state.y, state.yaw, desired.position,
                                           desired.velocity)
        self.watchdog.resume()
        self.publisher.publish(twist_stamped(msg.header.stamp, self._odom_frame, u_c, w_c))

    def _stop(self, stamp, reason: str) -> None:
        self.watchdog.stop(reason)
        self.publisher.publish(twist_stamped(stamp, self._odom_frame, 0.0, 0.0))

    def _watchdog(self) -> None:
        reason = self.watchdog.stale(self.params['input_timeout'])
        if reason is not None:
            self._stop(self.get_clock().now().to_msg(), reason)


#: The node class, for running several nodes in one process.
NODE_CLASS = KinematicControllerNode


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(KinematicControllerNode, args, 'kinematic_controller', __doc__,
                      KINEMATIC_CONTROLLER))


if __name__ == '__main__':
    main()

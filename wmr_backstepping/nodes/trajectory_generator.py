"""
``trajectory_generator``: publishes the reference h_d, h_d', h_d'' and the whole path.

Publishes ``reference`` (trajectory_msgs/MultiDOFJointTrajectory: the point of the stamp,
then ``preview_steps`` points one control period apart, each point's ``time_from_start``
its offset from the stamp) every ``control_period`` of the
node clock (sim time works; with a sim clock coarser than that, once per clock value, so
``preview_steps`` should cover a clock step) and ``reference_path``
(nav_msgs/Path, transient local) once. The reference time is clock time minus
``start_time``. Until the first tick (while a simulation waits to start) each new
subscriber of ``reference`` is sent the reference of the current instant.
"""

import math
import sys
from typing import List, Optional

from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.timer import Timer
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import TRAJECTORY_GENERATOR
from wmr_backstepping.messages.conversions import (
    fill_reference, from_seconds, nanoseconds_to_seconds, path_message, reference_message)
from wmr_backstepping.nodes.common import builds, declare_parameters, run_node
from wmr_backstepping.runtime.reference import reference_points

#: How often new reference subscribers are looked for before the first tick [s, wall].
GREET_PERIOD = 0.1

#: QoS of reference_path: latched for late viewers (RViz, the recorder).
PATH_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      reliability=ReliabilityPolicy.RELIABLE)


class TrajectoryGenerator(Node):
    """Publish the reference trajectory."""

    def __init__(self, **node_options) -> None:
        super().__init__('trajectory_generator', **node_options)
        self.params = declare_parameters(self, TRAJECTORY_GENERATOR,
                                         builds(scenario.trajectory))
        self.trajectory = scenario.trajectory(self.params.as_dict())
        self.reference_pub = self.create_publisher(MultiDOFJointTrajectory, 'reference', 10)
        self.path_pub = self.create_publisher(Path, 'reference_path', PATH_QOS)
        self._path_sent = False
        self._reference: Optional[MultiDOFJointTrajectory] = None
        self._last_tick: Optional[int] = None  # clock time of the last reference [ns]
        self.timer = self.create_timer(self.params['control_period'], self._tick)
        self._greeted = 0  # reference subscribers sent the reference of the waiting instant
        self._greet_timer: Optional[Timer] = self.create_timer(
            GREET_PERIOD, self._greet, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _path_span(self) -> float:
        span = self.params['path_duration']
        if span > 0.0:
            return span
        period = getattr(self.trajectory, 'period', None)
        if period is not None and math.isfinite(period):
            return period
        total = self.trajectory.duration
        return total if math.isfinite(total) else 60.0

    def _greet(self) -> None:
        """
        Until the first tick, send the reference of the current instant to new subscribers.

        Under sim time the first tick comes one period after the clock starts moving, and
        a lock-step plant moves it only once its first odom is answered: without this the
        kinematic controller would answer the odoms before that tick with zero.
        """
        if self._greet_timer is None:  # a call already queued when the first tick ran
            return
        count = self.reference_pub.get_subscription_count()
        if count > self._greeted:
            self._greeted = count
            self._publish(self.get_clock().now().nanoseconds)

    def _tick(self) -> None:
        nanoseconds = self.get_clock().now().nanoseconds
        # A sim clock coarser than the period (the plant's clock_period) jumps several
        # periods at once and the timer catches up with repeated calls at the same time:
        # one reference per clock value (its preview covers the instants jumped over).
        if nanoseconds == self._last_tick:
            return
        self._last_tick = nanoseconds
        if self._greet_timer is not None:  # time runs: the ticks take over
            self.destroy_timer(self._greet_timer)
            self._greet_timer = None
        self._publish(nanoseconds)

    def _publish(self, nanoseconds: int) -> None:
        """Publish the reference of a clock time (and, the first time, the path)."""
        now = nanoseconds_to_seconds(nanoseconds)
        if not self._path_sent:
            samples = self.trajectory.path(0.0, self._path_span(),
                                           self.params['path_samples'])
            self.path_pub.publish(path_message(from_seconds(now), self.params['frame_id'],
                                               samples))
            self._path_sent = True
        points = reference_points(self.trajectory, nanoseconds, self.params['start_time'],
                                  self.params['control_period'], self.params['preview_steps'])
        if self._reference is None or len(self._reference.points) != len(points):
            self._reference = reference_message(self.params['frame_id'], points)
        else:  # refilled in place: building 5 points anew is most of a tick's work
            fill_reference(self._reference, points)
        self.reference_pub.publish(self._reference)


#: The node class, for running several nodes in one process.
NODE_CLASS = TrajectoryGenerator


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(TrajectoryGenerator, args, 'trajectory_generator', __doc__,
                      TRAJECTORY_GENERATOR))


if __name__ == '__main__':
    main()

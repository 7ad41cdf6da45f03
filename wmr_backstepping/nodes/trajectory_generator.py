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

Plans at run time (docs/topics.md, "Plans at run time"; the schedule in
``runtime/schedule.py``, the mathematics in ``core/plan.py``): ``plan`` (nav_msgs/Path),
``goal_pose`` (geometry_msgs/PoseStamped) and
``clicked_point`` (geometry_msgs/PointStamped, appended to the pending waypoints) and the
Trigger services ``~/execute``, ``~/stop``, ``~/clear``. A new trajectory starts at the
last instant already sent (the farthest preview point), from the running reference's
position, velocity and acceleration there, so no point ever sent changes (lock-step keeps
working) and h_d, h_d', h_d'' do not jump. ``execution_state`` (std_msgs/String) and
``pending_waypoints`` (nav_msgs/Path) are latched. A ``loop_supervision`` stop of the robot
(arduino_bridge) holds the reference where it is until the robot drives again, then resumes
it from there, later by the time held (``core/plan.ReferenceHold``).
"""

import sys
from typing import List, Optional, Sequence

from geometry_msgs.msg import PointStamped, PoseStamped
from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.timer import Timer
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_backstepping.config import scenario
from wmr_backstepping.config.specs import TRAJECTORY_GENERATOR
from wmr_backstepping.core.plan import limits_from, PlanRefused
from wmr_backstepping.messages.conversions import (
    fill_reference, from_seconds, nanoseconds_to_seconds, path_message, quaternion_to_yaw,
    reference_message)
from wmr_backstepping.nodes.parameters import builds, declare_parameters
from wmr_backstepping.nodes.process import run_node
from wmr_backstepping.nodes.qos import SUPERVISION_QOS
from wmr_backstepping.runtime.reference import reference_points
from wmr_backstepping.runtime.schedule import IDLE, PlanSchedule
from wmr_backstepping.runtime.supervision import OUT_OF_ENVELOPE

#: How often new reference subscribers are looked for before the first tick [s, wall].
GREET_PERIOD = 0.1

#: QoS of reference_path: latched for late viewers (RViz, the recorder).
PATH_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      reliability=ReliabilityPolicy.RELIABLE)

#: QoS of execution_state and pending_waypoints: latched as well.
STATE_QOS = PATH_QOS


def _yaw(pose) -> Optional[float]:
    """Return the yaw [rad] of a pose's orientation, None for a zero quaternion (any)."""
    q = pose.orientation
    if q.x == 0.0 and q.y == 0.0 and q.z == 0.0 and q.w == 0.0:
        return None
    return quaternion_to_yaw(q)


def _stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


class TrajectoryGenerator(Node):
    """Publish the reference trajectory, and take plans while running."""

    def __init__(self, **node_options) -> None:
        super().__init__('trajectory_generator', **node_options)
        self.params = declare_parameters(self, TRAJECTORY_GENERATOR,
                                         builds(scenario.trajectory, limits_from))
        values = self.params.as_dict()
        self.schedule = PlanSchedule(scenario.trajectory(values), limits_from(values),
                                     values['path_samples'], values['path_duration'])
        self.reference_pub = self.create_publisher(MultiDOFJointTrajectory, 'reference', 10)
        self.path_pub = self.create_publisher(Path, 'reference_path', PATH_QOS)
        self.state_pub = self.create_publisher(String, 'execution_state', STATE_QOS)
        self.pending_pub = self.create_publisher(Path, 'pending_waypoints', STATE_QOS)
        self._path_sent = False
        self._reference: Optional[MultiDOFJointTrajectory] = None
        self._last_tick: Optional[int] = None  # clock time of the last reference [ns]
        self._sent_until: Optional[int] = None  # the farthest instant sent [ns]
        self.create_subscription(Path, 'plan', self._on_plan, 10)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, 10)
        self.create_subscription(PointStamped, 'clicked_point', self._on_point, 10)
        # The robot's supervision stops (arduino_bridge): the reference waits for the robot.
        self.create_subscription(String, 'loop_supervision', self._on_supervision,
                                 SUPERVISION_QOS)
        self.create_service(Trigger, '~/execute', self._on_execute)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self.create_service(Trigger, '~/clear', self._on_clear)
        self._publish_state(IDLE)
        self._publish_pending()
        self.timer = self.create_timer(self.params['control_period'], self._tick)
        self._greeted = 0  # reference subscribers sent the reference of the waiting instant
        self._greet_timer: Optional[Timer] = self.create_timer(
            GREET_PERIOD, self._greet, clock=Clock(clock_type=ClockType.STEADY_TIME))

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
        state = self.schedule.advance(
            nanoseconds_to_seconds(nanoseconds) - self.params['start_time'])
        if state is not None:
            self._publish_state(state)

    def _publish(self, nanoseconds: int) -> None:
        """Publish the reference of a clock time (and, the first time, the path)."""
        if not self._path_sent:
            self._publish_path(self.schedule.first_path(), nanoseconds)
        points = reference_points(self.schedule.trajectory, nanoseconds,
                                  self.params['start_time'], self.params['control_period'],
                                  self.params['preview_steps'])
        step = int(round(self.params['control_period'] * 1e9))
        last = nanoseconds + self.params['preview_steps'] * step
        self._sent_until = last if self._sent_until is None else max(self._sent_until, last)
        if self._reference is None or len(self._reference.points) != len(points):
            self._reference = reference_message(self.params['frame_id'], points)
        else:  # refilled in place: building 5 points anew is most of a tick's work
            fill_reference(self._reference, points)
        self.reference_pub.publish(self._reference)

    def _publish_path(self, samples, nanoseconds: Optional[int] = None) -> None:
        """Publish a path stamped with a clock time (now by default)."""
        if nanoseconds is None:
            nanoseconds = self.get_clock().now().nanoseconds
        stamp = from_seconds(nanoseconds_to_seconds(nanoseconds))
        self.path_pub.publish(path_message(stamp, self.params['frame_id'], samples))
        self._path_sent = True

    # -- plans at run time -------------------------------------------------------------

    def switch_time(self) -> float:
        """
        Return the reference time [s] at which a new trajectory takes over.

        It is the farthest instant already sent (a preview point included), or now before
        anything was sent: every point a controller holds stays valid.
        """
        nanoseconds = self.get_clock().now().nanoseconds
        if self._sent_until is not None:
            nanoseconds = max(nanoseconds, self._sent_until)
        return nanoseconds_to_seconds(nanoseconds) - self.params['start_time']

    def _publish_state(self, state: str) -> None:
        self.state_pub.publish(String(data=state))

    def _publish_pending(self) -> None:
        msg = Path()
        msg.header.frame_id = self.params['frame_id']
        msg.header.stamp = self.get_clock().now().to_msg()
        for x, y in self.schedule.pending:
            pose = PoseStamped()
            pose.header = msg.header
            pose.pose.position.x, pose.pose.position.y = x, y
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.pending_pub.publish(msg)

    def _refuse(self, what: str, reason: str) -> str:
        """Warn once, publish the refusal and return its text; the trajectory continues."""
        self.get_logger().warning(f'{what} refused: {reason}')
        self._publish_state(f'refused: {reason}')
        return reason

    def _frame_reason(self, frame_id: str) -> Optional[str]:
        if frame_id != self.params['frame_id']:
            return f'frame {frame_id!r} is not the reference frame {self.params["frame_id"]!r}'
        return None

    def _started(self, samples) -> None:
        """Publish the path of a trajectory just started and the state it put."""
        self._publish_path(samples)
        self._publish_state(self.schedule.state)

    def start_plan(self, points: Sequence[tuple], times: Optional[Sequence[float]] = None,
                   what: str = 'plan') -> Optional[str]:
        """
        Start a plan through ``points`` from the running reference.

        :param points: waypoints (x, y) [m]
        :param times: absolute node-clock time of each waypoint [s], or None
        :param what: what is started, for the warning
        :returns: the reason it was refused, or None when it runs
        """
        offset = self.params['start_time']
        try:
            samples = self.schedule.plan(points, self.switch_time(),
                                         None if times is None else [t - offset for t in times])
        except PlanRefused as exc:
            return self._refuse(what, str(exc))
        self._started(samples)
        return None

    def _on_plan(self, msg: Path) -> None:
        reason = self._frame_reason(msg.header.frame_id)
        for index, pose in enumerate(msg.poses):
            if reason is None and pose.header.frame_id not in ('', msg.header.frame_id):
                reason = f'pose {index}: {self._frame_reason(pose.header.frame_id)}'
        if reason is not None:
            self._refuse('plan', reason)
            return
        points = [(pose.pose.position.x, pose.pose.position.y) for pose in msg.poses]
        stamps = [_stamp_seconds(pose.header.stamp) for pose in msg.poses]
        times = None
        if any(stamps):
            if not all(stamps):
                self._refuse('plan', 'some poses are stamped and some not (stamps are the '
                             'times of the waypoints: set all or none)')
                return
            times = stamps
        if self.start_plan(points, times) is None:
            self.schedule.clear()
            self._publish_pending()

    def _on_goal(self, msg: PoseStamped) -> None:
        reason = self._frame_reason(msg.header.frame_id)
        if reason is not None:
            self._refuse('goal_pose', reason)
            return
        goal = (msg.pose.position.x, msg.pose.position.y)
        try:
            samples = self.schedule.goal(goal, _yaw(msg.pose), self.switch_time())
        except PlanRefused as exc:
            self._refuse('goal_pose', str(exc))
            return
        self._started(samples)

    def _on_point(self, msg: PointStamped) -> None:
        reason = self._frame_reason(msg.header.frame_id)
        if reason is None:
            reason = self.schedule.add_point((msg.point.x, msg.point.y))
        if reason is not None:
            self._refuse('clicked_point', reason)
            return
        self._publish_pending()

    def _on_execute(self, request: Trigger.Request,
                    response: Trigger.Response) -> Trigger.Response:
        count = len(self.schedule.pending)
        try:
            samples = self.schedule.execute(self.switch_time())
        except PlanRefused as exc:
            response.success = False
            response.message = self._refuse('execute', str(exc))
            return response
        self._started(samples)
        self._publish_pending()
        response.success = True
        response.message = f'executing {count} waypoints'
        return response

    def _on_stop(self, request: Trigger.Request,
                 response: Trigger.Response) -> Trigger.Response:
        at = self.switch_time()
        samples, rest = self.schedule.stop(at)
        self._started(samples)
        response.success = True
        response.message = f'stopping: at rest {max(rest - at, 0.0):.2f} s from now'
        return response

    def _on_supervision(self, msg: String) -> None:
        said = self.schedule.supervised(msg.data.startswith(OUT_OF_ENVELOPE),
                                        self.switch_time())
        if said is not None:
            self.get_logger().info(said)

    def _on_clear(self, request: Trigger.Request,
                  response: Trigger.Response) -> Trigger.Response:
        count = self.schedule.clear()
        self._publish_pending()
        response.success = True
        response.message = f'cleared {count} pending waypoints'
        return response


#: The node class, for running several nodes in one process.
NODE_CLASS = TrajectoryGenerator


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(TrajectoryGenerator, args, 'trajectory_generator', __doc__,
                      TRAJECTORY_GENERATOR))


if __name__ == '__main__':
    main()

"""
``web_planner``: a page in the browser that shows the robot live and plans its path.

It serves ``http://<host>:<port>/`` (loopback by default) from files of the package
(``wmr_backstepping/web/``: hand-written HTML, JavaScript and CSS, nothing from the
internet). The page draws the reference path, the robot (pose, heading, the point h at
``a`` ahead and its trail), the distance error, the velocities and commands, the force
estimate against the true disturbance, the controller's mode and the execution state; on
it one clicks waypoints, chooses a speed and runs the plan (``plan``: the generator runs
it as it gets it and says so on ``execution_state``), stops it
(``trajectory_generator/stop``) and, in simulation, pushes the robot (``push``).

Threads: the ROS executor runs the subscriptions, which only copy the newest data into a
lock-protected :class:`LiveState`; an aiohttp server runs in its own thread with its own
asyncio loop, pushes a snapshot to every page ``update_rate`` times a second and hands the
page's commands, once checked (``web/protocol.py``), to one worker that publishes and
calls services from a thread pool, never from or blocking the executor.

WebSocket messages are JSON objects with a ``type`` (docs in ``wmr_backstepping/web/``
``README.md``). A page's message is refused, with an ``error`` answer and no effect, when
it is not text, larger than :data:`MAX_MESSAGE_BYTES`, beyond :data:`MAX_MESSAGES_PER_S`,
not JSON, or not one of the commands the protocol's schema allows (served at
``/protocol.schema.json``). A WebSocket whose ``Origin`` is not the served page is refused
with 403.
"""

import sys
import time
from typing import Any, Dict, List, Optional, Tuple

from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.specs import WEB_PLANNER
from wmr_backstepping.messages.conversions import from_seconds, quaternion_to_yaw, to_seconds
from wmr_backstepping.nodes.clocks import node_seconds, SteadyClock
from wmr_backstepping.nodes.parameters import declare_parameters
from wmr_backstepping.nodes.process import run_node
from wmr_backstepping.nodes.qos import link_subscription
from wmr_backstepping.web.protocol import hello_message, PLAN_ACK_WAIT, plan_stamps
from wmr_backstepping.web.server import LiveState, read_files, SERVICES, WebServer

#: Reliable and transient local: the last value is there for a late reader.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


# -- the node -------------------------------------------------------------------------------

class WebPlanner(Node):
    """The browser planner as a node: ROS inputs to pages, page commands to ROS."""

    def __init__(self, **node_options) -> None:
        super().__init__('web_planner', **node_options)
        self.params = declare_parameters(self, WEB_PLANNER)
        values = self.params.as_dict()
        self.limits = {name: values[name] for name in
                       ('max_waypoints', 'max_speed', 'max_push_force', 'max_push_torque')}
        self.live = LiveState()
        link_subscription(self, Odometry, 'odom', self._on_odom)
        self.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_reference, 10)
        self.create_subscription(Path, 'reference_path', self._on_path, LATCHED)
        for topic in ('force_estimate', 'disturbance'):
            self.create_subscription(WrenchStamped, topic,
                                     lambda msg, topic=topic: self._on_wrench(topic, msg), 10)
        link_subscription(self, TwistStamped, 'cmd_vel',
                          lambda msg: self._on_twist('cmd_vel', msg))
        self.create_subscription(TwistStamped, 'velocity_reference',
                                 lambda msg: self._on_twist('velocity_reference', msg), 10)
        self.create_subscription(String, 'execution_state', self._on_execution, LATCHED)
        self.plan_pub = self.create_publisher(Path, 'plan', 10)
        self.push_pub = self.create_publisher(WrenchStamped, 'push', 10)
        self.triggers = {name: self.create_client(Trigger, service)
                         for name, service in SERVICES.items()}
        self.mode_client = self.create_client(
            GetParameters, values['controller_node'] + '/get_parameters')
        self._mode_future = None
        self.steady = SteadyClock()
        self.create_timer(values['mode_poll_period'], self._poll_mode,
                          clock=self.steady.ros_clock)
        try:
            files = read_files()
        except OSError as exc:
            raise ConfigError('the page files are missing from the package: {}'.format(exc))
        self.server = WebServer(self, values['host'], values['port'], files, self.steady)
        self.server.start()
        self.get_logger().info('serving the planner on http://{}:{}/'.format(
            values['host'] if ':' not in values['host'] else '[{}]'.format(values['host']),
            values['port']))

    # -- ROS inputs: copy and return ----------------------------------------------------

    def _on_odom(self, msg: Odometry) -> None:
        odom = {'x': msg.pose.pose.position.x, 'y': msg.pose.pose.position.y,
                'yaw': quaternion_to_yaw(msg.pose.pose.orientation),
                'u': msg.twist.twist.linear.x, 'w': msg.twist.twist.angular.z,
                'stamp': to_seconds(msg.header.stamp), 'received_wall': time.time()}
        with self.live.lock:
            self.live.odom = odom
            self.live.odom_count += 1

    def _on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        if not msg.points or not msg.points[0].transforms:
            return
        translation = msg.points[0].transforms[0].translation
        with self.live.lock:
            self.live.h_d = (translation.x, translation.y)

    def _on_path(self, msg: Path) -> None:
        points = [(pose.pose.position.x, pose.pose.position.y) for pose in msg.poses]
        with self.live.lock:
            self.live.path = points
            self.live.path_frame = msg.header.frame_id
            self.live.path_version += 1

    def _on_wrench(self, topic: str, msg: WrenchStamped) -> None:
        with self.live.lock:
            self.live.wrenches[topic] = (msg.wrench.force.x, msg.wrench.torque.z)

    def _on_twist(self, topic: str, msg: TwistStamped) -> None:
        with self.live.lock:
            self.live.twists[topic] = (msg.twist.linear.x, msg.twist.angular.z)

    def _on_execution(self, msg: String) -> None:
        with self.live.lock:
            self.live.execution = msg.data

    def _poll_mode(self) -> None:
        pending = self._mode_future
        if pending is not None and not pending.done():
            pending.cancel()  # no answer within a poll period
            self.mode_client.remove_pending_request(pending)
            self._set_mode('unknown')
        if not self.mode_client.service_is_ready():
            self._set_mode('unknown')
            return
        self._mode_future = self.mode_client.call_async(GetParameters.Request(names=['mode']))
        self._mode_future.add_done_callback(self._on_mode)

    def _on_mode(self, future) -> None:
        response = None if future.cancelled() else future.result()
        values = [] if response is None else list(response.values)
        if values and values[0].type == ParameterType.PARAMETER_STRING:
            self._set_mode(values[0].string_value)
        else:
            self._set_mode('unknown')

    def _set_mode(self, mode: str) -> None:
        with self.live.lock:
            self.live.mode = mode

    # -- page commands (called from the server's thread pool) ---------------------------

    def now(self) -> float:
        """Return the node clock [s] (sim time under use_sim_time)."""
        return node_seconds(self)

    def hello(self) -> Dict[str, Any]:
        """Return the first message a page gets: the protocol and the limits."""
        return hello_message(self.params['update_rate'], self.params['a'], self.limits)

    def publish_plan(self, waypoints: List[Tuple[float, float]], speed: float) -> int:
        """
        Publish a plan of waypoints on ``plan`` and wait (briefly) for its readers.

        With ``speed`` 0 every pose has a zero stamp: the generator times the plan at its
        cruise speed. Otherwise each waypoint is stamped with its arrival at that speed
        along straight lines from the current reference point, starting ``plan_lead``
        after now (the node clock, sim time under ``use_sim_time``, as the generator's).

        :param waypoints: the points [m] in ``odom``
        :param speed: [m/s], 0 = the generator's cruise speed
        :returns: the number of waypoints
        """
        now = self.now()
        with self.live.lock:
            start = self.live.h_d
        stamps = plan_stamps(start, waypoints, speed, now + self.params['plan_lead'])
        msg = Path()
        msg.header.stamp = from_seconds(now)
        msg.header.frame_id = 'odom'
        for (x, y), stamp in zip(waypoints, stamps):
            pose = PoseStamped()
            pose.header.frame_id = 'odom'
            pose.header.stamp = from_seconds(stamp)
            pose.pose.position.x, pose.pose.position.y = x, y
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.plan_pub.publish(msg)
        # The answer to the page means the generator has it (reliable: acknowledged).
        self.plan_pub.wait_for_all_acked(Duration(seconds=PLAN_ACK_WAIT))
        self.get_logger().info('plan of {} waypoint(s) at {}'.format(
            len(waypoints), '{:g} m/s'.format(speed) if speed > 0 else 'cruise speed'))
        return len(waypoints)

    def publish_push(self, force: float, torque: float) -> None:
        """
        Publish a push on the simulated robot (zero removes it).

        :param force: along the heading [N]
        :param torque: yaw torque [N m]
        """
        msg = WrenchStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'base_link'
        msg.wrench.force.x, msg.wrench.torque.z = float(force), float(torque)
        self.push_pub.publish(msg)

    def call_trigger(self, name: str):
        """
        Call a Trigger service of the trajectory generator, without waiting.

        :param name: ``execute``, ``stop`` or ``clear``
        :returns: the rclpy future of the answer, or None when the service is not there
        """
        client = self.triggers[name]
        if not client.service_is_ready():
            return None
        return client.call_async(Trigger.Request())

    def destroy_node(self) -> None:
        """Stop the server (closing every page), then the node."""
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
        super().destroy_node()


#: The node class, for running several nodes in one process.
NODE_CLASS = WebPlanner


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(WebPlanner, args, 'web_planner', __doc__, WEB_PLANNER))


if __name__ == '__main__':
    main()

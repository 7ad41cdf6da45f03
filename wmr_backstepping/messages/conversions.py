"""
Conversions between core values and standard messages, in one place.

Nodes never do maths on message fields: they convert messages to plain values here, call
the core, and build new messages here.
"""

import math
from typing import List, Sequence, Tuple

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import (
    Pose, PoseStamped, Quaternion, Transform, TransformStamped, Twist, TwistStamped, WrenchStamped)
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from wmr_backstepping.core.model import RobotState, yaw_quaternion
from wmr_backstepping.core.trajectory import TrajectorySample
# The readers work on any message object; the nodes take them from here with the builders.
from wmr_backstepping.messages.fields import (  # noqa: F401
    nanoseconds_to_seconds, quaternion_to_yaw, reference_samples, split_seconds, to_seconds)

#: Joint name of the controlled point in ``reference``.
REFERENCE_JOINT = 'h'


def from_seconds(seconds: float) -> Time:
    """
    Convert seconds to a message time (rounded to the nanosecond).

    :param seconds: time [s], >= 0
    :returns: ``builtin_interfaces/Time``
    """
    sec, nanosec = split_seconds(seconds)
    return Time(sec=sec, nanosec=nanosec)


def duration(seconds: float) -> Duration:
    """
    Convert seconds to a message duration.

    :param seconds: [s], may be negative
    :returns: ``builtin_interfaces/Duration``
    """
    sec, nanosec = split_seconds(seconds)
    return Duration(sec=sec, nanosec=nanosec)


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """
    Return the quaternion of a rotation about z.

    :param yaw: [rad]
    :returns: the quaternion
    """
    w, x, y, z = yaw_quaternion(yaw)
    return Quaternion(x=x, y=y, z=z, w=w)


#: Odometry covariance diagonals (x, y, z, roll, pitch, yaw): the unobserved planar
#: components get a large variance, as diff_drive_controller does.
POSE_COVARIANCE_DIAGONAL = (1e-6, 1e-6, 1e6, 1e6, 1e6, 1e-6)
TWIST_COVARIANCE_DIAGONAL = (1e-6, 1e6, 1e6, 1e6, 1e6, 1e-6)


def _diagonal(values: Sequence[float]) -> List[float]:
    """Return a row-major 6 x 6 covariance with ``values`` on its diagonal."""
    matrix = [0.0] * 36
    for index, value in enumerate(values):
        matrix[7 * index] = float(value)
    return matrix


def odometry_message(stamp: Time, state: RobotState, odom_frame_id: str, base_frame_id: str,
                     pose_covariance_diagonal: Sequence[float] = POSE_COVARIANCE_DIAGONAL,
                     twist_covariance_diagonal: Sequence[float] = TWIST_COVARIANCE_DIAGONAL
                     ) -> Odometry:
    """
    Build ``odom``: pose of the axle centre in ``odom``, twist in ``base_link``.

    :param stamp: measurement time
    :param state: the measured state
    :param odom_frame_id: parent frame
    :param base_frame_id: child frame
    :param pose_covariance_diagonal: variances of x, y, z [m^2], roll, pitch, yaw [rad^2]
    :param twist_covariance_diagonal: variances of vx, vy, vz [m^2/s^2], wx, wy, wz
        [rad^2/s^2]
    :returns: the message
    """
    msg = Odometry()
    msg.header.frame_id = odom_frame_id
    msg.child_frame_id = base_frame_id
    msg.pose.covariance = _diagonal(pose_covariance_diagonal)
    msg.twist.covariance = _diagonal(twist_covariance_diagonal)
    return fill_odometry(msg, stamp, state)


def fill_odometry(msg: Odometry, stamp: Time, state: RobotState) -> Odometry:
    """
    Set the stamp, pose and twist of ``odom`` in place (frames and covariances stay).

    :param msg: the message to fill
    :param stamp: measurement time
    :param state: the measured state
    :returns: ``msg``
    """
    msg.header.stamp = stamp
    pose = msg.pose.pose
    pose.position.x = state.x
    pose.position.y = state.y
    pose.orientation.w, _, _, pose.orientation.z = yaw_quaternion(state.yaw)
    velocity = msg.twist.twist
    velocity.linear.x = state.u
    velocity.angular.z = state.w
    return msg


def odometry_state(msg: Odometry) -> RobotState:
    """
    Read the state out of ``odom``.

    :param msg: the message
    :returns: axle-centre pose and body velocities
    """
    pose = msg.pose.pose
    return RobotState(pose.position.x, pose.position.y, quaternion_to_yaw(pose.orientation),
                      msg.twist.twist.linear.x, msg.twist.twist.angular.z)


def _blank_point() -> MultiDOFJointTrajectoryPoint:
    point = MultiDOFJointTrajectoryPoint()
    transform = Transform()
    transform.rotation.w = 1.0
    point.transforms = [transform]
    point.velocities = [Twist()]
    point.accelerations = [Twist()]
    return point


def reference_message(frame_id: str,
                      points: Sequence[Tuple[float, TrajectorySample]]) -> MultiDOFJointTrajectory:
    """
    Build ``reference``: h_d, h_d', h_d'' at the stamp, then the preview points.

    The stamp is the first point's instant; each point's ``time_from_start`` is its offset
    from the stamp (the message's convention).

    :param frame_id: frame of the reference
    :param points: [(instant [s], sample)], the first at the stamp
    :returns: the message
    """
    msg = MultiDOFJointTrajectory()
    msg.header.frame_id = frame_id
    msg.joint_names = [REFERENCE_JOINT]
    msg.points = [_blank_point() for _ in points]
    return fill_reference(msg, points)


def fill_reference(msg: MultiDOFJointTrajectory,
                   points: Sequence[Tuple[float, TrajectorySample]]) -> MultiDOFJointTrajectory:
    """
    Set the stamp and the points of ``reference`` in place (as many points as it has).

    :param msg: a message from :func:`reference_message` with ``len(points)`` points
    :param points: [(instant [s], sample)], the first at the stamp
    :returns: ``msg``
    """
    stamp = points[0][0]
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_seconds(stamp)
    for point, (time, sample) in zip(msg.points, points):
        translation = point.transforms[0].translation
        translation.x, translation.y = sample.position
        velocity = point.velocities[0].linear
        velocity.x, velocity.y = sample.velocity
        acceleration = point.accelerations[0].linear
        acceleration.x, acceleration.y = sample.acceleration
        offset = point.time_from_start
        offset.sec, offset.nanosec = split_seconds(time - stamp)
    return msg


def reference_sample(msg: MultiDOFJointTrajectory) -> Tuple[float, TrajectorySample]:
    """
    Read the first point of ``reference`` (the reference at the stamp).

    :param msg: the message
    :returns: (stamp [s], sample)
    :raises ValueError: the message has no point or transform
    """
    return reference_samples(msg)[0]


def path_message(stamp: Time, frame_id: str, samples: Sequence[TrajectorySample]) -> Path:
    """
    Build ``reference_path``.

    :param stamp: time
    :param frame_id: frame of the path
    :param samples: trajectory samples
    :returns: the message
    """
    msg = Path()
    msg.header = Header(stamp=stamp, frame_id=frame_id)
    for sample in samples:
        pose = PoseStamped()
        pose.header = Header(stamp=stamp, frame_id=frame_id)
        pose.pose = Pose()
        pose.pose.position.x, pose.pose.position.y = sample.position
        heading = math.atan2(sample.velocity[1], sample.velocity[0])
        pose.pose.orientation = yaw_to_quaternion(heading)
        msg.poses.append(pose)
    return msg


def _set_stamp(header: Header, seconds: float, frame_id: str) -> None:
    """Set a header in place: the stamp of a time, and the frame."""
    header.stamp.sec, header.stamp.nanosec = split_seconds(seconds)
    header.frame_id = frame_id


def fill_twist(msg: Twist, linear: float, angular: float) -> Twist:
    """
    Set a planar twist in place (nodes refill one message per publisher: no allocation).

    :param msg: the message to fill
    :param linear: [m/s]
    :param angular: [rad/s]
    :returns: ``msg``
    """
    msg.linear.x = float(linear)
    msg.angular.z = float(angular)
    return msg


def twist(linear: float, angular: float) -> Twist:
    """
    Build a planar twist.

    :param linear: [m/s]
    :param angular: [rad/s]
    :returns: the message
    """
    return fill_twist(Twist(), linear, angular)


def command_velocities(msg) -> Tuple[float, float]:
    """
    Read a ``cmd_vel`` command, plain or stamped.

    :param msg: ``geometry_msgs/Twist`` or ``geometry_msgs/TwistStamped``
    :returns: (linear [m/s], angular [rad/s])
    """
    body = msg.twist if isinstance(msg, TwistStamped) else msg
    return body.linear.x, body.angular.z


def joint_state(stamp: Time, names: Sequence[str], positions: Sequence[float],
                velocities: Sequence[float]) -> JointState:
    """
    Build ``joint_states`` for the wheels.

    :param stamp: measurement time
    :param names: joint names
    :param positions: wheel angles [rad]
    :param velocities: wheel speeds [rad/s]
    :returns: the message
    """
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(value) for value in positions]
    msg.velocity = [float(value) for value in velocities]
    return msg


def fill_twist_stamped(msg: TwistStamped, seconds: float, frame_id: str, linear: float,
                       angular: float) -> TwistStamped:
    """
    Set a stamped planar twist in place.

    :param msg: the message to fill
    :param seconds: its stamp [s]
    :param frame_id: frame
    :param linear: [m/s]
    :param angular: [rad/s]
    :returns: ``msg``
    """
    _set_stamp(msg.header, seconds, frame_id)
    fill_twist(msg.twist, linear, angular)
    return msg


def fill_wrench_stamped(msg: WrenchStamped, seconds: float, frame_id: str, force: float,
                        torque: float) -> WrenchStamped:
    """
    Set a wrench with a force along x and a torque about z in place.

    :param msg: the message to fill
    :param seconds: its stamp [s]
    :param frame_id: frame
    :param force: [N]
    :param torque: [N m]
    :returns: ``msg``
    """
    _set_stamp(msg.header, seconds, frame_id)
    msg.wrench.force.x = float(force)
    msg.wrench.torque.z = float(torque)
    return msg


def twist_stamped(stamp: Time, frame_id: str, linear: float, angular: float) -> TwistStamped:
    """
    Build a stamped planar twist.

    :param stamp: time
    :param frame_id: frame
    :param linear: [m/s]
    :param angular: [rad/s]
    :returns: the message
    """
    msg = TwistStamped(header=Header(stamp=stamp, frame_id=frame_id))
    fill_twist(msg.twist, linear, angular)
    return msg


def wrench_stamped(stamp: Time, frame_id: str, force: float, torque: float) -> WrenchStamped:
    """
    Build a wrench with a force along x and a torque about z.

    :param stamp: time
    :param frame_id: frame
    :param force: [N]
    :param torque: [N m]
    :returns: the message
    """
    msg = WrenchStamped(header=Header(stamp=stamp, frame_id=frame_id))
    msg.wrench.force.x = float(force)
    msg.wrench.torque.z = float(torque)
    return msg


def fill_transform(msg: TransformStamped, odom: Odometry) -> TransformStamped:
    """
    Set ``odom``'s pose as the transform from its frame to its child frame, in place.

    What diff_drive_controller broadcasts on ``/tf`` with ``enable_odom_tf``: the same stamp,
    frames and pose as the odometry message.

    :param msg: the transform to fill
    :param odom: the odometry just published
    :returns: ``msg``
    """
    msg.header.stamp = odom.header.stamp
    msg.header.frame_id = odom.header.frame_id
    msg.child_frame_id = odom.child_frame_id
    pose = odom.pose.pose
    translation, rotation = msg.transform.translation, msg.transform.rotation
    translation.x, translation.y, translation.z = pose.position.x, pose.position.y, 0.0
    rotation.x, rotation.y = pose.orientation.x, pose.orientation.y
    rotation.z, rotation.w = pose.orientation.z, pose.orientation.w
    return msg

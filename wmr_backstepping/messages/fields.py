"""
Plain values out of message objects, by field name.

Works on rclpy messages and on the ones ``rosbags`` decodes from a bag alike, and imports
no message package, so the bag analysis needs no ROS install. The nodes use these through
:mod:`wmr_backstepping.messages.conversions`, where messages are also built.
"""

import math
from typing import Any, List, Tuple

from wmr_backstepping.core.trajectory import TrajectorySample


def to_seconds(stamp: Any) -> float:
    """
    Convert a message time (or duration) to seconds.

    :param stamp: ``builtin_interfaces/Time`` or ``Duration``
    :returns: seconds
    """
    return stamp.sec + stamp.nanosec * 1e-9


def quaternion_to_yaw(q: Any) -> float:
    """
    Return the yaw of a quaternion.

    :param q: the quaternion
    :returns: yaw [rad] in (-pi, pi]
    """
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _point_sample(point: Any) -> TrajectorySample:
    if not point.transforms:
        raise ValueError('reference point holds no transform')
    position = (point.transforms[0].translation.x, point.transforms[0].translation.y)
    velocity = (point.velocities[0].linear.x, point.velocities[0].linear.y) \
        if len(point.velocities) else (0.0, 0.0)
    acceleration = (point.accelerations[0].linear.x, point.accelerations[0].linear.y) \
        if len(point.accelerations) else (0.0, 0.0)
    return TrajectorySample(to_seconds(point.time_from_start), position, velocity, acceleration)


def reference_samples(msg: Any) -> List[Tuple[float, TrajectorySample]]:
    """
    Read every point of ``reference`` with the instant it is for.

    Point ``i`` is the reference at ``stamp + (t_i - t_0)``, with ``t`` the trajectory time
    in ``time_from_start``: the points after the first preview the next instants.

    :param msg: ``trajectory_msgs/MultiDOFJointTrajectory``
    :returns: [(time [s], sample)], in the message's order
    :raises ValueError: the message has no point, or a point has no transform
    """
    if not len(msg.points):
        raise ValueError('reference holds no point')
    stamp = to_seconds(msg.header.stamp)
    samples = [_point_sample(point) for point in msg.points]
    return [(stamp + sample.t - samples[0].t, sample) for sample in samples]

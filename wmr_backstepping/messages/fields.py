"""
Plain values out of message objects, by field name.

Works on rclpy messages and on the ones ``rosbags`` decodes from a bag alike, and imports
no message package, so the bag analysis needs no ROS install. The nodes use these through
:mod:`wmr_backstepping.messages.conversions`, where messages are also built.
"""

from typing import Any, List, Tuple

from wmr_backstepping.core.model import quaternion_yaw
from wmr_backstepping.core.trajectory import TrajectorySample


def split_seconds(seconds: float) -> Tuple[int, int]:
    """
    Split a time into the (sec, nanosec) fields of a message, rounded to the nanosecond.

    :param seconds: time [s]
    :returns: (sec, nanosec) with nanosec in [0, 1e9)
    """
    return divmod(int(round(seconds * 1e9)), 1_000_000_000)


def stamp_seconds(seconds: float) -> float:
    """
    Return a time as a node reads it back from a message stamp.

    :param seconds: time [s]
    :returns: ``sec + nanosec * 1e-9`` of its stamp (what :func:`to_seconds` gives)
    """
    sec, nanosec = split_seconds(seconds)
    return sec + nanosec * 1e-9


def nanoseconds_to_seconds(nanoseconds: int) -> float:
    """
    Convert a clock reading in nanoseconds to seconds, as :func:`to_seconds` reads a stamp.

    :param nanoseconds: time [ns]
    :returns: time [s]
    """
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return sec + nanosec * 1e-9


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
    return quaternion_yaw(q.w, q.x, q.y, q.z)


def _point_sample(stamp: float, point: Any) -> TrajectorySample:
    if not point.transforms:
        raise ValueError('reference point holds no transform')
    position = (point.transforms[0].translation.x, point.transforms[0].translation.y)
    velocity = (point.velocities[0].linear.x, point.velocities[0].linear.y) \
        if len(point.velocities) else (0.0, 0.0)
    acceleration = (point.accelerations[0].linear.x, point.accelerations[0].linear.y) \
        if len(point.accelerations) else (0.0, 0.0)
    return TrajectorySample(stamp + to_seconds(point.time_from_start), position, velocity,
                            acceleration)


def reference_samples(msg: Any) -> List[Tuple[float, TrajectorySample]]:
    """
    Read every point of ``reference`` with the instant it is for.

    Point ``i`` is the reference at ``stamp + time_from_start_i`` (the message's convention:
    ``time_from_start`` is the offset from ``header.stamp``); the points after the first
    preview the next instants.

    :param msg: ``trajectory_msgs/MultiDOFJointTrajectory``
    :returns: [(time [s], sample)] in the message's order; each sample's ``t`` is its time
    :raises ValueError: the message has no point, or a point has no transform
    """
    if not len(msg.points):
        raise ValueError('reference holds no point')
    stamp = to_seconds(msg.header.stamp)
    samples = [_point_sample(stamp, point) for point in msg.points]
    return [(sample.t, sample) for sample in samples]

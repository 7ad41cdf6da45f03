"""The clocks a node hands its ROS-free pieces: rclpy's, read as the core's ``Clock``."""

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from wmr_backstepping.messages.fields import nanoseconds_to_seconds


class SteadyClock:
    """
    rclpy's steady clock read as the core's :class:`~wmr_backstepping.core.clock.Clock`.

    What a node hands the ROS-free pieces that time out or measure a rate on the host's
    clock (the serial link): the node's own clock would follow ``/clock`` under sim time.
    """

    def __init__(self) -> None:
        self.ros_clock = Clock(clock_type=ClockType.STEADY_TIME)

    def now(self) -> float:
        """Return the steady time [s]."""
        return nanoseconds_to_seconds(self.ros_clock.now().nanoseconds)


def node_seconds(node: Node) -> float:
    """
    Return the node clock's time as stamps read it.

    :param node: the node
    :returns: time [s] (sim time under ``use_sim_time``)
    """
    return nanoseconds_to_seconds(node.get_clock().now().nanoseconds)

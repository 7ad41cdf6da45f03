"""
The ``odom -> base_link`` transform on ``/tf``, as diff_drive_controller's ``enable_odom_tf``.

``tf2_msgs`` comes with every ROS install; in a venv of PyPI wheels it is built from its
definition by ``scripts/build_tf2_msgs.sh`` (``make tf2-msgs``). Without it a node still runs
and says once that it broadcasts no transform.
"""

from typing import Optional

from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from wmr_backstepping.messages.conversions import fill_transform

#: What tf2_ros' TransformBroadcaster offers: reliable, volatile, depth 100.
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)


class OdomBroadcaster:
    """
    Publish each odometry's pose as a transform on ``/tf``, when enabled and possible.

    :param node: the node that publishes odometry
    :param enabled: the node's ``enable_odom_tf`` parameter
    :param topic: ``/tf`` (absolute: one tree for every robot, frames prefixed per robot)
    """

    def __init__(self, node: Node, enabled: bool, topic: str = '/tf') -> None:
        self._publisher = None
        self._message: Optional[object] = None
        self._transform = TransformStamped()
        if not enabled:
            return
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            node.get_logger().warning(
                'enable_odom_tf: tf2_msgs is not installed, so no odom transform on /tf '
                '(install ros-jazzy-tf2-msgs, or in a venv run make tf2-msgs)')
            return
        self._message = TFMessage(transforms=[self._transform])
        self._publisher = node.create_publisher(TFMessage, topic, TF_QOS)

    @property
    def active(self) -> bool:
        """Whether transforms are published."""
        return self._publisher is not None

    def send(self, odom: Odometry) -> None:
        """
        Broadcast the transform of an odometry message just published.

        :param odom: the odometry (stamp, frames and pose are taken from it)
        """
        if self._publisher is not None:
            fill_transform(self._transform, odom)
            self._publisher.publish(self._message)

"""The QoS profiles the nodes share: a topic that may cross the robot's link, the supervision's."""

from typing import Any, Dict

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def link_qos(values: Dict[str, Any], topic: str) -> QoSProfile:
    """
    Return the QoS of a topic that may cross the robot's link, from its parameters.

    :param values: the node's parameter values (``<topic>_reliability``, ``<topic>_depth``)
    :param topic: 'odom' or 'cmd_vel'
    :returns: keep-last of that depth, reliable or best-effort, volatile
    """
    reliability = ReliabilityPolicy.RELIABLE if values[topic + '_reliability'] == 'reliable' \
        else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=values[topic + '_depth'],
                      reliability=reliability)


#: ``loop_supervision`` (the bridge's stops and returns, runtime/supervision.py): the last
#: line kept for a PC that comes later, every line delivered.
SUPERVISION_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

"""
The QoS the nodes share: the topics that may cross the robot's link, the supervision's.

The topics that may cross a link between the robot and the PC (``odom``, ``cmd_vel``,
``cmd_vel_applied``) take ROS 2's standard QoS overrides: each endpoint declares the
read-only parameters ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` for
``history``, ``depth`` and ``reliability``, ``<topic>`` fully resolved (``/odom``,
``/robot1/odom``). Their defaults (keep last 10, reliable) suit loopback, a wire and
lock-step; ``config/hardware.yaml`` and ``config/wifi_qos.yaml`` override them for a
link (docs/topics.md, "Two hosts: QoS over a lossy link").
"""

from typing import Any, Callable
import warnings

from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import InvalidQosOverridesError, QoSOverridingOptions
from rclpy.subscription import Subscription

from wmr_backstepping.config.parameters import check_qos_overrides, ConfigError
from wmr_backstepping.nodes.parameters import one_line, own_names

#: Keep-last depth of a link topic unless overridden: room for a burst on a wire.
LINK_DEPTH = 10
#: Deepest history an override may ask for (samples).
MAX_DEPTH = 10000


def _acceptable(qos: QoSProfile) -> SetParametersResult:
    """Refuse overridden link QoS that the two ends could not agree on or keep."""
    if qos.reliability not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        return SetParametersResult(
            successful=False, reason='reliability must be reliable or best_effort (both ends '
            'of a link topic name theirs)')
    if qos.history == HistoryPolicy.KEEP_LAST and not 1 <= qos.depth <= MAX_DEPTH:
        return SetParametersResult(
            successful=False, reason='depth must be 1-{} for keep_last, not {}'.format(
                MAX_DEPTH, qos.depth))
    return SetParametersResult(successful=True)


def _link_profile() -> QoSProfile:
    # A new profile for every endpoint: rclpy writes the overrides into the one it is given.
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LINK_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE)


def _with_overrides(create: Callable[..., Any], topic: str, *args: Any) -> Any:
    try:
        with warnings.catch_warnings():
            # rclpy warns of a zero depth before _acceptable refuses it.
            warnings.simplefilter('ignore', UserWarning)
            return create(*args, _link_profile(), qos_overriding_options=QoSOverridingOptions
                          .with_default_policies(callback=_acceptable))
    except (InvalidQosOverridesError, ParameterException, RuntimeError) as exc:
        # A bad override in a file: one line naming it, as for every other parameter.
        reason = one_line(exc).rsplit('are not valid: ', 1)[-1]
        raise ConfigError('QoS override of {}: {}'.format(topic, reason)) from None


def link_publisher(node: Node, msg_type: Any, topic: str) -> Publisher:
    """
    Create a publisher of a link topic, its QoS open to ``qos_overrides``.

    :param node: the node
    :param msg_type: the message class
    :param topic: the topic name, relative as usual
    :returns: the publisher
    :raises ConfigError: an override is refused (the message names it)
    """
    return _with_overrides(node.create_publisher, topic, msg_type, topic)


def link_subscription(node: Node, msg_type: Any, topic: str,
                      callback: Callable[[Any], None]) -> Subscription:
    """
    Create a subscription of a link topic, its QoS open to ``qos_overrides``.

    :param node: the node
    :param msg_type: the message class
    :param topic: the topic name, relative as usual
    :param callback: called with every message
    :returns: the subscription
    :raises ConfigError: an override is refused (the message names it)
    """
    return _with_overrides(node.create_subscription, topic, msg_type, topic, callback)


def refuse_unknown_qos_overrides(node: Node) -> None:
    """
    Refuse ``qos_overrides.*`` in the node's own section or ``-p`` that it did not declare.

    Called once the node has created its endpoints: an override of a topic it does not
    have (a typo, or ``/odom`` for a node in a namespace) would configure nothing.

    :param node: the node, its endpoints created
    :raises ConfigError: such an override (the message names the node's own)
    """
    declared = ['qos_overrides.' + name
                for name in node.get_parameters_by_prefix('qos_overrides')]
    check_qos_overrides(own_names(node, built_in=True), declared,
                        node.get_fully_qualified_name())


#: ``loop_supervision`` (the bridge's stops and returns, runtime/supervision.py): the last
#: line kept for a PC that comes later, every line delivered.
SUPERVISION_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

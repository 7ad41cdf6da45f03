"""
``excitation``: drive the robot open-loop on ``cmd_vel`` with a persistently exciting signal.

For identification (``identify BAG``): a multisine or PRBS on u_ref and w_ref around an
offset (:mod:`wmr_backstepping.core.excitation`), started by the robot's first ``odom`` so
the recording holds the whole excitation, faded in and out, then ``settle_time`` of zero
commands while the robot comes to rest, after which the node ends its run (exit 0; under
``wmr_launch`` or ``ros2 launch`` that ends the graph and the recorder closes its bag). An
excitation whose peak goes beyond the robot's ``linear.x.max_velocity`` or
``angular.z.max_velocity`` is refused at start-up with one line saying what to lower.

In lock-step (``sim_plant`` owning time) each ``odom`` is answered by the command of its
instant, stamped with it; in real time (``arduino_bridge``) a timer on the node clock sends
the command every ``control_period``. On Ctrl-C the node sends zero before it goes (the
bridge's and the plant's ``cmd_vel_timeout`` stop the robot anyway).
"""

import math
import sys
from typing import Any, Dict, List, Optional

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from wmr_backstepping.config.parameters import build_from
from wmr_backstepping.config.specs import EXCITATION
from wmr_backstepping.core.excitation import check_limits, Excitation, ExcitationConfig
from wmr_backstepping.messages.conversions import fill_twist, fill_twist_stamped, to_seconds
from wmr_backstepping.nodes.clocks import node_seconds
from wmr_backstepping.nodes.parameters import declare_parameters
from wmr_backstepping.nodes.process import run_node
from wmr_backstepping.nodes.qos import link_publisher, link_subscription


def excitation_config(values: Dict[str, Any]) -> ExcitationConfig:
    """
    Build the excitation from the node's parameter values.

    :param values: parameter name -> value (see :data:`~wmr_backstepping.config.specs.EXCITATION`)
    :returns: the excitation's configuration
    """
    return build_from(ExcitationConfig, values)


def check_excitation(values: Dict[str, Any]) -> Optional[str]:
    """
    Check the excitation against the robot's limits.

    :param values: parameter values
    :returns: the reason it is refused, or None
    """
    try:
        check_limits(excitation_config(values), values['linear.x.max_velocity'],
                     values['angular.z.max_velocity'])
    except ValueError as exc:  # named as this node's parameters
        return str(exc).replace('max_linear', 'linear.x.max_velocity').replace(
            'max_angular', 'angular.z.max_velocity')
    return None


class ExcitationNode(Node):
    """The open-loop excitation as a node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('excitation', **kwargs)
        self.params = declare_parameters(self, EXCITATION, check_excitation)
        values = self.params.as_dict()
        self.signal = Excitation(excitation_config(values))
        self.end = values['duration'] + values['settle_time']
        self.lock_step = values['lock_step']
        stamped = values['cmd_vel_stamped']
        # The subscription first: a lock-step plant starts once it sees cmd_vel's publisher.
        link_subscription(self, Odometry, 'odom', self._on_odom)
        self.publisher = link_publisher(self, TwistStamped if stamped else Twist, 'cmd_vel')
        self._message = TwistStamped() if stamped else Twist()
        self._frame = 'base_link'
        self.start: Optional[float] = None  # signal time 0 on the node clock / odom stamps
        self.finished = False
        if not self.lock_step:
            self.create_timer(values['control_period'], self._on_timer)
        peak = self.signal.peak()
        self.get_logger().info(
            '{} excitation for {:g} s around u = {:g} m/s, w = {:g} rad/s (peaks {:.3g} m/s, '
            '{:.3g} rad/s), waiting for odom'.format(
                values['signal'], values['duration'], *values['offset'], *peak))

    def _send(self, stamp: float, command) -> None:
        if isinstance(self._message, TwistStamped):
            fill_twist_stamped(self._message, stamp, self._frame, *command)
        else:
            fill_twist(self._message, *command)
        self.publisher.publish(self._message)

    def _started(self, now: float) -> float:
        """Return the signal time of ``now``, starting the signal on the first call."""
        if self.start is None:
            self.start = now
            self.get_logger().info('odom received: excitation started')
        return now - self.start

    def _excite(self, stamp: float, now: float) -> None:
        """Send the command of signal time ``now``; end the run once it is over."""
        t = self._started(now)
        self._send(stamp, self.signal.command(t))
        if t >= self.end:
            self._finish()

    def _on_odom(self, msg: Odometry) -> None:
        self._frame = msg.child_frame_id or 'base_link'
        if self.finished:
            return
        if self.lock_step:
            stamp = to_seconds(msg.header.stamp)
            self._excite(stamp, stamp)
        elif self.start is None:
            self._started(node_seconds(self))

    def _on_timer(self) -> None:
        if self.start is None or self.finished:
            return  # no robot yet: nothing to excite
        now = node_seconds(self)
        self._excite(now, now)

    def _finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        self.get_logger().info('excitation complete: {:g} s sent, the robot at rest'.format(
            self.end))
        self.context.try_shutdown()

    def destroy_node(self) -> None:
        """Send zero (the robot stops now, not after its command timeout), then destroy."""
        if self.context.ok() and self.start is not None and not self.finished:
            now = node_seconds(self)
            stamp = now if not math.isnan(now) else 0.0
            try:
                self._send(stamp, (0.0, 0.0))
            except Exception:  # the context went away meanwhile: the timeouts stop it
                pass
        super().destroy_node()


#: The node class, for running several nodes in one process.
NODE_CLASS = ExcitationNode


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(ExcitationNode, args, 'excitation', __doc__, EXCITATION))


if __name__ == '__main__':
    main()

"""
A talker or a listener for the two-host tests: ``python net_probe.py talk|listen [options]``.

``talk`` publishes std_msgs/String on ``probe`` at 20 Hz until stopped; ``listen`` exits
0 once it has received ``--count`` messages, 1 when ``--timeout`` passes first, printing
``received N``. Run inside a namespace of :class:`wmr_backstepping.testing.netlab.TwoHosts`.
"""

import argparse
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import String


def main() -> int:
    """Run the probe."""
    parser = argparse.ArgumentParser()
    parser.add_argument('role', choices=('talk', 'listen'))
    parser.add_argument('--count', type=int, default=5)
    parser.add_argument('--timeout', type=float, default=20.0)
    options = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node('probe_' + options.role)
    received = []
    status = 0
    try:
        if options.role == 'talk':
            publisher = node.create_publisher(String, 'probe', 10)
            node.create_timer(0.05, lambda: publisher.publish(String(data='hello')))
            rclpy.spin(node)
        else:
            node.create_subscription(String, 'probe', received.append, 10)
            deadline = time.monotonic() + options.timeout
            while len(received) < options.count and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.1)
            print('received {}'.format(len(received)), flush=True)
            status = 0 if len(received) >= options.count else 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())

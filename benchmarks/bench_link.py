"""
The odom -> cmd_vel loop across two hosts, per QoS choice and link impairment.

``sudo .venv/bin/python benchmarks/bench_link.py [--duration S] [--profiles A,B]``: for each
QoS profile of the topics that cross the link (odom, cmd_vel) and each link (clean, 5 %
loss each way, 20 ms added delay each way), runs config/hardware.yaml's circle split across
the two namespaces of :mod:`wmr_backstepping.testing.netlab` (the bridge and the emulated
Arduino on ``robot``; generator, controllers, recorder on ``pc``) and prints what the bridge
measured: latency from an odometry's publish to the arrival of the cmd_vel of its stamp
(p50, p99, max), the odometry never answered (lost either way, or too late), and the
distance error RMS of the last 15 s from the PC's bag. Results: docs/performance.md.
"""

import argparse
import os
from pathlib import Path
import sys
import tempfile

from wmr_backstepping.testing.netlab import TwoHosts
from wmr_backstepping.tools.split_run import split_run

#: name -> (odom reliability, odom depth, cmd_vel reliability, cmd_vel depth)
PROFILES = {
    'reliable-10': ('reliable', 10, 'reliable', 10),
    'reliable-1': ('reliable', 1, 'reliable', 1),
    'best_effort-1': ('best_effort', 1, 'best_effort', 1),
    'odom_be-cmd_rel': ('best_effort', 1, 'reliable', 1),
}
#: name -> (TwoHosts options, loss each way)
LINKS = {
    'clean': ({}, 0.0),
    'loss 5 %': ({}, 0.05),
    'delay 20 ms': ({'link': 'relay', 'delay': 0.02}, 0.0),
}


def qos_sets(profile) -> tuple:
    """Return the ``--set`` arguments (QoS overrides) of the PC and of the robot for a profile."""
    odom_rel, odom_depth, cmd_rel, cmd_depth = profile

    def end(node: str, topic: str, kind: str, reliability: str, depth: int) -> list:
        name = '{}:qos_overrides./{}.{}.'.format(node, topic, kind)
        return [name + 'reliability:=' + reliability, name + 'depth:={}'.format(depth)]

    pc = end('kinematic_controller', 'odom', 'subscription', odom_rel, odom_depth) + \
        end('dynamic_controller', 'odom', 'subscription', odom_rel, odom_depth) + \
        end('dynamic_controller', 'cmd_vel_applied', 'subscription', cmd_rel, cmd_depth) + \
        end('dynamic_controller', 'cmd_vel', 'publisher', cmd_rel, cmd_depth)
    robot = end('arduino_bridge', 'odom', 'publisher', odom_rel, odom_depth) + \
        end('arduino_bridge', 'cmd_vel_applied', 'publisher', cmd_rel, cmd_depth) + \
        end('arduino_bridge', 'cmd_vel', 'subscription', cmd_rel, cmd_depth)
    return pc, robot


def main() -> int:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='each run [s]')
    parser.add_argument('--profiles', default=','.join(PROFILES))
    parser.add_argument('--links', default=','.join(LINKS))
    options = parser.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + (os.getpid() * 7 + 90) % 100))
    print('{:<16} {:<12} {:>8} {:>8} {:>8} {:>10} {:>10}'.format(
        'QoS', 'link', 'p50 ms', 'p99 ms', 'max ms', 'unanswered', 'RMS mm'))
    for profile_name in options.profiles.split(','):
        pc_sets, robot_sets = qos_sets(PROFILES[profile_name])
        for link_name in options.links.split(','):
            lab_options, loss = LINKS[link_name]
            with TwoHosts(**lab_options) as lab, \
                    tempfile.TemporaryDirectory(prefix='bench_link_') as folder:
                lab.set_loss(loss)
                run = split_run(lab, Path(folder), env, options.duration, pc_sets=pc_sets,
                                robot_sets=robot_sets)
                loop = run.loop()
                unanswered = 1.0 - loop['answered'] / loop['sent']
                print('{:<16} {:<12} {:>8.1f} {:>8.1f} {:>8.1f} {:>9.1f}% {:>10.2f}'.format(
                    profile_name, link_name, loop['p50'], loop['p99'], loop['max'],
                    100.0 * unanswered, 1e3 * run.late_rms()), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

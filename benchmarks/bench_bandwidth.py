"""
What crosses the robot's link each way at 50 Hz, per layout of the PC's nodes.

``sudo .venv/bin/python benchmarks/bench_bandwidth.py [--duration S] [--cases CASE ...]``: runs
config/hardware.yaml's circle split across the two hosts of
:mod:`wmr_backstepping.testing.netlab` (a clean veth link) and prints the link's traffic each
way (the devices' byte counters, IP packets with their headers, from 10 s into the run to
3 s before its end: discovery is over), the bridge's loop latency and the RMS of the last
15 s. The cases, side by side in one run: the PC's nodes each in its own process (one DDS
participant each, as before) or in one (``wmr_launch --host pc``'s default), the bridge's
``/tf`` and ``joint_states`` with every odometry or at hardware.yaml's 10 Hz, and a viewer
(one more process on the PC that subscribes to odom, as RViz would), and the alternative
of a DDS profile on the PC (multicast locators for user data). Results:
docs/performance.md, "The link".
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile

from wmr_backstepping.testing.netlab import PC, TwoHosts
from wmr_backstepping.tools.split_run import split_run

EVERY_ODOMETRY = ['arduino_bridge:odom_tf_rate:=0.0', 'arduino_bridge:joint_states_rate:=0.0']
#: name -> (PC launcher options, robot --set arguments, a viewer on the PC, PC profile)
CASES = {
    'separate, 50 Hz tf': (['--separate-processes'], EVERY_ODOMETRY, False, False),
    'separate, 10 Hz tf': (['--separate-processes'], [], False, False),
    'separate, multicast': (['--separate-processes'], [], False, True),
    'one process, 50 Hz tf': ([], EVERY_ODOMETRY, False, False),
    'one process, 10 Hz tf': ([], [], False, False),
    'one process + viewer': ([], [], True, False),
}
#: The alternative of a DDS profile: every participant of the PC announces a multicast
#: locator for user data, so that a writer may send one datagram to all its PC readers.
MULTICAST_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="pc_multicast_data" is_default_profile="true">
    <rtps>
      <defaultMulticastLocatorList>
        <locator><udpv4><address>239.255.0.7</address><port>7911</port></udpv4></locator>
      </defaultMulticastLocatorList>
    </rtps>
  </participant>
</profiles>
"""
#: A viewer: one more participant on the PC taking every odometry.
VIEWER = """
import rclpy
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node('viewer')
node.create_subscription(Odometry, 'odom', lambda msg: None,
                         QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


def main() -> int:
    """Run the cases and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='each run [s]')
    parser.add_argument('--cases', nargs='+', default=list(CASES), choices=list(CASES),
                        metavar='CASE', help='cases to run (names as in CASES)')
    options = parser.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + (os.getpid() * 7 + 91) % 100))
    print('{:<24} {:>16} {:>16} {:>8} {:>8}'.format(
        'case', 'robot->pc kbit/s', 'pc->robot kbit/s', 'p99 ms', 'RMS mm'))
    for name in options.cases:
        pc_options, robot_sets, viewer, multicast = CASES[name]
        with TwoHosts() as lab, tempfile.TemporaryDirectory(prefix='bench_bw_') as folder:
            pc_env = {}
            if multicast:
                profile = Path(folder) / 'pc_multicast.xml'
                profile.write_text(MULTICAST_PROFILE)
                pc_env = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}
            watcher = lab.popen(PC, [sys.executable, '-c', VIEWER], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) \
                if viewer else None
            try:
                run = split_run(lab, Path(folder), env, options.duration,
                                robot_sets=robot_sets, pc_options=pc_options, pc_env=pc_env)
            finally:
                if watcher is not None:
                    watcher.terminate()
                    watcher.wait(timeout=10.0)
            rates = run.link_rates()
            print('{:<24} {:>16.0f} {:>16.0f} {:>8.1f} {:>8.2f}'.format(
                name, rates['robot_to_pc'], rates['pc_to_robot'], run.loop()['p99'],
                1e3 * run.late_rms()), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())

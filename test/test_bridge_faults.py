"""The arduino_bridge node under faults (issue 12), against the emulated Arduino."""

import os
import subprocess
import sys
import threading
import time

from bounds import within
from geometry_msgs.msg import TwistStamped
from graph_helpers import (
    assert_gone, domain_id, environment, kill_tree, Observer, python_module, refused_start)
from nav_msgs.msg import Odometry
import pytest
from rclpy.qos import QoSProfile

from wmr_backstepping.messages.conversions import twist_stamped
from wmr_backstepping.testing.emulator import EmulatedArduino
from wmr_backstepping.tools.launcher import node_command

DEEP = QoSProfile(depth=10000)
BRIDGE = 'wmr_backstepping.nodes.arduino_bridge'
#: The dynamic controller's input_timeout: odom older than this stops the robot [s].
INPUT_TIMEOUT = 0.1


class OdomStamps:
    """The header stamps of the odom messages the observer receives."""

    def __init__(self, observer: Observer) -> None:
        self.lock = threading.Lock()
        self.stamps = []
        observer.node.create_subscription(Odometry, 'odom', self._on_odom, DEEP)

    def _on_odom(self, msg) -> None:
        with self.lock:
            self.stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    def snapshot(self) -> list:
        """Return the stamps received so far."""
        with self.lock:
            return list(self.stamps)


def _bridge(emulator_url: str, domain: int, *parameters: str) -> subprocess.Popen:
    argv = ['--ros-args', '-p', 'port:=' + emulator_url]
    for parameter in parameters:
        argv += ['-p', parameter]
    return subprocess.Popen(python_module(BRIDGE, *argv), env=environment(domain),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def test_a_huge_cmd_vel_is_refused_and_the_bridge_keeps_driving(tmp_path):
    domain = domain_id(43)
    emulator = EmulatedArduino(link_path=str(tmp_path / 'ttyEMU'), seed=4).start()
    observer = Observer(domain)
    odom = OdomStamps(observer)
    cmd_pub = observer.node.create_publisher(TwistStamped, 'cmd_vel', 10)
    command = {'linear': 1e306, 'angular': 0.0}

    def tick() -> None:
        cmd_pub.publish(twist_stamped(observer.node.get_clock().now().to_msg(), 'base_link',
                                      command['linear'], command['angular']))

    timer = observer.node.create_timer(0.05, tick)
    applied = []  # (linear, angular) of each cmd_vel_applied
    observer.node.create_subscription(
        TwistStamped, 'cmd_vel_applied',
        lambda msg: applied.append((msg.twist.linear.x, msg.twist.angular.z)), DEEP)
    process = _bridge(emulator.url, domain)
    try:
        assert observer.wait_for(lambda: len(odom.snapshot()) > 10, 20.0)
        # Finite commands whose wheel targets overflow, then merely too large ones.
        for linear, angular in ((1e306, 0.0), (0.0, -1e307), (1e300, 1e300), (1e6, 0.0)):
            command.update(linear=linear, angular=angular)
            time.sleep(0.3)
            assert process.poll() is None
        # Only the clamped command went to the wheels, and its echo says what was sent.
        echoes = list(applied)
        assert echoes and all(0.0 < u < 1e6 and w == 0.0 for u, w in echoes), echoes[:5]
        command.update(linear=0.2, angular=0.0)
        assert observer.wait_for(lambda: emulator.pose()[0] > 0.05, 5.0)
        assert process.poll() is None
    finally:
        timer.cancel()
        kill_tree(process)
        observer.close()
        emulator.stop()
    output = process.stdout.read()
    assert 'Traceback' not in output, output
    assert 'wheel targets overflow' in output, output
    assert 'clamped' in output, output
    # Throttled: one warning of each kind in these seconds.
    assert output.count('wheel targets overflow') == 1, output
    assert_gone([process.pid])


def test_a_missing_port_is_explained_and_a_run_that_never_connected_fails(tmp_path):
    missing = str(tmp_path / 'no_such_tty')
    result = subprocess.run(
        python_module(BRIDGE, '--ros-args', '-p', 'port:=' + missing, '-p', 'duration:=2.5'),
        env=environment(domain_id(44)), capture_output=True, text=True, timeout=60)
    output = result.stdout + result.stderr
    assert result.returncode == 1, output
    warnings = [line for line in output.splitlines()
                if '[WARN]' in line and 'could not open port' in line]
    assert warnings and 'No such file or directory' in warnings[0], output
    assert len(warnings) == 1, output  # throttled (5 s), while it retries twice a second
    assert 'scenario complete' not in output, output
    assert 'never connected' in output, output
    assert 'Traceback' not in output, output


def test_short_reply_timeout_leaves_no_odom_gap_above_the_input_timeout(tmp_path):
    domain = domain_id(45)
    emulator = EmulatedArduino(protocol_name='rosarduino', link_path=str(tmp_path / 'ttyEMU'),
                               seed=6, corrupt_rate=0.05).start()
    observer = Observer(domain)
    odom = OdomStamps(observer)
    # A reply takes ~3 ms at 57600 baud: 5 ms is a few of them.
    process = _bridge(emulator.url, domain, 'protocol:=rosarduino', 'reply_timeout:=0.005')
    try:
        assert observer.wait_for(lambda: len(odom.snapshot()) > 10, 20.0)
        start = len(odom.snapshot())
        corrupted = emulator.mcu.corrupted_replies
        time.sleep(4.0)
        stamps = odom.snapshot()[start:]
        corrupted = emulator.mcu.corrupted_replies - corrupted
        assert process.poll() is None
    finally:
        kill_tree(process)
        observer.close()
        emulator.stop()
    output = process.stdout.read()
    assert 'Traceback' not in output, output
    assert corrupted >= 5
    assert len(stamps) > 150
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert within('bridge_faults.rosarduino_odom_gap_s', max(gaps), INPUT_TIMEOUT), \
        sorted(gaps)[-5:]
    assert_gone([process.pid])


@pytest.mark.parametrize('isolated', [True, False])
def test_launched_nodes_ignore_a_wmr_backstepping_folder_in_the_cwd(tmp_path, isolated):
    decoy = tmp_path / 'wmr_backstepping'
    (decoy / 'nodes').mkdir(parents=True)
    (decoy / '__init__.py').write_text("raise SystemExit('DECOY imported')\n")
    (decoy / 'nodes' / '__init__.py').write_text('')
    argv = node_command('arduino_bridge', [])
    if not isolated:
        argv = [arg for arg in argv if arg != '-P']  # python -m: the cwd comes first
    ros_args = argv.index('--ros-args')
    argv = argv[:ros_args] + ['--help'] + argv[ros_args:]
    # The package is found through PYTHONPATH (a source run) or the venv, never the cwd.
    env = environment(domain_id(46))
    env['PYTHONPATH'] = os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))
    result = subprocess.run(argv, env=env, cwd=str(tmp_path), capture_output=True,
                            text=True, timeout=60)
    output = result.stdout + result.stderr
    if isolated:
        assert result.returncode == 0, output
        assert 'DECOY' not in output and 'reply_timeout' in output, output
    else:
        assert 'DECOY imported' in output, output


def test_wheel_pid_parameter_is_sent_and_acknowledged(tmp_path):
    domain = domain_id(47)
    emulator = EmulatedArduino(link_path=str(tmp_path / 'ttyEMU'), seed=8).start()
    process = _bridge(emulator.url, domain, 'wheel_pid:=[0.02, 0.25, 0.0, 0.03]')
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and emulator.gains().kp != pytest.approx(0.02):
            time.sleep(0.05)
        gains = emulator.gains()
        time.sleep(0.3)  # the bridge's watch: 20 Hz
    finally:
        kill_tree(process)
        emulator.stop()
    output = process.stdout.read()
    assert (gains.kp, gains.ki, gains.kd, gains.kf) == pytest.approx((0.02, 0.25, 0.0, 0.03))
    assert 'acknowledged by the MCU' in output, output
    assert_gone([process.pid])


@pytest.mark.parametrize('argument,expected', [
    ('wheel_pid:=[1.0, 2.0]', 'wheel_pid must have 4 elements'),
    ('wheel_pid:=[1.0, 2.0, 3.0, -4.0]', "parameter 'wheel_pid'"),
    ('reply_timeout:=0.0', "parameter 'reply_timeout'"),
])
def test_bad_fault_parameters_give_one_error_line(argument, expected):
    assert expected in refused_start(python_module(BRIDGE, '--ros-args', '-p', argument),
                                     domain_id(48))

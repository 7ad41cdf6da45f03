"""The arduino_bridge node against the emulated Arduino over a pty, on private domains."""

import math
import os
from pathlib import Path
import signal
import subprocess
import threading
import time

from bounds import within
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped
from graph_helpers import (
    assert_gone, domain_id, environment, kill_tree, Observer, python_module, refused_start,
    run_to_end, stamped_lines, started_pids)
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from test_identification_graph import identified_model, launch_excitation
from test_nodes import Recording
from tf2_msgs.msg import TFMessage

from wmr_backstepping.messages.conversions import odometry_state, to_seconds, twist_stamped
from wmr_backstepping.runtime.supervision import OUT_OF_ENVELOPE, stop_intervals
from wmr_backstepping.testing.emulator import EmulatedArduino

DEEP = QoSProfile(depth=10000)
BRIDGE = 'wmr_backstepping.nodes.arduino_bridge'


class BridgeWatch:
    """odom and diagnostics as the observer receives them, with arrival times."""

    def __init__(self, observer: Observer) -> None:
        self.lock = threading.Lock()
        self.odom, self.levels, self.transforms, self.applied = [], [], [], []
        node = observer.node
        node.create_subscription(Odometry, 'odom', self._on_odom, DEEP)
        node.create_subscription(TwistStamped, 'cmd_vel_applied', self._on_applied, DEEP)
        node.create_subscription(TFMessage, '/tf', self._on_tf, DEEP)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DEEP)

    def _on_odom(self, msg) -> None:
        with self.lock:
            self.odom.append((time.monotonic(), odometry_state(msg),
                              to_seconds(msg.header.stamp)))

    def _on_applied(self, msg) -> None:
        with self.lock:
            self.applied.append((to_seconds(msg.header.stamp), msg.twist.linear.x,
                                 msg.twist.angular.z))

    def applied_count(self) -> int:
        """Return the number of cmd_vel_applied messages received."""
        with self.lock:
            return len(self.applied)

    def _on_tf(self, msg) -> None:
        with self.lock:
            self.transforms += list(msg.transforms)

    def _on_diag(self, msg) -> None:
        with self.lock:
            for status in msg.status:
                if status.name.startswith('arduino_bridge'):
                    self.levels.append((time.monotonic(), status.level, status.message))

    def level(self):
        """Return the last diagnostic level received, or None."""
        with self.lock:
            return self.levels[-1][1] if self.levels else None

    def odom_count(self) -> int:
        """Return the number of odom messages received."""
        with self.lock:
            return len(self.odom)


def test_bridge_drives_the_emulator_and_reports_link_loss(tmp_path):
    domain = domain_id(20)
    emulator = EmulatedArduino(link_path=str(tmp_path / 'ttyEMU'), seed=1).start()
    truth = _TruthLog(emulator)
    observer = Observer(domain)
    watch = BridgeWatch(observer)
    # TwistStamped: the bridge's default cmd_vel type, as Jazzy's diff_drive_controller.
    cmd_pub = observer.node.create_publisher(TwistStamped, 'cmd_vel', 10)
    command = {'on': True}
    sent = []  # the stamps of the commands published (appended by the observer's thread)

    def tick() -> None:
        if command['on']:
            stamp = observer.node.get_clock().now().to_msg()
            sent.append(to_seconds(stamp))
            cmd_pub.publish(twist_stamped(stamp, 'base_link', 0.2, 0.5))

    timer = observer.node.create_timer(0.05, tick)
    process = subprocess.Popen(
        python_module(BRIDGE, '--ros-args', '-p', 'port:=' + emulator.url,
                      '-p', 'initial_x:=2.0', '-p', 'initial_y:=3.0',
                      '-p', 'diagnostics_period:=0.2'),
        env=environment(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    try:
        # cmd_vel in -> wheels move -> odom out follows the emulator's true pose.
        assert observer.wait_for(lambda: emulator.pose()[0] > 0.1, 20.0)
        assert observer.wait_for(lambda: watch.level() == DiagnosticStatus.OK, 5.0)
        left, right = emulator.wheel_speeds()
        expected = (0.2 - 0.5 * 0.1) / 0.035, (0.2 + 0.5 * 0.1) / 0.035
        assert left == pytest.approx(expected[0], rel=0.1)
        assert right == pytest.approx(expected[1], rel=0.1)
        # Enough echoes and transforms to judge before the commands stop: how many came by
        # now depends on the load (0.5 s of driving gives ten echoes).
        assert observer.wait_for(lambda: watch.applied_count() > 10, 5.0)
        assert observer.wait_for(lambda: len(watch.transforms) > 10, 5.0)
        command['on'] = False
        stopped_at = time.monotonic()
        with watch.lock:
            _, state, stamp = watch.odom[-1]
        # The truth is sampled every 5 ms: the odometry's stamp can be newer than its last row.
        assert observer.wait_for(lambda: truth.covers(stamp), 1.0)
        x, y, yaw = truth.pose_at(stamp)
        # At the odometry's stamp: one report period (20 ms) of motion plus quantization
        # apart at most.
        assert state.x - 2.0 == pytest.approx(x, abs=0.01)
        assert state.y - 3.0 == pytest.approx(y, abs=0.01)
        assert state.yaw == pytest.approx(math.atan2(math.sin(yaw), math.cos(yaw)), abs=0.03)
        assert state.u == pytest.approx(0.2, abs=0.03)
        assert state.w == pytest.approx(0.5, abs=0.1)
        # enable_odom_tf (default true): each odometry's pose as odom -> base_link on /tf.
        with watch.lock:
            transforms = list(watch.transforms)
        assert len(transforms) > 10
        last = transforms[-1]
        assert (last.header.frame_id, last.child_frame_id) == ('odom', 'base_link')
        assert 2.0 < last.transform.translation.x < 2.0 + emulator.pose()[0] + 0.05
        # Each command sent to the wheels is echoed with its stamp on cmd_vel_applied.
        with watch.lock:
            applied = list(watch.applied)
        assert len(applied) > 10
        stamps = np.array(sent[:])  # a list's copy is atomic
        for stamp, _, _ in applied:  # through float seconds and back: within a microsecond
            assert np.abs(stamps - stamp).min() < 1e-6, stamp
        assert applied[-1][1:] == pytest.approx((0.2, 0.5), abs=1e-6)

        # cmd_vel stops -> wheel targets zero within cmd_vel_timeout (plus one resend).
        assert observer.wait_for(lambda: emulator.targets() == (0, 0), 2.0)
        assert within('bridge.targets_zero_after_cmd_vel_timeout_s',
                      time.monotonic() - stopped_at - 0.5, 0.2)
        assert not emulator.watchdog_tripped()  # the bridge stopped it, not the firmware

        # Link loss: ERROR, no odom; the link comes back by itself: OK, odom again.
        emulator.disconnect(downtime=2.0)
        assert observer.wait_for(lambda: watch.level() == DiagnosticStatus.ERROR, 1.5)
        command['on'] = True  # commands that cannot reach the wheels: no echo
        time.sleep(0.2)  # messages already in flight
        count, echoes = watch.odom_count(), watch.applied_count()
        time.sleep(1.0)
        assert watch.odom_count() == count
        assert watch.applied_count() == echoes
        assert observer.wait_for(lambda: watch.level() == DiagnosticStatus.OK, 10.0)
        assert observer.wait_for(lambda: watch.odom_count() > count + 20, 5.0)
        assert observer.wait_for(lambda: watch.applied_count() > echoes + 10, 5.0)
    finally:
        timer.cancel()
        kill_tree(process)
        observer.close()
        truth.close()
        emulator.stop()
    output = process.stdout.read()
    assert 'Traceback' not in output, output
    assert 'link DISCONNECTED' in output and 'link OK' in output
    with watch.lock:
        messages = [message for _, level, message in watch.levels
                    if level == DiagnosticStatus.ERROR]
    assert messages and all('DISCONNECTED' in message for message in messages)
    assert_gone([process.pid])


@pytest.mark.parametrize('argument,expected', [
    ('wheel_radius:=0.0', "parameter 'wheel_radius'"),
    ('track:=-0.2', "parameter 'track'"),
    ('ticks_per_turn:=0', "parameter 'ticks_per_turn'"),
    ('quadrature_factor:=3', 'quadrature_factor must be one of'),
    ('protocol:=modbus', "'protocol' must be one of"),
    ('supervise_loop:=true cmd_vel_stamped:=false', 'supervise_loop needs cmd_vel_stamped'),
])
def test_bad_parameters_give_one_error_line(argument, expected):
    settings = [word for value in argument.split() for word in ('-p', value)]
    assert expected in refused_start(python_module(BRIDGE, '--ros-args', *settings),
                                     domain_id(21))


#: After a supervision stop ends, the robot is back on its path within this long [s]: the
#: 0.14 m a stop of the PC's nodes for 0.6 s costs on the circle (the reference runs on
#: until the trajectory generator hears of the stop) decay below 2 mm in 5 s.
SETTLE = 5.0
#: The PC's nodes, frozen in the swap run as a starved machine freezes them.
PC_NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller')


class _Freeze:
    """
    Stop a run's processes (SIGSTOP) for a while, as a CPU starved of them does, by a thread.

    :param domain: the run's ROS_DOMAIN_ID (only its processes are touched)
    :param names: what their command lines contain
    :param after: how long after they have all started [s]
    :param length: how long they stand frozen [s]
    """

    def __init__(self, domain: int, names, after: float, length: float) -> None:
        self.domain, self.names, self.after, self.length = str(domain), names, after, length
        #: Wall-clock times of the freeze and the thaw [s] (None until done).
        self.frozen = self.thawed = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _pids(self) -> list:
        pids = []
        for entry in Path('/proc').iterdir():
            try:
                command = (entry / 'cmdline').read_bytes()
                environ = (entry / 'environ').read_bytes().split(b'\0')
            except (OSError, ValueError):
                continue
            if b'ROS_DOMAIN_ID=' + self.domain.encode() in environ and any(
                    name.encode() in command for name in self.names):
                pids.append(int(entry.name))
        return pids

    def _run(self) -> None:
        pids = []
        while len(pids) < len(self.names):
            if self._stop.wait(0.1):
                return
            pids = self._pids()
        if self._stop.wait(self.after):
            return
        self.frozen = time.time()
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(self.length)
        finally:
            for pid in pids:
                os.kill(pid, signal.SIGCONT)
            self.thawed = time.time()

    def close(self) -> None:
        """Wait for the thread (thawing whatever it froze)."""
        self._stop.set()
        self._thread.join()


def run_hardware_graph(port: str, domain: int, folder, timeout: float = 120.0):
    """
    Run ``wmr_launch hardware`` (config/hardware.yaml, 40 s) on ``port``, recording it.

    :param port: the bridge's port (an emulated or a simulated Arduino)
    :param domain: ROS_DOMAIN_ID of the run
    :param folder: the launcher's working folder
    :param timeout: wall-time limit [s]
    :returns: (the process, its output, the observer's Recording)
    """
    observer = Observer(domain)
    # Best effort, as hardware.yaml offers odom (a reliable reader would match nothing);
    # real time: the received reference.
    recording = Recording(observer, QoSProfile(depth=10000,
                                               reliability=ReliabilityPolicy.BEST_EFFORT),
                          scenario=None)
    argv = python_module('wmr_backstepping.tools.launcher', 'hardware', '--duration', '40',
                         '--set', 'arduino_bridge:port:=' + port)
    try:
        process, output = run_to_end(argv, domain, folder, timeout)
    finally:
        observer.close()
    return process, output, recording


class _TruthLog:
    """The emulated robot's true position against the wall clock, sampled by a thread."""

    def __init__(self, emulator: EmulatedArduino, period: float = 0.005) -> None:
        self.rows = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(emulator, period), daemon=True)
        self._thread.start()

    def _run(self, emulator: EmulatedArduino, period: float) -> None:
        while not self._stop.wait(period):
            x, y, yaw = emulator.pose()
            self.rows.append((time.time(), x, y, yaw))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()

    def covers(self, stamp: float) -> bool:
        """Return whether a row at or after the wall-clock ``stamp`` [s] has been taken."""
        return bool(self.rows) and self.rows[-1][0] >= stamp

    def at(self, stamp: float):
        """Return the true (x, y) [m] at a wall-clock ``stamp`` [s] (interpolated)."""
        return self.pose_at(stamp)[:2]

    def pose_at(self, stamp: float):
        """Return the true (x [m], y [m], yaw [rad]) at a wall-clock ``stamp`` [s]."""
        times, xs, ys, yaws = np.array(list(self.rows)).T
        assert times[0] <= stamp <= times[-1], (stamp, times[0], times[-1])
        return tuple(float(np.interp(stamp, times, values)) for values in (xs, ys, yaws))


def test_the_swap_tracks_the_paper_circle_in_real_time(tmp_path):
    # The closed loop with sim_plant replaced by the bridge and the emulated Arduino; 25 s
    # into it the PC's nodes stand frozen for 0.6 s.
    emulator = EmulatedArduino(link_path=str(tmp_path / 'ttyEMU'), seed=2).start()
    truth = _TruthLog(emulator)
    freeze = _Freeze(domain_id(22), PC_NODES, 25.0, 0.6)
    try:
        process, output, recording = run_hardware_graph(emulator.url, domain_id(22), tmp_path)
    finally:
        freeze.close()
        truth.close()
        emulator.stop()
    assert process.returncode == 0, output[-3000:]
    assert 'scenario complete' in output, output[-3000:]
    pids = started_pids(output)
    assert len(pids) == 4
    assert_gone(pids)
    times, errors = recording.distance_error()
    assert times.max() - times.min() >= 35.0, output[-3000:]
    # The loop is held to its envelope (hardware.yaml's supervise_loop): a CPU starved long
    # enough for the acting command to age past it stops the robot, rightly, and the
    # tracking is judged where the loop was within, from SETTLE after each stop's end.
    bridge_lines = stamped_lines(output, 'arduino_bridge')
    stops = stop_intervals(bridge_lines, times.max())
    late = times >= times.max() - 15.0
    for since, to in stops:
        late &= (times < since) | (times > to + SETTLE)
    kept = times[late]
    assert kept.size and kept.max() - kept.min() >= 5.0, (stops, output[-3000:])
    # The freeze: the robot stopped while it lasted, said so, and drove again after it. A
    # stop comes once the command acting ages past L + T; where none was acting (the last
    # one applied was a zero, which leaves nothing to age), the first late command after
    # the thaw makes it, from rest.
    assert freeze.frozen is not None, output[-3000:]
    said = {at: line for at, line in bridge_lines if OUT_OF_ENVELOPE in line}
    assert any(freeze.frozen < since < freeze.thawed and to > freeze.thawed
               or freeze.thawed <= since < freeze.thawed + 0.2 and to > since
               and 'the command acting answers' not in said[since]
               for since, to in stops), (freeze.frozen, freeze.thawed, stops, said)
    rms = float(np.sqrt(np.mean(errors[late] ** 2)))
    assert within('bridge.swap_late_rms_m', rms, 0.02), (rms, stops, output[-3000:])
    x, y, _ = emulator.pose()
    with recording.lock:
        stamp, last = sorted(recording.odom, key=lambda item: item[0])[-1]
    # Odometry = ground truth, compared at the last odom's stamp because the robot decelerates
    # after it; 2 cm is 60 ms of stamp error at the circle's speed (docs/performance.md).
    true_x, true_y = truth.at(stamp)
    assert within('bridge.swap_odometry_vs_truth_m',
                  math.hypot(last.x - 2.0 - true_x, last.y - 3.0 - true_y), 0.02), (stamp, last)
    # It started at (2, 3), 3 m from the circle's start (2, 0): whatever the observer saw
    # of a real-time start (its discovery takes seconds), the robot came a long way.
    assert math.hypot(x, y) > 1.0  # any point of the circle is >= 1.6 m from (2, 3)


def test_the_robot_is_identified_through_the_bridge_in_real_time(tmp_path):
    bag = tmp_path / 'excite' / 'bag'  # --record makes the folders the bag goes in
    emulator = EmulatedArduino(link_path=str(tmp_path / 'ttyEMU'), seed=4).start()
    try:
        launch_excitation(
            python_module('wmr_backstepping.tools.launcher', 'excite-hardware', '--record',
                          str(bag), '--duration', '25',
                          '--set', 'arduino_bridge:port:=' + emulator.url),
            domain_id(75), tmp_path, 180.0)
    finally:
        emulator.stop()
    result = identified_model(bag)
    assert within('bridge.identified_fit_shortfall_percent', 100.0 - min(result.fit), 40.0), \
        result
    # Wheel speed loops under a unicycle: both channels of about unit gain (th4, th6 ~ 1),
    # and a delay from cmd_vel to odom (serial, the PID, the 50 Hz encoder mean) of
    # 30-120 ms: the lag and the dead time together (the wheel loops are faster than the
    # reports resolve, so the lags sit at their floor of half a period and the dead time
    # carries the rest).
    theta = result.theta
    assert 0.8 < theta[3] < 1.25 and 0.8 < theta[5] < 1.25, theta
    for inertia, damping in ((theta[0], theta[3]), (theta[1], theta[5])):
        delay = result.dead_time + inertia / damping
        assert delay > 0.03, (result.dead_time, theta)
        assert within('bridge.identified_delay_s', delay, 0.2), (result.dead_time, theta)

"""
The lock-step graph is the pure simulator, bit for bit, under any CPU load.

The four nodes of sensors_circle.yaml (encoder quantization, velocity noise, a command
latency: every source of a difference a schedule could cause) run in separate processes
over DDS while two busy processes keep both cores loaded; an observer in this process
records every ``odom``. The plant starts once the observer subscribes (``wait_for_nodes``),
so the recording starts at t = 0, and the recorded odometry must equal ``simulate``'s
measured odometry of the same scenario file to 1e-9 m at every instant of the whole run.
The robot in the physics engine (mujoco_circle.yaml) runs twice, quiet and beside the busy
processes, and both runs are that simulator's too. (The paper circle's graph against the
simulator: test_nodes.)
"""

from contextlib import contextmanager
import os
from pathlib import Path
import subprocess
import sys
import threading

from geometry_msgs.msg import TwistStamped
from graph_helpers import (
    assert_gone, domain_id, environment, kill_tree, Observer, once_per_stamp, started_pids)
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message

from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.messages.conversions import odometry_state, to_seconds, twist_stamped
from wmr_backstepping.runtime.simulator import simulate
import yaml

SCENARIOS = Path(__file__).parent / 'data' / 'scenarios'
OBSERVER = 'lock_step_observer'


#: The busy processes' nice value: the lowest priority, so that they take the cores
#: whenever the graph (nice 5 under the suite) leaves them, and preempt it at every tick,
#: without taking the other tests' time.
HOG_NICE = 19


@contextmanager
def cpu_hog(count: int = 2):
    """Keep ``count`` processes spinning on the CPU (both cores of this machine)."""
    hogs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                             preexec_fn=lambda: os.setpriority(os.PRIO_PROCESS, 0, HOG_NICE))
            for _ in range(count)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def run_graph(params_file: str, duration: float, offset: int, period: float = 0.005):
    """Run the graph with an observer of odom; return the (t, x, y, yaw, u) and its log."""
    domain = domain_id(offset)
    observer = Observer(domain, OBSERVER, events=True)
    received = []
    # Raw bytes, decoded after the run: under the CPU hog this process must keep up with
    # the graph, or the plant's keep-last writer history overtakes its reader.
    # Transient local, as the recorder asks: odom from t = 0 even if this reader matches
    # the plant's writer after the run started.
    observer.node.create_subscription(
        Odometry, 'odom', received.append,
        QoSProfile(depth=100000, durability=DurabilityPolicy.TRANSIENT_LOCAL), raw=True)

    def decoded():
        rows = []
        for data in list(received):
            msg = deserialize_message(data, Odometry)
            state = odometry_state(msg)
            rows.append((to_seconds(msg.header.stamp), state.x, state.y, state.yaw, state.u))
        return rows
    argv = [sys.executable, '-m', 'wmr_backstepping.tools.launcher', 'sim', '--params',
            params_file, '--duration', str(duration),
            '--set', 'sim_plant:wait_for_nodes:=[{}]'.format(OBSERVER)]
    process = subprocess.Popen(argv, env=environment(domain), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)
    steps = int(round(duration / period))
    try:
        output, _ = process.communicate(timeout=duration * 10 + 120)
        # Under load this process takes what the middleware queued after the graph ended.
        observer.wait_for(lambda: len(received) >= steps, 20.0)
    finally:
        kill_tree(process)
        observer.close()
    assert process.returncode == 0, output[-3000:]
    assert 'scenario complete' in output, output[-3000:]
    assert_gone(started_pids(output))
    rows = once_per_stamp((row[0], row[1:]) for row in decoded())
    return np.array([(stamp, *values) for stamp, values in rows]), output


def assert_equal_to_the_simulator(rows: np.ndarray, expected, steps: int) -> None:
    """Check that the observed odometry is the simulator's at every instant, to 1e-9."""
    missing = sorted(set(np.round(expected['t'][:steps], 3)) - set(np.round(rows[:, 0], 3)))
    assert len(rows) == steps, 'odom messages received: {} of {}, missing t = {}'.format(
        len(rows), steps, missing[:10])
    assert rows[0, 0] == 0.0  # from t = 0
    np.testing.assert_allclose(rows[:, 0], expected['t'][:steps], rtol=0, atol=1e-9)
    distance = np.hypot(rows[:, 1] - expected['odom_x'][:steps],
                        rows[:, 2] - expected['odom_y'][:steps])
    assert distance.max() < 1e-9, 'largest difference {:.3g} m at t = {:.3f} s'.format(
        distance.max(), rows[np.argmax(distance), 0])
    heading = rows[:, 3] - expected['odom_yaw'][:steps]  # odom's quaternion wraps the yaw
    assert np.abs(np.arctan2(np.sin(heading), np.cos(heading))).max() < 1e-9
    assert np.abs(rows[:, 4] - expected['odom_u'][:steps]).max() < 1e-9


def test_lock_step_graph_equals_the_pure_simulator_under_a_cpu_hog():
    name = 'sensors_circle.yaml'
    params = SCENARIOS / name if (SCENARIOS / name).exists() else find_config(name)
    scenario = load_scenario(params)
    duration = scenario.duration
    expected = simulate(scenario)
    with cpu_hog():
        rows, output = run_graph(str(params), duration, offset=20 + len(name))
    assert_equal_to_the_simulator(rows, expected,
                                  int(round(duration / scenario.control_period)))


def test_the_engine_graph_is_deterministic_quiet_and_beside_a_cpu_hog(tmp_path):
    # The robot in the physics engine (mujoco_circle.yaml, 50 Hz) through the push (at
    # 20 s of 25 here): its encoders' quantization turns a difference in the last bit into
    # a count, so two runs agree only if every instant is answered by the same command
    # from the same inputs.
    document = read_parameter_file('mujoco_circle.yaml')
    plant = document['/**/sim_plant']['ros__parameters']
    plant.update(duration=25.0, disturbance_start=20.0)
    params = tmp_path / 'engine_circle.yaml'
    params.write_text(yaml.safe_dump(document))
    scenario = load_scenario(params)
    duration = scenario.duration
    expected = simulate(scenario)
    steps = int(round(duration / scenario.control_period))
    quiet, _ = run_graph(str(params), duration, offset=52, period=scenario.control_period)
    with cpu_hog():
        busy, _ = run_graph(str(params), duration, offset=53, period=scenario.control_period)
    assert quiet.shape == busy.shape
    assert np.abs(quiet - busy).max() <= 1e-9
    for rows in (quiet, busy):
        assert_equal_to_the_simulator(rows, expected, steps)
    assert np.ptp(expected['force'][:steps]) == 0.5  # the push acted within the runs


def test_a_lost_answer_makes_the_plant_send_the_same_odom_again(tmp_path):
    # The observer plays both controllers and ignores the first odom, as a message lost
    # while the graph connects, and later the first copy of odom 0.01: the plant reports
    # each expiry, sends the very same odom again (soon at start-up, after
    # lock_step_timeout later on), and advances only on the cmd_vel stamped with it.
    domain = domain_id(30)
    observer = Observer(domain, OBSERVER)
    node = observer.node
    odoms, lock = [], threading.Lock()
    cmd_pub = node.create_publisher(TwistStamped, 'cmd_vel', 10)

    def on_odom(msg) -> None:
        with lock:
            odoms.append(msg)
            if len(odoms) not in (1, 4):  # lose the answers to the 1st and 4th messages
                cmd_pub.publish(twist_stamped(msg.header.stamp, 'base_link', 0.1, 0.0))

    node.create_subscription(Odometry, 'odom', on_odom, QoSProfile(depth=1000))
    params = tmp_path / 'plant.yaml'
    params.write_text('sim_plant:\n  ros__parameters:\n    lock_step: true\n'
                      '    lock_step_timeout: 0.5\n    duration: 0.05\n'
                      '    wait_for_nodes: [{}]\n'.format(OBSERVER))
    process = subprocess.Popen(
        [sys.executable, '-m', 'wmr_backstepping.nodes.sim_plant', '--ros-args',
         '--params-file', str(params)], env=environment(domain), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        output, _ = process.communicate(timeout=60)
    finally:
        kill_tree(process)
        observer.close()
    assert process.returncode == 0, output
    assert 'no cmd_vel stamped 0.000 s within 0.1 s (graph still connecting): sending that ' \
        'odom again' in output
    assert 'no cmd_vel stamped 0.010 s within 0.5 s: sending that odom again' in output
    assert 'scenario complete' in output and '2 lock-step timeouts' in output
    stamps = [to_seconds(msg.header.stamp) for msg in odoms]
    assert stamps == pytest.approx([0.0, 0.0, 0.005, 0.01, 0.01] +
                                   [0.005 * k for k in range(3, 10)], abs=1e-9)
    # The very same measurements, not new ones.
    assert odoms[0] == odoms[1] and odoms[3] == odoms[4]

"""Several robots in one domain: one plant, one /clock, lock-step across all of them."""

import subprocess
import threading
import time

from geometry_msgs.msg import TwistStamped, WrenchStamped
from graph_helpers import (
    assert_gone, domain_id, environment, kill_tree, Observer, once_per_stamp, python_module,
    started_pids)
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from short_paper import PUSH_AT, PUSH_SETTING, short_paper_simulation, SHORT_RUN

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.scenario import read_parameter_file
from wmr_backstepping.messages.conversions import odometry_state, to_seconds
from wmr_backstepping.tools.launcher import robot_sections, ROBOT_SPACING, write_robot_files

A = 0.2  # the kinematic controller's offset in paper_circle.yaml
PERIOD = 0.005
DURATION = SHORT_RUN
#: rmw's name of an endpoint whose node it does not know yet.
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
#: Robots of the shared run: several namespaces, frames and lock-step partners of one plant.
ROBOTS = 3
OBSERVER = 'test_observer'
#: odom from t = 0 even when this reader matches the plant's writer late (ODOM_QOS).
LATCHED = QoSProfile(depth=100000, durability=DurabilityPolicy.TRANSIENT_LOCAL)
DEEP = QoSProfile(depth=100000)


class MultiRecording:
    """
    What an observer received from every robot during a run, decoded after it.

    Raw messages: the test process must keep up with N robots at 200 Hz, or the plant's
    keep-last writer history overtakes its reader.
    """

    def __init__(self, observer: Observer, robots: int) -> None:
        self.lock = threading.Lock()
        self.odom = {k: [] for k in range(1, robots + 1)}
        self.force = {k: [] for k in range(1, robots + 1)}
        self.clock = []
        self._decoded = {}
        node = observer.node
        # /clock first: the plant starts once it sees this node's odom subscriptions, and
        # the endpoints are announced in order, so /clock's is known by then (created last,
        # it once missed the first 0.26 s of a CI run's clock).
        node.create_subscription(ClockMsg, '/clock', self.clock.append, DEEP, raw=True)
        for k in range(1, robots + 1):
            node.create_subscription(Odometry, '/robot{}/odom'.format(k),
                                     self.odom[k].append, LATCHED, raw=True)
            node.create_subscription(WrenchStamped, '/robot{}/force_estimate'.format(k),
                                     self.force[k].append, DEEP, raw=True)

    def odometry(self, k: int) -> list:
        """Return robot k's (stamp, message) pairs (decoded once, after the run)."""
        if k not in self._decoded:
            self._decoded[k] = [(to_seconds(msg.header.stamp), msg) for msg in (
                deserialize_message(data, Odometry) for data in list(self.odom[k]))]
        return self._decoded[k]

    def forces(self, k: int) -> np.ndarray:
        """Return robot k's force estimates as rows (t, force, torque)."""
        rows = []
        for data in list(self.force[k]):
            msg = deserialize_message(data, WrenchStamped)
            rows.append((to_seconds(msg.header.stamp), msg.wrench.force.x,
                         msg.wrench.torque.z))
        return np.array(sorted(rows))

    def last_clock(self) -> float:
        """Return the latest /clock instant received [s]."""
        return to_seconds(deserialize_message(self.clock[-1], ClockMsg).clock)

    def clock_stamps(self) -> list:
        """Return the /clock instants in arrival order [s]."""
        return [to_seconds(deserialize_message(data, ClockMsg).clock)
                for data in list(self.clock)]


def shifted_simulation(k: int, duration: float):
    """Return the pure simulator's run of the graph's scenario placed as robot k."""
    return short_paper_simulation(duration, (k - 1) * ROBOT_SPACING[0],
                                  (k - 1) * ROBOT_SPACING[1])


def run_robots(tmp_path, robots: int, duration: float, offset: int):
    """Run the launcher with ``robots`` robots; return the recording, output and graph."""
    domain = domain_id(offset)
    observer = Observer(domain, OBSERVER, events=True)
    recording = MultiRecording(observer, robots)
    argv = python_module('wmr_backstepping.tools.launcher', 'sim', '--robots', str(robots),
                         '--duration', str(duration),
                         '--set', 'sim_plant:wait_for_nodes:=[{}]'.format(OBSERVER),
                         '--set', PUSH_SETTING)
    clock_publishers = set()
    clock_counts = set()
    graph = []  # the graph's nodes whenever /clock had other than one publisher
    start = time.monotonic()
    process = subprocess.Popen(argv, env=environment(domain), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True,
                               cwd=str(tmp_path))
    output = []
    reader = threading.Thread(target=lambda: output.append(process.stdout.read()), daemon=True)
    reader.start()
    try:
        deadline = start + duration * 10 + 120
        while process.poll() is None and time.monotonic() < deadline:
            # While the run goes on (the plant has published time, not yet its last
            # instant): who publishes /clock.
            if recording.clock and recording.last_clock() < duration - 1.0:
                infos = observer.node.get_publishers_info_by_topic('/clock')
                clock_counts.add(len(infos))
                # An endpoint may be seen before its participant's node list: rmw then
                # names it _NODE_NAME_UNKNOWN_ (counted above, named once known).
                clock_publishers |= {info.node_namespace.rstrip('/') + '/' + info.node_name
                                     for info in infos if info.node_name != UNKNOWN_NODE}
                if len(infos) != 1:  # say who is in the graph then
                    graph.append(sorted(observer.node.get_node_names_and_namespaces()))
            time.sleep(0.5)
        process.wait(timeout=max(1.0, deadline - time.monotonic()))
        reader.join(timeout=10.0)
        steps = int(round(duration / PERIOD))
        observer.wait_for(lambda: all(len(rows) >= steps for rows in recording.odom.values()),
                          20.0)
    finally:
        kill_tree(process)
        observer.close()
    text = ''.join(output)
    assert process.returncode == 0, text[-3000:]
    assert 'scenario complete' in text, text[-3000:]
    pids = started_pids(text)
    assert len(pids) == 3 * robots + 1  # one plant, three controllers per robot
    assert_gone(pids)
    return {'recording': recording, 'output': text, 'robots': robots,
            'clock_publishers': clock_publishers, 'clock_counts': clock_counts,
            'graph': graph}


@pytest.fixture(scope='module')
def robots_run(tmp_path_factory):
    robots = ROBOTS
    return run_robots(tmp_path_factory.mktemp('robots{}'.format(robots)), robots, DURATION,
                      50 + robots)


def test_one_time_authority_whose_clock_never_goes_back(robots_run):
    assert robots_run['clock_counts'] == {1}, robots_run['graph'][:1]
    assert robots_run['clock_publishers'] == {'/sim_plant'}
    stamps = robots_run['recording'].clock_stamps()
    assert stamps and stamps[0] == 0.0
    # Non-decreasing: an expiry sends the same instant again, never an earlier one.
    assert all(later >= earlier for earlier, later in zip(stamps, stamps[1:]))
    assert stamps[-1] == pytest.approx(DURATION, abs=1e-9)
    assert 'for {} robots'.format(robots_run['robots']) in robots_run['output']


def test_every_robot_gets_every_instant_from_t0_in_its_own_frames(robots_run):
    recording = robots_run['recording']
    steps = int(round(DURATION / PERIOD))
    for k in range(1, robots_run['robots'] + 1):
        rows = once_per_stamp(recording.odometry(k))  # a resend is the very same message
        stamps = np.array([stamp for stamp, _ in rows])
        assert len(rows) == steps, 'robot{}: {} odom'.format(k, len(rows))
        np.testing.assert_allclose(stamps, PERIOD * np.arange(steps), rtol=0, atol=1e-9)
        assert rows[0][1].header.frame_id == 'robot{}/odom'.format(k)
        assert rows[0][1].child_frame_id == 'robot{}/base_link'.format(k)


def test_every_robot_tracks_its_own_trajectory_as_the_pure_simulator(robots_run):
    recording = robots_run['recording']
    steps = int(round(DURATION / PERIOD))
    for k in range(1, robots_run['robots'] + 1):
        expected = shifted_simulation(k, DURATION)
        states = [odometry_state(msg) for _, msg in once_per_stamp(recording.odometry(k))]
        x = np.array([state.x for state in states])
        y = np.array([state.y for state in states])
        yaw = np.array([state.yaw for state in states])
        assert len(x) == steps
        distance = np.hypot(x - expected['odom_x'][:steps], y - expected['odom_y'][:steps])
        assert distance.max() < 1e-9, 'robot{}: {:.3g} m off the simulator'.format(
            k, distance.max())
        # The tracking error of the point h, from the topics' odom to the robot's own
        # (shifted) reference.
        t = PERIOD * np.arange(steps)
        errors = np.hypot(expected['hdx'][:steps] - (x + A * np.cos(yaw)),
                          expected['hdy'][:steps] - (y + A * np.sin(yaw)))
        assert errors[0] > 0.1  # converging from its start, (2, 3) shifted
        assert errors[t >= PUSH_AT + 5.0].max() < 0.005, 'robot{}'.format(k)
        window = (t >= 15.0) & (t < PUSH_AT)
        assert np.sqrt(np.mean(errors[window] ** 2)) < 0.005, 'robot{}'.format(k)
        converged = t >= 15.0  # from the circle to the end, the push included
        assert np.sqrt(np.mean(errors[converged] ** 2)) < 0.005, 'robot{}'.format(k)
        # Every estimate received is the pure simulator's of its instant.
        force = recording.forces(k)
        index = np.round(force[:, 0] / PERIOD).astype(int)
        assert np.abs(force[:, 1] - expected['force_hat'][index]).max() < 1e-9, \
            'robot{}'.format(k)
        late = force[:, 0] >= PUSH_AT + 5.0
        # The plant waits for this observer to take its last instants, the controllers do
        # not: stopped at the plant's end, a dynamic controller can go before a starved
        # observer is repaired of its last estimates (docs/topics.md, section 3). Half of
        # the last 3 s is evidence enough; what arrived is checked stamp by stamp above.
        assert late.sum() >= 0.5 * (DURATION - PUSH_AT - 5.0) / PERIOD, \
            'robot{}: {} estimates'.format(k, late.sum())
        assert np.all(np.abs(force[late, 1] + 0.5) <= 0.05 * 0.5), 'robot{}'.format(k)


# -- the plant in-process: channels, refused configurations, the lock-step rule -----------

#: The private ROS domain of this module's in-process plants (conftest's make_plant).
PLANT_DOMAIN_OFFSET = 59


def _answer(stamp) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = stamp
    msg.twist.linear.x = 0.1
    return msg


def test_each_robot_has_its_topics_frames_and_pose(make_plant):
    plant = make_plant(robots=['robot1', 'robot2'], lock_step=False,
                       initial_poses=[1.0, 2.0, 0.5, -1.0, -2.0, 0.0])
    names = dict(plant.get_publisher_names_and_types_by_node('sim_plant', '/'))
    for robot in ('robot1', 'robot2'):
        for topic in ('odom', 'joint_states', 'disturbance'):
            assert '/{}/{}'.format(robot, topic) in names
    assert '/odom' not in names and list(names).count('/clock') == 1
    subscribed = dict(plant.get_subscriber_names_and_types_by_node('sim_plant', '/'))
    assert {'/robot1/cmd_vel', '/robot2/cmd_vel'} <= set(subscribed)
    first, second = plant.channels
    assert (first.plant.state.x, first.plant.state.y, first.plant.state.yaw) == (1.0, 2.0, 0.5)
    assert (second.plant.state.x, second.plant.state.y) == (-1.0, -2.0)
    assert second.odom.header.frame_id == 'robot2/odom'
    assert second.odom.child_frame_id == 'robot2/base_link'
    same = make_plant(robots=['a', 'b'], initial_x=3.0)
    assert [channel.plant.state.x for channel in same.channels] == [3.0, 3.0]


def test_one_tf_tree_with_each_robots_odometry_in_its_own_frames(make_plant):
    # enable_odom_tf (default true): odom -> base_link of every robot on the one /tf.
    plant = make_plant(robots=['robot1', 'robot2'], lock_step=False,
                       initial_poses=[1.0, 2.0, 0.5, -1.0, -2.0, 0.0])
    names = dict(plant.get_publisher_names_and_types_by_node('sim_plant', '/'))
    assert names['/tf'] == ['tf2_msgs/msg/TFMessage']
    sent = []
    broadcaster = plant.channels[0].odom_tf
    broadcaster._publisher.publish = lambda msg: sent.extend(
        (t.header.frame_id, t.child_frame_id, t.transform.translation.x,
         t.transform.translation.y, t.header.stamp.nanosec) for t in msg.transforms)
    plant.publish_measurement()
    assert [row[:4] for row in sent] == [('robot1/odom', 'robot1/base_link', 1.0, 2.0),
                                         ('robot2/odom', 'robot2/base_link', -1.0, -2.0)]
    quiet = make_plant(enable_odom_tf=False)
    assert not quiet.channels[0].odom_tf.active


@pytest.mark.parametrize('parameters,expected', [
    ({'robots': ['r1', 'r2'], 'initial_poses': [0.0, 0.0, 0.0]},
     'one [x, y, yaw] per robot'),
    ({'robots': ['r1', 'r1']}, 'must not name a robot twice'),
    ({'robots': ['1robot']}, 'is not a relative ROS name'),
])
def test_bad_robots_are_refused(make_plant, parameters, expected):
    with pytest.raises(ConfigError, match=expected.replace('[', r'\[').replace(']', r'\]')):
        make_plant(**parameters)


def test_the_plant_advances_once_every_robot_answered(make_plant):
    plant = make_plant(robots=['r1', 'r2', 'r3'], lock_step=True)
    clock = []
    plant.clock_pub.publish = lambda msg: clock.append(to_seconds(msg.clock))
    plant.publish_measurement()
    stamp = plant.channels[0].odom.header.stamp
    plant._on_cmd(_answer(stamp), plant.channels[2])
    plant._on_cmd(_answer(stamp), plant.channels[0])
    plant._on_cmd(_answer(stamp), plant.channels[2])  # a repeat: stale, no effect
    assert plant.step_index == 0 and clock == [0.0]
    plant._on_cmd(_answer(stamp), plant.channels[1])  # the last robot of the instant
    assert plant.step_index == 1 and clock == [0.0, PERIOD]
    assert all(channel.plant.time == pytest.approx(PERIOD) for channel in plant.channels)
    assert plant.channels[2].lock_step.stale == 1
    assert plant.statistics()['robots'] == 3


def test_each_robot_runs_the_scenario_in_its_own_place(tmp_path):
    document = read_parameter_file('paper_circle.yaml')
    sections = robot_sections(document, {'sim_plant': {'initial_y': 1.0}}, 3)
    assert sections['sim_plant'] == {'robots': ['robot1', 'robot2', 'robot3'],
                                     'initial_poses': [2.0, 1.0, 0.0, 6.0, 1.0, 0.0,
                                                       10.0, 1.0, 0.0]}
    assert [sections['/robot{}/trajectory_generator'.format(k)]['center']
            for k in (1, 2, 3)] == [[0.0, 0.0], [4.0, 0.0], [8.0, 0.0]]
    with pytest.raises(ConfigError, match='robots is set by --robots'):
        robot_sections(document, {'sim_plant': {'robots': ['a']}}, 2)
    files = write_robot_files({'kinematic_controller': {'kx': 2.0}, 'sim_plant': {
        'duration': 5.0}}, sections, str(tmp_path))
    overrides, robots = (read_parameter_file(path) for path in files)
    # The namespaced controllers take --set through the files' own /** keys.
    assert set(overrides) == {'/**/kinematic_controller', 'sim_plant'}
    assert list(robots)[-1] == '/robot3/trajectory_generator'

"""
Recorder node tests over real DDS: the recorder runs as its own process.

Every test uses its own ROS_DOMAIN_ID (graph_helpers.domain_id, offsets 101-107), set for
the processes it starts and for the rclpy context of the test process, which plays the
publishers.
"""

import contextlib
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from bounds import within
from geometry_msgs.msg import PoseStamped, Twist, WrenchStamped
from graph_helpers import domain_id
from mcap.reader import make_reader
from nav_msgs.msg import Odometry, Path as PathMsg
import pytest
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from wmr_backstepping.bag import BagError, BagReader, SchemaSource
from wmr_backstepping.bag.writer import DEFAULT_FLUSH_PERIOD
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.nodes.recorder import SimTimeline, WAIT_FOR_TOPICS_LIMIT

REPO = Path(__file__).resolve().parents[1]

# Graph discovery of a new process takes about a second here; leave room on a busy CI.
DISCOVERY_TIMEOUT = 20.0


@pytest.fixture
def processes():
    """Collect the processes a test starts; each is killed (if running) and waited for."""
    started = []
    yield started
    for process in started:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=10)


def _start_recorder(processes, domain, log_path, *ros_args):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    with open(log_path, 'wb') as log:
        process = subprocess.Popen(
            [sys.executable, '-m', 'wmr_backstepping.nodes.recorder', '--ros-args',
             *ros_args],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    processes.append(process)
    return process


@contextlib.contextmanager
def _publisher_node(domain, namespace):
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node('test_publisher', namespace=namespace, context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        context.try_shutdown()


def _wait_matched(publishers, recorder, log_path):
    deadline = time.monotonic() + DISCOVERY_TIMEOUT
    while time.monotonic() < deadline:
        assert recorder.poll() is None, Path(log_path).read_text()
        if all(p.get_subscription_count() > 0 for p in publishers):
            # Give the recorder's side of the match a moment too.
            time.sleep(0.3)
            return
        time.sleep(0.05)
    raise AssertionError('recorder never subscribed:\n' + Path(log_path).read_text())


def _wait_for_output(process, log_path, text):
    """Wait until the process's output holds ``text``."""
    deadline = time.monotonic() + DISCOVERY_TIMEOUT
    while text not in Path(log_path).read_text():
        assert process.poll() is None and time.monotonic() < deadline, \
            Path(log_path).read_text()
        time.sleep(0.05)


def _stop(process, sig, log_path):
    process.send_signal(sig)
    try:
        status = process.wait(timeout=15)
    except subprocess.TimeoutExpired:
        raise AssertionError('recorder ignored the signal:\n' + Path(log_path).read_text())
    return status


def _odometry(i):
    msg = Odometry()
    msg.header.frame_id = 'odom'
    msg.child_frame_id = 'base_link'
    msg.pose.pose.position.x = 0.01 * i
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x = 0.2
    return msg


def _wrench(i):
    msg = WrenchStamped()
    msg.header.frame_id = 'base_link'
    msg.wrench.force.x = 0.5 * i
    msg.wrench.torque.z = -0.1 * i
    return msg


def _reference(i):
    msg = MultiDOFJointTrajectory()
    msg.joint_names = ['h']
    point = MultiDOFJointTrajectoryPoint()
    point.velocities = [Twist()]
    point.velocities[0].linear.x = 0.1 * i
    msg.points = [point]
    return msg


def _clock(i):
    msg = Clock()
    msg.clock.sec = i
    msg.clock.nanosec = 1000 * i
    return msg


@pytest.mark.parametrize('executor', ['single_threaded', 'events'])
def test_round_trip_of_published_topics(tmp_path, processes, executor):
    domain = domain_id(101 if executor == 'events' else 106)
    log_path = tmp_path / 'recorder.log'
    bag_path = tmp_path / 'bag'
    recorder = _start_recorder(processes, domain, log_path, '-r', '__ns:=/rt',
                               '-p', 'output:={}'.format(bag_path),
                               '-p', 'executor:=' + executor)
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    best_effort = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    count = 30
    published = {}
    with _publisher_node(domain, '/rt') as node:
        # Latched path published before the recorder can have subscribed to it.
        path_pub = node.create_publisher(PathMsg, 'reference_path', latched)
        path = PathMsg()
        path.header.frame_id = 'odom'
        path.poses = [PoseStamped() for _ in range(3)]
        path.poses[2].pose.position.y = 1.5
        path_pub.publish(path)
        published['/rt/reference_path'] = [path]
        streams = {
            '/rt/odom': (node.create_publisher(Odometry, 'odom', reliable), _odometry),
            '/rt/force_estimate': (
                node.create_publisher(WrenchStamped, 'force_estimate', reliable), _wrench),
            '/rt/reference': (
                node.create_publisher(MultiDOFJointTrajectory, 'reference', reliable),
                _reference),
            '/clock': (node.create_publisher(Clock, '/clock', best_effort), _clock),
        }
        _wait_matched([path_pub] + [p for p, _ in streams.values()], recorder, log_path)
        before = time.time_ns()
        for i in range(count):
            for topic, (publisher, factory) in streams.items():
                msg = factory(i)
                publisher.publish(msg)
                published.setdefault(topic, []).append(msg)
            time.sleep(0.004)
        time.sleep(1.0)
        assert _stop(recorder, signal.SIGINT, log_path) == 0, log_path.read_text()
    after = time.time_ns()
    assert (bag_path / 'metadata.yaml').is_file()
    types = {
        '/rt/reference_path': 'nav_msgs/msg/Path', '/rt/odom': 'nav_msgs/msg/Odometry',
        '/rt/force_estimate': 'geometry_msgs/msg/WrenchStamped',
        '/rt/reference': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
        '/clock': 'rosgraph_msgs/msg/Clock'}
    classes = {topic: type(messages[0]) for topic, messages in published.items()}
    source = SchemaSource()

    with Reader(bag_path) as reader:
        connections = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in connections.items()} == types
        assert {t: c.msgcount for t, c in connections.items()} == \
            {t: len(m) for t, m in published.items()}
        for topic, connection in connections.items():
            assert connection.digest == source.type_hash(types[topic])
        offered = {t: c.ext.offered_qos_profiles[0] for t, c in connections.items()}
        assert offered['/rt/reference_path'].durability == QosDurability.TRANSIENT_LOCAL
        assert offered['/rt/odom'].durability == QosDurability.VOLATILE
        assert offered['/rt/odom'].reliability == QosReliability.RELIABLE
        assert offered['/clock'].reliability == QosReliability.BEST_EFFORT
        recorded = {}
        for connection, _, data in reader.messages():
            # Compare content: CDR padding bytes are unspecified, so bytes may differ.
            recorded.setdefault(connection.topic, []).append(
                deserialize_message(bytes(data), classes[connection.topic]))
    assert recorded == published

    with open(bag_path / 'bag_0.mcap', 'rb') as handle:
        mcap = make_reader(handle)
        assert mcap.get_header().profile == 'ros2'
        rows = [(c.topic, m.log_time, m.publish_time, m.data)
                for _, c, m in mcap.iter_messages(log_time_order=False)]
    assert len(rows) == sum(len(m) for m in published.values())
    for topic, messages in published.items():
        assert [deserialize_message(r[3], classes[topic]) for r in rows if r[0] == topic] == \
            messages
    log_times = [r[1] for r in rows]
    assert log_times == sorted(log_times)
    for topic, log_time, publish_time, _ in rows:
        assert log_time < after
        # publish_time is the source time, log_time the receive time (a little later),
        # whatever the executor: the recording subscriptions are taken from, not spun.
        assert publish_time <= log_time
        if topic != '/rt/reference_path':
            assert before <= publish_time

    odom = [m.message for m in BagReader(bag_path).messages(['/rt/odom'])]
    assert [round(m.pose.pose.position.x, 6) for m in odom] == \
        [round(0.01 * i, 6) for i in range(count)]


def test_sim_time_log_times_are_the_clock_in_effect(tmp_path, processes):
    # With use_sim_time a message is logged at the simulated time of the last /clock
    # received before it, as ros2 bag record --use-sim-time does.
    domain = domain_id(107)
    log_path = tmp_path / 'recorder.log'
    bag_path = tmp_path / 'sim'
    recorder = _start_recorder(processes, domain, log_path, '-p', 'topics:=[odom, /clock]',
                               '-p', 'use_sim_time:=true', '-p', 'output:={}'.format(bag_path))
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    count = 20
    with _publisher_node(domain, '/') as node:
        clock_pub = node.create_publisher(Clock, '/clock', reliable)
        odom_pub = node.create_publisher(Odometry, 'odom', reliable)
        _wait_matched([clock_pub, odom_pub], recorder, log_path)
        for i in range(count):
            clock_pub.publish(_clock(100 + i))
            time.sleep(0.004)
            odom_pub.publish(_odometry(i))
            time.sleep(0.004)
        time.sleep(0.5)
        assert _stop(recorder, signal.SIGINT, log_path) == 0, log_path.read_text()
    clock_ns = [(100 + i) * 10 ** 9 + 1000 * (100 + i) for i in range(count)]
    rows = [(m.topic, m.log_time_ns, m.message) for m in BagReader(bag_path).messages()]
    assert [t for topic, t, _ in rows if topic == '/clock'] == clock_ns
    odom = [(t, m.pose.pose.position.x) for topic, t, m in rows if topic == '/odom']
    assert [t for t, _ in odom] == clock_ns
    assert [x for _, x in odom] == pytest.approx([0.01 * i for i in range(count)])


def test_sim_timeline_gives_the_last_clock_received():
    timeline = SimTimeline(keep=3)
    assert timeline.at(5) is None
    timeline.add(10, 1000)
    timeline.add(30, 3000)
    timeline.add(20, 2000)  # taken out of receive order
    assert [timeline.at(t) for t in (9, 10, 15, 20, 29, 30, 99)] == \
        [None, 1000, 1000, 2000, 2000, 3000, 3000]
    for k in range(4, 10):
        timeline.add(10 * k, 1000 * k)
    # Bounded: past twice `keep` entries only the last `keep` stay (here 50, 60, 70 + 80, 90).
    assert [timeline.at(t) for t in (45, 55, 95)] == [None, 5000, 9000]


def test_sigkill_loses_at_most_about_a_second(tmp_path, processes):
    domain = domain_id(102)
    log_path = tmp_path / 'recorder.log'
    bag_path = tmp_path / 'killed'
    recorder = _start_recorder(processes, domain, log_path, '-p', 'topics:=[odom]',
                               '-p', 'output:={}'.format(bag_path))
    with _publisher_node(domain, '/') as node:
        publisher = node.create_publisher(Odometry, 'odom', QoSProfile(depth=100))
        _wait_matched([publisher], recorder, log_path)
        sent = []
        start = time.monotonic()
        i = 0
        while time.monotonic() - start < 2.5:
            publisher.publish(_odometry(i))
            sent.append(time.time_ns())
            i += 1
            time.sleep(0.01)
        kill_ns = time.time_ns()
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    assert not (bag_path / 'metadata.yaml').exists()
    with pytest.raises(BagError, match='tolerant'):
        list(BagReader(bag_path).messages())
    reader = BagReader(bag_path, tolerant=True)
    messages = list(reader.messages())
    assert reader.damage
    xs = [round(m.message.pose.pose.position.x, 6) for m in messages]
    assert xs == [round(0.01 * k, 6) for k in range(len(xs))]
    # Everything published more than about a second before the kill is on disk: the loss is
    # at most a flush period and the time to take and write what came in.
    loss = (kill_ns - messages[-1].publish_time_ns) * 1e-9
    assert within('recorder.kill_loss_beyond_flush_s', loss - DEFAULT_FLUSH_PERIOD, 0.5)
    assert len(messages) >= sum(1 for t in sent if t < kill_ns - 1_000_000_000)
    # bag_reindex repairs it in place: rosbags reads it, with every message kept.
    kept = [(m.topic, m.log_time_ns, m.data) for m in reader.raw_messages()]
    assert len(kept) == len(messages)
    with pytest.raises(Exception):
        Reader(bag_path).open()
    result = subprocess.run([sys.executable, '-m', 'wmr_backstepping.tools.reindex',
                             str(bag_path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert (bag_path / 'metadata.yaml').is_file()
    with Reader(bag_path) as repaired:
        assert [(c.topic, c.msgcount) for c in repaired.connections] == [
            ('/odom', len(messages))]
        rows = [(c.topic, t, bytes(d)) for c, t, d in repaired.messages()]
    assert rows == kept
    assert BagReader(bag_path).damage == []


def test_sigterm_closes_bag_with_late_topic_and_one_never_seen(tmp_path, processes):
    domain = domain_id(103)
    log_path = tmp_path / 'recorder.log'
    bag_path = tmp_path / 'late'
    recorder = _start_recorder(processes, domain, log_path, '-p', 'topics:=[odom, cmd_vel]',
                               '-p', 'output:={}'.format(bag_path),
                               '-p', 'storage_compression:=zstd')
    with _publisher_node(domain, '/') as node:
        # The publisher comes after the recorder is up and has looked for both topics.
        _wait_for_output(recorder, log_path, 'recording /odom, /cmd_vel to')
        publisher = node.create_publisher(Twist, 'cmd_vel', QoSProfile(depth=50))
        _wait_matched([publisher], recorder, log_path)
        for i in range(10):
            msg = Twist()
            msg.angular.z = 0.1 * i
            publisher.publish(msg)
        # In the recorder's queue once acknowledged: its stop takes what is queued.
        assert publisher.wait_for_all_acked(Duration(seconds=DISCOVERY_TIMEOUT))
        assert _stop(recorder, signal.SIGTERM, log_path) == 0, log_path.read_text()
    assert 'never seen: /odom' in log_path.read_text()
    with Reader(bag_path) as reader:
        assert [(c.topic, c.msgtype, c.msgcount) for c in reader.connections] == [
            ('/cmd_vel', 'geometry_msgs/msg/Twist', 10)]
    with open(bag_path / 'late_0.mcap', 'rb') as handle:
        assert {c.compression for c in make_reader(handle).get_summary().chunk_indexes} == \
            {'zstd'}
    spins = [m.message.angular.z for m in BagReader(bag_path).messages()]
    assert spins == pytest.approx([0.1 * i for i in range(10)])


def test_wait_for_topics_holds_every_subscription_until_each_has_a_publisher(
        tmp_path, make_recorder):
    # A lock-step plant starts once the recorder takes odom: were odom subscribed before the
    # commands' publisher is found, the bag would miss the first commands.
    recorder = make_recorder(topics=['odom', 'cmd_vel', 'joint_states'],
                             wait_for_topics=['odom', 'cmd_vel', 'not_recorded'],
                             output=str(tmp_path / 'bag'))
    publishers = rclpy.create_node('publishers', context=recorder.context)
    try:
        publishers.create_publisher(Odometry, 'odom', 10)
        recorder._check_graph()
        assert recorder.recorded_topics == []  # odom has its publisher, cmd_vel not yet
        publishers.create_publisher(Twist, 'cmd_vel', 10)
        recorder._check_graph()
        assert sorted(recorder.recorded_topics) == ['/cmd_vel', '/odom']
        publishers.create_publisher(JointState, 'joint_states', 10)  # then each as it comes
        recorder._check_graph()
        assert sorted(recorder.recorded_topics) == ['/cmd_vel', '/joint_states', '/odom']
    finally:
        publishers.destroy_node()


@pytest.mark.parametrize('parameter', ['topics', 'wait_for_topics'])
def test_an_invalid_topic_name_is_refused_with_its_parameter(tmp_path, make_recorder,
                                                             parameter):
    values = {'topics': ['odom'], parameter: ['odom', 'bad name']}
    with pytest.raises(ConfigError, match="parameter '{}': invalid topic name 'bad name'"
                       .format(parameter)):
        make_recorder(output=str(tmp_path / 'bag'), **values)
    assert not (tmp_path / 'bag').exists()  # refused before the bag was opened


def test_wait_for_topics_ends_after_its_limit(tmp_path, make_recorder):
    recorder = make_recorder(topics=['odom', 'cmd_vel'], wait_for_topics=['cmd_vel'],
                             output=str(tmp_path / 'bag'))
    publishers = rclpy.create_node('publishers', context=recorder.context)
    try:
        publishers.create_publisher(Odometry, 'odom', 10)
        recorder._check_graph()
        assert recorder.recorded_topics == []
        # The steady clock the wait is timed on, moved past the limit.
        recorder._wait_started -= Duration(seconds=WAIT_FOR_TOPICS_LIMIT)
        recorder._check_graph()
        assert recorder.recorded_topics == ['/odom']
    finally:
        publishers.destroy_node()


@pytest.mark.parametrize('case', ['missing', 'read_only'])
def test_bad_output_folder_is_one_error_line(tmp_path, processes, case):
    locked = tmp_path / 'locked'
    locked.mkdir()
    if case == 'missing':
        output = tmp_path / 'no' / 'such' / 'bag'
        expected = 'does not exist'
    else:
        locked.chmod(0o555)
        output = locked / 'bag'
        expected = 'read-only'
    log_path = tmp_path / 'recorder.log'
    try:
        recorder = _start_recorder(processes, domain_id(104), log_path,
                                   '-p', 'output:={}'.format(output))
        status = recorder.wait(timeout=30)
        created = output.exists()
    finally:
        locked.chmod(0o755)
    lines = [line for line in log_path.read_text().splitlines() if line.strip()]
    assert status != 0
    assert len(lines) == 1, lines
    assert expected in lines[0] and str(output.parent) in lines[0]
    assert lines[0].startswith('[recorder] error:')
    assert not created

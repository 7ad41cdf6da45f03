"""BagWriter and schema tests: bags that rosbags and the mcap reader read as rosbag2's own."""

from pathlib import Path

from builtin_interfaces.msg import Duration as DurationMsg, Time
from geometry_msgs.msg import Transform, Twist, WrenchStamped
from mcap.reader import make_reader
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import serialize_message
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from wmr_backstepping.bag import (
    BagError, BagReader, BagWriter, DefinitionNotFoundError, normalize_qos_profile,
    SchemaSource)
from wmr_backstepping.bag.schema import SEPARATOR
import yaml

SAMPLES = Path(__file__).parent / 'data' / 'rosbag2_samples'

INFINITE = {'sec': 9223372036, 'nsec': 854775807}

# A publisher as the graph reports it (rclpy enum numbers, rmw's infinite durations).
RELIABLE_VOLATILE = {
    'history': 3, 'depth': 0, 'reliability': 1, 'durability': 2, 'deadline': INFINITE,
    'lifespan': INFINITE, 'liveliness': 1, 'liveliness_lease_duration': INFINITE,
    'avoid_ros_namespace_conventions': False}
LATCHED = dict(RELIABLE_VOLATILE, durability=1)
BEST_EFFORT = dict(RELIABLE_VOLATILE, reliability=2)

N = 12


def _odometry(i):
    msg = Odometry()
    msg.header.stamp = Time(sec=100 + i, nanosec=5000 * i)
    msg.header.frame_id = 'odom'
    msg.child_frame_id = 'base_link'
    msg.pose.pose.position.x = 0.1 * i
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance[0] = 0.01 * i
    msg.twist.twist.angular.z = -0.5 * i
    return msg


def _wrench(i):
    msg = WrenchStamped()
    msg.header.frame_id = 'base_link'
    msg.wrench.force.x = 2.0 + i
    msg.wrench.torque.z = -0.25 * i
    return msg


def _trajectory(i):
    msg = MultiDOFJointTrajectory()
    msg.joint_names = ['h']
    point = MultiDOFJointTrajectoryPoint()
    point.transforms = [Transform()]
    point.transforms[0].translation.x = float(i)
    point.velocities = [Twist()]
    point.velocities[0].linear.y = 0.5 * i
    point.accelerations = [Twist()]
    point.time_from_start = DurationMsg(sec=i, nanosec=7)
    msg.points = [point]
    return msg


def _clock(i):
    return Clock(clock=Time(sec=i, nanosec=123))


# topic -> (type name, message factory, offered QoS)
TOPICS = {
    '/odom': ('nav_msgs/msg/Odometry', _odometry, RELIABLE_VOLATILE),
    '/force_estimate': ('geometry_msgs/msg/WrenchStamped', _wrench, LATCHED),
    '/reference': ('trajectory_msgs/msg/MultiDOFJointTrajectory', _trajectory,
                   RELIABLE_VOLATILE),
    '/clock': ('rosgraph_msgs/msg/Clock', _clock, BEST_EFFORT),
}


def _write_sample(path, **options):
    """Write N messages per topic, interleaved; return [(topic, log, pub, bytes)]."""
    written = []
    with BagWriter(path, **options) as bag:
        for topic, (type_name, _, qos) in TOPICS.items():
            bag.add_topic(topic, type_name, [qos])
        log_time = 1_700_000_000_000_000_000
        for i in range(N):
            for topic, (_, factory, _) in TOPICS.items():
                log_time += 1_000_000
                data = serialize_message(factory(i))
                bag.write(topic, data, log_time, log_time - 250_000)
                written.append((topic, log_time, log_time - 250_000, data))
    return written


def test_bag_reads_back_with_rosbags_as_rosbag2_bag(tmp_path):
    bag_path = tmp_path / 'run'
    written = _write_sample(bag_path)
    assert sorted(p.name for p in bag_path.iterdir()) == ['metadata.yaml', 'run_0.mcap']
    source = SchemaSource()
    with Reader(bag_path) as reader:
        assert reader.message_count == len(written)
        connections = {c.topic: c for c in reader.connections}
        assert set(connections) == set(TOPICS)
        for topic, (type_name, _, _) in TOPICS.items():
            connection = connections[topic]
            assert connection.msgtype == type_name
            assert connection.msgcount == N
            assert connection.digest == source.type_hash(type_name)
            assert connection.digest.startswith('RIHS01_')
            assert connection.ext.serialization_format == 'cdr'
            assert len(connection.ext.offered_qos_profiles) == 1
        assert connections['/force_estimate'].ext.offered_qos_profiles[0].durability == \
            QosDurability.TRANSIENT_LOCAL
        assert connections['/odom'].ext.offered_qos_profiles[0].durability == \
            QosDurability.VOLATILE
        assert connections['/clock'].ext.offered_qos_profiles[0].reliability == \
            QosReliability.BEST_EFFORT
        assert connections['/odom'].ext.offered_qos_profiles[0].history == QosHistory.UNKNOWN
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
        assert got == [(topic, log, data) for topic, log, _, data in written]
        # The definitions stored in the file decode the messages (no installed types used).
        store = get_typestore(Stores.EMPTY)
        for connection in reader.connections:
            store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        decoded = [store.deserialize_cdr(d, c.msgtype) for c, _, d in reader.messages()
                   if c.topic == '/reference']
    assert [m.points[0].transforms[0].translation.x for m in decoded] == \
        [float(i) for i in range(N)]
    assert decoded[3].points[0].time_from_start.sec == 3


def test_bag_reads_back_with_mcap_reader(tmp_path):
    bag_path = tmp_path / 'run'
    written = _write_sample(bag_path)
    with open(bag_path / 'run_0.mcap', 'rb') as handle:
        reader = make_reader(handle)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(written)
        assert {s.name for s in summary.schemas.values()} == {t for t, _, _ in TOPICS.values()}
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            offered = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            expected = normalize_qos_profile(TOPICS[channel.topic][2])
            assert offered == [expected]
        assert all(c.compression == '' for c in summary.chunk_indexes)
        got = [(c.topic, m.log_time, m.publish_time, m.data)
               for _, c, m in reader.iter_messages(log_time_order=True)]
        assert got == written
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    assert len(records) == 1
    embedded = yaml.safe_load(records[0].metadata['serialized_metadata'])
    on_disk = yaml.safe_load((bag_path / 'metadata.yaml').read_text())
    assert embedded == on_disk['rosbag2_bagfile_information']


def _keys(node, prefix=''):
    """All key paths of a YAML document (list items merged)."""
    keys = set()
    if isinstance(node, dict):
        for key, value in node.items():
            keys.add(prefix + key)
            keys |= _keys(value, prefix + key + '.')
    elif isinstance(node, list):
        for item in node:
            keys |= _keys(item, prefix)
    return keys


def test_metadata_yaml_is_version_9_with_every_rosbag2_key(tmp_path):
    bag_path = tmp_path / 'run'
    written = _write_sample(bag_path)
    ours = yaml.safe_load((bag_path / 'metadata.yaml').read_text())
    theirs = yaml.safe_load(
        (SAMPLES / 'bag_with_topics_and_service_events' / 'metadata.yaml').read_text())
    assert _keys(theirs) <= _keys(ours)
    info = ours['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run_0.mcap']
    assert info['message_count'] == len(written) == info['files'][0]['message_count']
    assert info['starting_time']['nanoseconds_since_epoch'] == written[0][1]
    assert info['duration']['nanoseconds'] == written[-1][1] - written[0][1]
    topic = next(t['topic_metadata'] for t in info['topics_with_message_count']
                 if t['topic_metadata']['name'] == '/force_estimate')
    # Version 9 stores QoS as a YAML list with policy names, not an escaped string.
    assert topic['offered_qos_profiles'][0]['durability'] == 'transient_local'
    assert topic['offered_qos_profiles'][0]['reliability'] == 'reliable'
    assert topic['offered_qos_profiles'][0]['deadline'] == INFINITE
    assert not (bag_path / 'metadata.yaml.tmp').exists()


def test_schema_text_has_rosbag2_dependency_layout():
    source = SchemaSource()
    schema = source.schema('nav_msgs/msg/Odometry')
    sections = schema.text.split('\n' + SEPARATOR + '\n')
    assert sections[0] == source.find_file('nav_msgs/msg/Odometry').read_text()
    names = []
    for section in sections[1:]:
        head, _, body = section.partition('\n')
        assert head.startswith('MSG: ')
        names.append(head[len('MSG: '):])
        assert body == source.find_file(names[-1]).read_text()
    # Depth first, each type's own dependencies sorted; names spelled as in the field
    # (Pose is written bare inside PoseWithCovariance and gets its package prepended).
    assert names == [
        'geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose', 'geometry_msgs/Point',
        'geometry_msgs/Quaternion', 'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist',
        'geometry_msgs/Vector3', 'std_msgs/Header', 'builtin_interfaces/Time']
    assert len(names) == len(set(names))
    assert schema.encoding == 'ros2msg'
    assert schema.type_hash == \
        'RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0'


def test_schema_of_a_missing_type_is_a_clear_error(tmp_path):
    with pytest.raises(DefinitionNotFoundError, match='nav_msgs/msg/NoSuchType'):
        SchemaSource().schema('nav_msgs/msg/NoSuchType')
    with pytest.raises(DefinitionNotFoundError, match='std_msgs/msg/Header'):
        SchemaSource(search_paths=[tmp_path]).schema('std_msgs/msg/Header')
    with pytest.raises(ValueError, match='type_name'):
        SchemaSource().schema('not a type')
    with BagWriter(tmp_path / 'bag') as bag:
        with pytest.raises(DefinitionNotFoundError, match='NoSuchType'):
            bag.add_topic('/x', 'nav_msgs/msg/NoSuchType')
        assert bag.topics() == {}


def test_existing_bag_is_never_overwritten(tmp_path):
    bag_path = tmp_path / 'run'
    _write_sample(bag_path)
    before = (bag_path / 'run_0.mcap').read_bytes()
    with pytest.raises(BagError, match='already exists'):
        BagWriter(bag_path)
    assert (bag_path / 'run_0.mcap').read_bytes() == before
    some_file = tmp_path / 'plain_file'
    some_file.write_text('x')
    with pytest.raises(BagError, match='already exists'):
        BagWriter(some_file)
    # An empty folder (made by a launcher beforehand) is accepted.
    (tmp_path / 'empty').mkdir()
    with BagWriter(tmp_path / 'empty') as bag:
        assert bag.mcap_path == tmp_path / 'empty' / 'empty_0.mcap'


def test_missing_or_read_only_folder_is_refused_in_one_line(tmp_path):
    with pytest.raises(BagError) as missing:
        BagWriter(tmp_path / 'nowhere' / 'run')
    assert 'does not exist' in str(missing.value)
    assert '\n' not in str(missing.value)
    locked = tmp_path / 'locked'
    locked.mkdir()
    locked.chmod(0o555)
    try:
        with pytest.raises(BagError) as read_only:
            BagWriter(locked / 'run')
    finally:
        locked.chmod(0o755)
    assert 'read-only' in str(read_only.value)
    assert str(locked) in str(read_only.value)
    assert '\n' not in str(read_only.value)
    assert not (locked / 'run').exists()


def test_log_time_never_decreases(tmp_path):
    with BagWriter(tmp_path / 'run') as bag:
        bag.add_topic('/clock', 'rosgraph_msgs/msg/Clock', [BEST_EFFORT])
        for log_time in (100, 300, 200, 400):
            bag.write('/clock', serialize_message(_clock(log_time)), log_time, 50)
    times = [m.log_time_ns for m in BagReader(tmp_path / 'run').raw_messages()]
    assert times == [100, 300, 300, 400]


def test_open_chunk_is_flushed_after_flush_period(tmp_path):
    now = [0.0]
    bag = BagWriter(tmp_path / 'run', flush_period=0.5, clock=lambda: now[0])
    try:
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry', [RELIABLE_VOLATILE])
        bag.write('/odom', serialize_message(_odometry(1)), 10, 10)
        now[0] = 0.3
        assert not bag.flush_if_due()
        unfinished = BagReader(bag.mcap_path, tolerant=True)
        assert list(unfinished.raw_messages()) == []
        now[0] = 0.6
        assert bag.flush_if_due()
        # Without close(): what a SIGKILL would leave on disk already holds the message.
        unfinished = BagReader(bag.mcap_path, tolerant=True)
        assert [m.log_time_ns for m in unfinished.raw_messages()] == [10]
        assert unfinished.damage and 'footer' in unfinished.damage[0]
        with pytest.raises(BagError, match='tolerant'):
            list(BagReader(bag.mcap_path).raw_messages())
    finally:
        bag.close()
    assert BagReader(tmp_path / 'run').message_count == 1


def test_zstd_chunks_read_back(tmp_path):
    written = _write_sample(tmp_path / 'run', compression='zstd')
    with open(tmp_path / 'run' / 'run_0.mcap', 'rb') as handle:
        summary = make_reader(handle).get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    with Reader(tmp_path / 'run') as reader:
        assert [bytes(d) for _, _, d in reader.messages()] == [w[3] for w in written]


def test_bad_arguments_name_the_field(tmp_path):
    with pytest.raises(ValueError, match='compression'):
        BagWriter(tmp_path / 'a', compression='lz5')
    with pytest.raises(ValueError, match='flush_period'):
        BagWriter(tmp_path / 'b', flush_period=0.0)
    with pytest.raises(ValueError, match='reliability'):
        normalize_qos_profile({'reliability': 'sometimes'})
    with pytest.raises(ValueError, match='deadline'):
        normalize_qos_profile({'deadline': {'sec': -1, 'nsec': 0}})
    with BagWriter(tmp_path / 'c') as bag:
        with pytest.raises(ValueError, match='fully qualified'):
            bag.add_topic('odom', 'nav_msgs/msg/Odometry')
        with pytest.raises(ValueError, match='not added'):
            bag.write('/odom', b'', 0)
    with pytest.raises(BagError, match='closed'):
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry')
    assert normalize_qos_profile(LATCHED) == normalize_qos_profile(
        dict(LATCHED, history='unknown', reliability='reliable', durability='transient_local',
             liveliness='automatic'))

"""BagReader tests: rosbag2's own sample bags, our bags, and damaged recordings."""

from pathlib import Path
import shutil

from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import serialize_message

from wmr_backstepping.bag import BagError, BagReader, BagWriter, read_messages

SAMPLES = Path(__file__).parent / 'data' / 'rosbag2_samples'


def _in_log_time_order(messages):
    return all(a.log_time_ns <= b.log_time_ns for a, b in zip(messages, messages[1:]))


def test_reads_version_7_bag_of_test_msgs():
    reader = BagReader(SAMPLES / 'cdr_test')
    assert reader.metadata['version'] == 7
    topics = reader.topics()
    assert {name: (t.type_name, t.message_count) for name, t in topics.items()} == {
        '/test_topic': ('test_msgs/msg/BasicTypes', 3),
        '/array_topic': ('test_msgs/msg/Arrays', 4)}
    assert topics['/array_topic'].offered_qos_profiles[0]['depth'] == 4
    messages = list(reader.messages())
    assert len(messages) == 7
    assert _in_log_time_order(messages)
    assert messages[0].log_time_ns == 1586406456763032325
    # test_msgs is not installed: the types come from the schemas inside the file.
    basic = [m.message for m in messages if m.topic == '/test_topic']
    assert [m.int32_value for m in basic] == [123, 123, 123]
    arrays = [m.message for m in messages if m.topic == '/array_topic']
    assert list(arrays[0].bool_values) == [True, False, True]


def test_reads_version_8_bag_with_service_events():
    reader = BagReader(SAMPLES / 'bag_with_topics_and_service_events')
    assert reader.metadata['version'] == 8
    topics = reader.topics()
    assert {name: (t.type_name, t.message_count) for name, t in topics.items()} == {
        '/test_topic1': ('test_msgs/msg/Strings', 1),
        '/test_topic2': ('test_msgs/msg/Strings', 1),
        '/test_service1/_service_event': ('test_msgs/srv/BasicTypes_Event', 4),
        '/test_service2/_service_event': ('test_msgs/srv/BasicTypes_Event', 4),
        '/events/write_split': ('rosbag2_interfaces/msg/WriteSplitEvent', 0)}
    assert topics['/test_topic1'].type_hash.startswith('RIHS01_')
    assert topics['/test_service1/_service_event'].offered_qos_profiles[0]['durability'] == \
        'transient_local'
    messages = list(reader.messages())
    assert len(messages) == 10 == reader.message_count
    assert _in_log_time_order(messages)
    strings = [m for m in messages if m.topic == '/test_topic1'][0].message
    assert strings.string_value_default1 == 'Hello world!'
    # rosbag2 stores the .srv text for an event type; it still decodes as an event.
    events = [m.message for m in messages if m.topic == '/test_service1/_service_event']
    assert [e.info.event_type for e in events] == [0, 3, 0, 3]
    assert [len(e.request) for e in events] == [1, 0, 1, 0]
    assert [len(e.response) for e in events] == [0, 1, 0, 1]


def test_reads_split_bag_without_metadata_yaml():
    reader = BagReader(SAMPLES / 'multiple_files')
    assert reader.metadata is None
    assert [p.name for p in reader.files] == [
        'multiple_files_0.mcap', 'multiple_files_1.mcap', 'multiple_files_2.mcap']
    topics = reader.topics()
    assert {n: (t.type_name, t.message_count) for n, t in topics.items()} == {
        '/chatter': ('std_msgs/msg/String', 1324 + 1324 + 529)}
    messages = list(reader.messages())
    assert len(messages) == 3177
    assert _in_log_time_order(messages)
    assert {m.message.data for m in messages} == {'test'}
    assert messages[0].log_time_ns == 1616653333034080451
    assert messages[-1].log_time_ns == 1616653339386193357


def test_reads_a_bare_mcap_file():
    messages = list(read_messages(SAMPLES / 'cdr_test' / 'cdr_test_0.mcap',
                                  topics=['/test_topic']))
    assert [(m.topic, m.type_name) for m in messages] == [
        ('/test_topic', 'test_msgs/msg/BasicTypes')] * 3
    topic, type_name, log_time, publish_time, message = messages[0]
    assert (topic, log_time, message.int32_value) == ('/test_topic', 1586406456763032325, 123)


def _write_bag(path, count, chunk_size=4096):
    """Write a bag of `count` odometry messages over many small chunks."""
    with BagWriter(path, chunk_size=chunk_size) as bag:
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry', [{'reliability': 'reliable'}])
        for i in range(count):
            msg = Odometry()
            msg.pose.pose.position.x = float(i)
            bag.write('/odom', serialize_message(msg), 1000 + i, 500 + i)
    return path


def test_truncated_recording_reads_tolerantly_up_to_the_damage(tmp_path):
    bag = _write_bag(tmp_path / 'full', 400)
    data = (bag / 'full_0.mcap').read_bytes()
    killed = tmp_path / 'killed'
    killed.mkdir()
    # What a killed recording leaves: no metadata.yaml, the file cut inside a chunk.
    (killed / 'killed_0.mcap').write_bytes(data[:len(data) // 2])
    with pytest.raises(BagError, match='tolerant=True'):
        list(BagReader(killed).messages())
    reader = BagReader(killed, tolerant=True)
    messages = list(reader.messages())
    xs = [m.message.pose.pose.position.x for m in messages]
    assert 100 < len(xs) < 400
    assert xs == [float(i) for i in range(len(xs))]
    assert [m.publish_time_ns for m in messages] == [500 + i for i in range(len(xs))]
    assert len(reader.damage) == 1 and 'killed_0.mcap' in reader.damage[0]
    assert reader.topics()['/odom'].message_count == len(xs)


def test_corrupted_chunk_stops_tolerant_reading_cleanly(tmp_path):
    bag = _write_bag(tmp_path / 'bad', 300)
    path = bag / 'bad_0.mcap'
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(b ^ 0xFF for b in data[middle:middle + 64])
    path.write_bytes(bytes(data))
    with pytest.raises(BagError):
        list(BagReader(bag).messages())
    reader = BagReader(bag, tolerant=True)
    xs = [m.message.pose.pose.position.x for m in reader.messages()]
    assert 0 < len(xs) < 300
    assert xs == [float(i) for i in range(len(xs))]
    assert reader.damage


def test_folder_without_metadata_and_missing_files(tmp_path):
    bag = _write_bag(tmp_path / 'run', 20)
    (bag / 'metadata.yaml').unlink()
    assert BagReader(bag).message_count == 20
    copy = tmp_path / 'copy'
    shutil.copytree(SAMPLES / 'cdr_test', copy)
    (copy / 'cdr_test_0.mcap').unlink()
    with pytest.raises(BagError, match='missing'):
        BagReader(copy)
    with pytest.raises(BagError, match='no bag'):
        BagReader(tmp_path / 'nothing_here')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='no .mcap'):
        BagReader(tmp_path / 'empty')

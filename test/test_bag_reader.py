"""BagReader tests: rosbag2's own sample bags, our bags, and damaged recordings."""

from pathlib import Path
import shutil

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import serialize_message

from wmr_backstepping.bag import BagError, BagReader, BagWriter, read_messages
from wmr_backstepping.bag.writer import dump_yaml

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


def _load_metadata(path):
    return dict(BagReader(Path(path).parent).metadata)


def _save_metadata(folder, info):
    (Path(folder) / 'metadata.yaml').write_text(
        dump_yaml({'rosbag2_bagfile_information': info}) + '\n')


def _copy_mcap(source, target, encoding=None, extra_topics=()):
    """
    Rewrite an MCAP file record for record, as rosbag2 variants of it would be written.

    :param encoding: every channel's message_encoding instead of the source's
    :param extra_topics: (topic, schema name, schema text, [(log time, CDR bytes)]) to add
    """
    with open(source, 'rb') as handle:
        reader = make_reader(handle)
        header = reader.get_header()
        summary = reader.get_summary()
        messages = list(reader.iter_messages(log_time_order=False))
    with open(target, 'wb') as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start(profile=header.profile, library=header.library)
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data)
                   for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(
            c.topic, encoding or c.message_encoding, schemas[c.schema_id], dict(c.metadata))
            for cid, c in summary.channels.items()}
        for _, channel, message in messages:
            writer.add_message(channels[channel.id], message.log_time, message.data,
                               message.publish_time, message.sequence)
        for topic, name, text, rows in extra_topics:
            channel = writer.register_channel(
                topic, 'cdr', writer.register_schema(name, 'ros2msg', text.encode()),
                {'offered_qos_profiles': ''})
            for log_time, data in rows:
                writer.add_message(channel, log_time, data, log_time)
        writer.finish()


#: A test_msgs/msg/Empty message in CDR: the header, then the one placeholder byte every
#: empty structure gets (as in rosbag2's rewriter_a bag).
EMPTY_CDR = b'\x00\x01\x00\x00\x00'


def test_reads_a_bag_whose_empty_message_type_has_an_empty_schema(tmp_path):
    # As rosbag2's rewriter_a bag (rosbag2_transport/test/resources/mcap): an Empty topic
    # whose ros2msg schema is the empty text (the definition of a message without fields)
    # beside other topics, metadata.yaml version 5.
    bag = tmp_path / 'with_empty'
    bag.mkdir()
    empty_rows = [(1586406456763032325 + 1000 * i, EMPTY_CDR) for i in range(5)]
    _copy_mcap(SAMPLES / 'cdr_test' / 'cdr_test_0.mcap', bag / 'with_empty_0.mcap',
               extra_topics=[('/empty', 'test_msgs/msg/Empty', '', empty_rows)])
    info = _load_metadata(SAMPLES / 'cdr_test' / 'metadata.yaml')
    info.update(version=5, message_count=12, relative_file_paths=['with_empty_0.mcap'])
    info.pop('custom_data')
    info['files'][0].update(path='with_empty_0.mcap', message_count=12)
    info['topics_with_message_count'].append({'topic_metadata': {
        'name': '/empty', 'type': 'test_msgs/msg/Empty', 'serialization_format': 'cdr',
        'offered_qos_profiles': ''}, 'message_count': 5})
    _save_metadata(bag, info)
    with open(bag / 'with_empty_0.mcap', 'rb') as handle:
        schemas = make_reader(handle).get_summary().schemas.values()
    assert [len(s.data) for s in schemas if s.name == 'test_msgs/msg/Empty'] == [0]
    reader = BagReader(bag)
    assert reader.metadata['version'] == 5
    topics = reader.topics()
    assert {name: (t.type_name, t.message_count) for name, t in topics.items()} == {
        '/test_topic': ('test_msgs/msg/BasicTypes', 3),
        '/array_topic': ('test_msgs/msg/Arrays', 4),
        '/empty': ('test_msgs/msg/Empty', 5)}
    messages = list(reader.messages())
    assert len(messages) == 12
    empties = [m.message for m in messages if m.topic == '/empty']
    assert len(empties) == 5
    # Decoded as what it is: no field but the placeholder every empty structure has.
    fields = {name for name in vars(empties[0]) if not name.startswith('__')}
    assert fields <= {'structure_needs_at_least_one_member'}
    assert [m.message.int32_value for m in messages if m.topic == '/test_topic'] == [123] * 3
    assert len(list(read_messages(bag, topics=['/empty']))) == 5


def _wrong_format_bag(tmp_path, name, in_channels=True, in_metadata=True):
    """Make rosbag2's wrong_rmw_test bag from cdr_test: its topics in 'wrong_format'."""
    bag = tmp_path / name
    bag.mkdir()
    _copy_mcap(SAMPLES / 'cdr_test' / 'cdr_test_0.mcap', bag / (name + '_0.mcap'),
               encoding='wrong_format' if in_channels else None)
    info = _load_metadata(SAMPLES / 'cdr_test' / 'metadata.yaml')
    info.update(version=6, relative_file_paths=[name + '_0.mcap'])
    info['files'][0]['path'] = name + '_0.mcap'
    for topic in info['topics_with_message_count']:
        topic['topic_metadata'].pop('type_description_hash')
        if in_metadata:
            topic['topic_metadata']['serialization_format'] = 'wrong_format'
    _save_metadata(bag, info)
    return bag


@pytest.mark.parametrize('where', ['both', 'channels', 'metadata'])
def test_refuses_a_serialization_format_other_than_cdr(tmp_path, where):
    bag = _wrong_format_bag(tmp_path, 'wrong_rmw_test', in_channels=where != 'metadata',
                            in_metadata=where != 'channels')
    reader = BagReader(bag)
    assert reader.metadata['version'] == 6
    topics = reader.topics()
    assert {t.serialization_format for t in topics.values()} == {'wrong_format'}
    assert {n: t.message_count for n, t in topics.items()} == {
        '/test_topic': 3, '/array_topic': 4}
    # The bytes are what they are; decoding them as CDR would be a lie.
    assert len(list(reader.raw_messages())) == 7
    with pytest.raises(BagError, match="serialized as 'wrong_format', not 'cdr'"):
        list(reader.messages())
    with pytest.raises(BagError, match='/test_topic .*wrong_format'):
        list(BagReader(bag).messages(['/test_topic']))
    if where != 'metadata':  # a bare file says it in its channels
        with pytest.raises(BagError, match='wrong_format'):
            list(read_messages(bag / 'wrong_rmw_test_0.mcap'))


def test_analyze_refuses_a_bag_not_in_cdr_in_one_line(tmp_path, capsys):
    from wmr_backstepping.tools import analyze

    source = _write_bag(tmp_path / 'run', 50)
    bag = tmp_path / 'not_cdr'
    bag.mkdir()
    _copy_mcap(source / 'run_0.mcap', bag / 'not_cdr_0.mcap', encoding='cdr2')
    assert analyze.main([str(bag), '--out', str(tmp_path / 'out')]) == 2
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1, captured.err
    assert lines[0].startswith('analyze: error: ') and "'cdr2'" in lines[0] and \
        '/odom' in lines[0]
    assert 'Traceback' not in captured.out + captured.err


@pytest.mark.parametrize('version', [4, 5, 6])
def test_reads_metadata_yaml_of_storage_versions_4_to_6(tmp_path, version):
    # Older rosbag2 releases: version 4 (Foxy: QoS as a YAML string, relative file names,
    # no files list), 5 (Galactic: files), 6 (Humble: custom_data); keys in the order
    # and spelling of rosbag2's own files of each version.
    bag = tmp_path / 'v{}'.format(version)
    shutil.copytree(SAMPLES / 'cdr_test', bag)
    info = _load_metadata(SAMPLES / 'cdr_test' / 'metadata.yaml')
    info['version'] = version
    for topic in info['topics_with_message_count']:
        topic['topic_metadata'].pop('type_description_hash')
    if version < 6:
        info.pop('custom_data')
    if version < 5:
        info.pop('files')
    _save_metadata(bag, info)
    reader = BagReader(bag)
    assert reader.metadata['version'] == version
    assert [p.name for p in reader.files] == ['cdr_test_0.mcap']
    assert {n: t.message_count for n, t in reader.topics().items()} == {
        '/test_topic': 3, '/array_topic': 4}
    assert reader.topics()['/array_topic'].offered_qos_profiles[0]['depth'] == 4
    assert len(list(reader.messages())) == 7


def test_reads_a_split_bag_in_the_order_its_metadata_lists(tmp_path):
    # A split bag with its metadata.yaml (version 4, as rosbag2's wbag): the files it
    # lists are read, in log-time order across them; one it does not list is not.
    bag = tmp_path / 'split'
    shutil.copytree(SAMPLES / 'multiple_files', bag)
    names = ['multiple_files_0.mcap', 'multiple_files_1.mcap']
    _save_metadata(bag, {
        'version': 4, 'storage_identifier': 'mcap', 'relative_file_paths': names,
        'duration': {'nanoseconds': 0}, 'starting_time': {'nanoseconds_since_epoch': 0},
        'message_count': 2648, 'topics_with_message_count': [{'topic_metadata': {
            'name': '/chatter', 'type': 'std_msgs/msg/String', 'serialization_format': 'cdr',
            'offered_qos_profiles': ''}, 'message_count': 2648}],
        'compression_format': '', 'compression_mode': ''})
    reader = BagReader(bag)
    assert [p.name for p in reader.files] == names
    assert reader.message_count == 1324 + 1324
    messages = list(reader.messages())
    assert len(messages) == 2648 and _in_log_time_order(messages)

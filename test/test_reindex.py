"""
bag_reindex: a killed recording repaired in place, readable by rosbags again.

A SIGKILLed recorder leaves its MCAP file cut wherever the last write stopped (no
summary, no footer, maybe half a chunk) and no ``metadata.yaml``. The tests make such
files from complete bags by cutting them, which is what the kill does to the file.
"""

from pathlib import Path
import shutil

from mcap.reader import make_reader
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from std_msgs.msg import String

from wmr_backstepping.bag import BagReader, BagWriter
from wmr_backstepping.tools import reindex

SAMPLES = Path(__file__).parent / 'data' / 'rosbag2_samples'

N = 400


def _odometry(i):
    msg = Odometry()
    msg.header.frame_id = 'odom{:05d}'.format(i)  # unique: marks where it is in the file
    msg.pose.pose.position.x = float(i)
    return msg


def _write_bag(path, compression='none'):
    """Write odometry (N) and string (N / 4) messages over many small chunks."""
    with BagWriter(path, chunk_size=4096, compression=compression) as bag:
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry', [{'reliability': 'reliable'}])
        bag.add_topic('/chatter', 'std_msgs/msg/String', [{'durability': 'transient_local'}])
        bag.add_topic('/silent', 'std_msgs/msg/String')  # a topic without messages
        for i in range(N):
            bag.write('/odom', serialize_message(_odometry(i)), 1000 + 10 * i, 900 + 10 * i, i)
            if i % 4 == 0:
                bag.write('/chatter', serialize_message(String(data='hello {}'.format(i))),
                          1005 + 10 * i)
    return path


def _kill(bag, name, fraction):
    """Copy a bag as a SIGKILL leaves it: the file cut at `fraction`, no metadata.yaml."""
    data = (bag / (bag.name + '_0.mcap')).read_bytes()
    killed = bag.parent / name
    killed.mkdir()
    cut = int(len(data) * fraction)
    (killed / (name + '_0.mcap')).write_bytes(data[:cut])
    return killed, data, cut


def _metadata(path):
    """Return ``rosbag2_bagfile_information`` of a metadata.yaml."""
    return BagReader(Path(path).parent, tolerant=True).metadata


def _rosbags_messages(bag):
    with AnyReader([Path(bag)]) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def _mcap_rows(path):
    with open(path, 'rb') as handle:
        return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _, c, m in make_reader(handle).iter_messages(log_time_order=False)]


def test_reindex_repairs_a_killed_recording(tmp_path, capsys):
    full = _write_bag(tmp_path / 'full')
    killed, data, cut = _kill(full, 'killed', 0.55)
    original = _mcap_rows(full / 'full_0.mcap')
    # A message is complete when its whole record, whose data comes last, is on disk.
    odom_complete = [i for i in range(N) if data.find(serialize_message(_odometry(i))) +
                     len(serialize_message(_odometry(i))) <= cut]
    assert 100 < len(odom_complete) < N - 100
    assert odom_complete == list(range(len(odom_complete)))
    complete = [row for row in original if data.find(row[4]) + len(row[4]) <= cut]
    # What the kill leaves is unreadable for rosbags (no metadata.yaml, no summary).
    with pytest.raises(Exception):
        _rosbags_messages(killed)
    assert reindex.main([str(killed)]) == 0
    out = capsys.readouterr().out
    assert 'killed_0.mcap: {} messages: rewritten'.format(len(complete)) in out
    assert 'without a complete footer' in out
    assert (killed / 'metadata.yaml').is_file()
    assert not list(killed.glob('*.tmp'))
    rows = _rosbags_messages(killed)
    assert len(rows) == len(complete)
    assert [(topic, t, d) for topic, t, _, _, d in complete] == rows
    # Every field kept: publish times, sequence numbers; the file has its summary.
    assert _mcap_rows(killed / 'killed_0.mcap') == complete
    with open(killed / 'killed_0.mcap', 'rb') as handle:
        summary = make_reader(handle).get_summary()
    assert summary.statistics.message_count == len(complete)
    # The package's reader reads it strictly now, and decodes it.
    reader = BagReader(killed)
    assert reader.damage == []
    xs = [m.message.pose.pose.position.x for m in reader.messages(['/odom'])]
    assert xs == [float(i) for i in odom_complete]
    topics = reader.topics()
    assert list(topics) == ['/odom', '/chatter', '/silent']
    assert topics['/chatter'].offered_qos_profiles[0]['durability'] == 'transient_local'
    # metadata.yaml as rosbag2 writes it, counting what the repaired file holds.
    info = _metadata(killed / 'metadata.yaml')
    reference = _metadata(full / 'metadata.yaml')
    assert set(info) == set(reference) and info['version'] == 9
    assert info['message_count'] == len(complete)
    assert info['relative_file_paths'] == ['killed_0.mcap']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts == {'/odom': len(odom_complete),
                      '/chatter': sum(1 for row in complete if row[0] == '/chatter'),
                      '/silent': 0}
    assert [t['topic_metadata'] for t in info['topics_with_message_count']] == \
        [t['topic_metadata'] for t in reference['topics_with_message_count']]
    assert info['starting_time']['nanoseconds_since_epoch'] == 1000
    assert info['duration']['nanoseconds'] == max(row[1] for row in complete) - 1000


def test_reindex_of_zstd_recordings_cut_early_and_late(tmp_path):
    full = _write_bag(tmp_path / 'full', compression='zstd')
    tolerant_counts = []
    for name, fraction in (('early', 0.02), ('late', 0.4)):
        killed, _, _ = _kill(full, name, fraction)
        expected = BagReader(killed, tolerant=True).message_count
        tolerant_counts.append(expected)
        assert reindex.main([str(killed)]) == 0
        assert len(_rosbags_messages(killed)) == expected
        xs = [m.message.pose.pose.position.x for m in BagReader(killed).messages(['/odom'])]
        assert xs == [float(i) for i in range(len(xs))]
        with open(killed / (name + '_0.mcap'), 'rb') as handle:
            assert {c.compression for c in make_reader(handle).get_summary().chunk_indexes} \
                <= {'zstd'}
    assert tolerant_counts[0] == 0 < tolerant_counts[1] < N + N // 4


def test_reindex_leaves_a_complete_bag_as_it_is(tmp_path, capsys):
    bag = _write_bag(tmp_path / 'good')
    mcap = (bag / 'good_0.mcap').read_bytes()
    metadata = (bag / 'metadata.yaml').read_text()
    assert reindex.main([str(bag)]) == 0
    assert 'complete, left as it is' in capsys.readouterr().out
    assert (bag / 'good_0.mcap').read_bytes() == mcap
    # The same implementation writes metadata.yaml: the very same text.
    assert (bag / 'metadata.yaml').read_text() == metadata
    # rosbag2's own bags: untouched storage, metadata.yaml brought to version 9.
    sample = tmp_path / 'cdr_test'
    shutil.copytree(SAMPLES / 'cdr_test', sample)
    before = _rosbags_messages(sample)
    assert reindex.main([str(sample)]) == 0
    assert (sample / 'cdr_test_0.mcap').read_bytes() == \
        (SAMPLES / 'cdr_test' / 'cdr_test_0.mcap').read_bytes()
    assert _rosbags_messages(sample) == before
    info = _metadata(sample / 'metadata.yaml')
    old = _metadata(SAMPLES / 'cdr_test' / 'metadata.yaml')
    assert info['version'] == 9
    for key in ('message_count', 'duration', 'starting_time', 'relative_file_paths',
                'files'):
        assert info[key] == old[key], key
    assert sorted((t['topic_metadata']['name'], t['topic_metadata']['type'], t['message_count'])
                  for t in info['topics_with_message_count']) == \
        sorted((t['topic_metadata']['name'], t['topic_metadata']['type'], t['message_count'])
               for t in old['topics_with_message_count'])


def test_reindex_writes_the_metadata_of_a_split_bag(tmp_path):
    # rosbag2's own reindex test bag: three files, no metadata.yaml.
    bag = tmp_path / 'multiple_files'
    shutil.copytree(SAMPLES / 'multiple_files', bag)
    with pytest.raises(Exception):
        _rosbags_messages(bag)
    assert reindex.main([str(bag)]) == 0
    info = _metadata(bag / 'metadata.yaml')
    assert info['relative_file_paths'] == [
        'multiple_files_0.mcap', 'multiple_files_1.mcap', 'multiple_files_2.mcap']
    assert [f['message_count'] for f in info['files']] == [1324, 1324, 529]
    assert info['message_count'] == 3177
    assert info['starting_time']['nanoseconds_since_epoch'] == 1616653333034080451
    assert info['duration']['nanoseconds'] == 1616653339386193357 - 1616653333034080451
    rows = _rosbags_messages(bag)
    assert len(rows) == 3177 and {topic for topic, _, _ in rows} == {'/chatter'}
    for name in info['relative_file_paths']:
        assert (bag / name).read_bytes() == (SAMPLES / 'multiple_files' / name).read_bytes()


def test_reindex_refuses_what_it_cannot_repair(tmp_path, capsys):
    def refused(path, status):
        assert reindex.main([str(path)]) == status
        lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith('bag_reindex: error: '), lines
        return lines[0]

    assert 'no bag folder' in refused(tmp_path / 'nothing_here', 2)
    (tmp_path / 'empty').mkdir()
    assert 'no .mcap file' in refused(tmp_path / 'empty', 2)
    single = _write_bag(tmp_path / 'single')
    assert 'no bag folder' in refused(single / 'single_0.mcap', 2)
    # Not an MCAP file: left as it is.
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk_0.mcap').write_bytes(b'not an mcap file at all' * 10)
    refused(junk, 1)
    assert (junk / 'junk_0.mcap').read_bytes() == b'not an mcap file at all' * 10
    assert not (junk / 'metadata.yaml').exists()
    # Damaged content (not a cut): a re-index would drop the good chunks after it.
    bad = _write_bag(tmp_path / 'bad')
    (bad / 'metadata.yaml').unlink()
    path = bad / 'bad_0.mcap'
    data = bytearray(path.read_bytes()[:-2000])  # no footer, and a chunk corrupted
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(b ^ 0xFF for b in data[middle:middle + 64])
    path.write_bytes(bytes(data))
    line = refused(bad, 1)
    assert 'bad_0.mcap' in line and 'damaged' in line and 'nothing was changed' in line
    assert path.read_bytes() == bytes(data) and not (bad / 'metadata.yaml').exists()

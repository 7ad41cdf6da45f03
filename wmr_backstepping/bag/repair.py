"""
Repair a bag whose recording was killed: what ``ros2 bag reindex`` gives rosbag2 users.

A recorder killed with SIGKILL (or by a crash or a power cut) leaves MCAP files without
their summary and footer, perhaps with the chunk it was writing cut short, and no
``metadata.yaml``: only a tolerant reader (``BagReader(path, tolerant=True)``) can read
them; ``rosbags``, ``ros2 bag`` and Foxglove need the summary or ``metadata.yaml``.
:func:`reindex_bag` rewrites each such file with its summary, indexes and footer, keeping
every complete message (those of a cut chunk too) and its schemas, channels, metadata and
attachments, and dropping only the cut tail, then writes ``metadata.yaml`` as rosbag2
Jazzy does (version 9, :func:`wmr_backstepping.bag.writer.bag_metadata`). Complete files
are left byte for byte as they are. A file is rewritten into a temporary file that then
replaces it, so an interrupted repair leaves the bag as it was.

A file with damaged content (a CRC mismatch, a corrupt record) is not a cut recording:
dropping everything after the damage would lose good data, so such a bag is refused with
the damage named and nothing is changed.
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Tuple, Union

import yaml

from .reader import _FileScan, _natural_key, _parse_qos, _scan_records, _summary_of
from .schema import BagError
from .writer import (
    add_rosbag2_record, bag_metadata, default_ros_distro, FileMetadata, open_mcap_writer,
    TopicMetadata, write_metadata_yaml)

#: Suffix of the file a damaged one is rewritten into before it replaces it.
TEMPORARY_SUFFIX = '.reindex.tmp'


class UnrepairableBagError(BagError):
    """The bag is damaged in a way a re-index cannot repair (not a cut recording)."""


@dataclass
class _TopicStats:
    """One topic as seen in one file."""

    type_name: str
    serialization_format: str
    offered_qos_profiles: Tuple[Dict[str, Any], ...]
    type_hash: str
    count: int = 0


@dataclass
class FileReport:
    """
    What the re-index found in one storage file.

    :param name: file name
    :param message_count: messages it holds (after the repair)
    :param rewritten: True when the file was rewritten (it had no valid summary)
    :param damage: what was wrong with it, None for a complete file
    :param first_log_ns: its smallest log time [ns], None without messages
    :param last_log_ns: its largest log time [ns], None without messages
    :param topics: topic name -> what the file holds of it
    """

    name: str
    message_count: int
    rewritten: bool
    damage: Optional[str] = None
    first_log_ns: Optional[int] = None
    last_log_ns: Optional[int] = None
    topics: Dict[str, _TopicStats] = field(default_factory=dict)


@dataclass
class ReindexReport:
    """
    The outcome of :func:`reindex_bag`.

    :param path: the bag folder
    :param files: one report per storage file, in split order
    :param metadata: the ``rosbag2_bagfile_information`` written to ``metadata.yaml``
    """

    path: Path
    files: List[FileReport]
    metadata: Dict[str, Any]

    @property
    def message_count(self) -> int:
        """Return the number of messages in the repaired bag."""
        return sum(item.message_count for item in self.files)


def bag_files(folder: Union[str, Path]) -> List[Path]:
    """
    List a bag folder's MCAP storage files in split order, whatever ``metadata.yaml`` says.

    :param folder: the bag folder
    :returns: the ``.mcap`` files
    :raises BagError: not a folder, no ``.mcap`` file, or file-compressed (``.mcap.zstd``)
        files, which are not re-indexed
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise BagError('no bag folder at {}'.format(folder))
    compressed = sorted(p.name for p in folder.iterdir() if p.name.endswith('.mcap.zstd'))
    if compressed:
        raise BagError('{} holds file-compressed storage ({}): not re-indexed'.format(
            folder, ', '.join(compressed)))
    files = sorted((p for p in folder.iterdir() if p.is_file() and p.name.endswith('.mcap')),
                   key=_natural_key)
    if not files:
        raise BagError('no .mcap file in {}'.format(folder))
    return files


def _previous_metadata(folder: Path) -> Dict[str, Any]:
    """Return the old ``rosbag2_bagfile_information``, or {} when missing or unreadable."""
    try:
        document = yaml.safe_load((folder / 'metadata.yaml').read_text(encoding='utf-8'))
        return dict(document['rosbag2_bagfile_information'])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return {}


def _topic_stats(channel: Any, schema: Any) -> _TopicStats:
    return _TopicStats(
        type_name=schema.name if schema is not None else '',
        serialization_format=channel.message_encoding,
        offered_qos_profiles=_parse_qos(channel.metadata.get('offered_qos_profiles', '')),
        type_hash=channel.metadata.get('topic_type_hash', ''))


def _complete_file(path: Path) -> Optional[FileReport]:
    """Return the report of a file whose summary is valid, from the summary; else None."""
    summary = _summary_of(path)
    if summary is None:
        return None
    stats = summary.statistics
    report = FileReport(path.name, stats.message_count, rewritten=False)
    if stats.message_count:
        report.first_log_ns, report.last_log_ns = stats.message_start_time, \
            stats.message_end_time
    for cid, channel in summary.channels.items():
        topic = report.topics.setdefault(
            channel.topic, _topic_stats(channel, summary.schemas.get(channel.schema_id)))
        topic.count += stats.channel_message_counts.get(cid, 0)
    return report


def _scan_damaged(path: Path) -> FileReport:
    """Read a file without a valid summary up to its damage; refuse damaged content."""
    scan = _FileScan(path)
    report = FileReport(path.name, 0, rewritten=True)
    for message in _scan_records(scan, tolerant=True):
        channel = scan.channels[message.channel_id]
        topic = report.topics.get(channel.topic)
        if topic is None:
            topic = report.topics[channel.topic] = _topic_stats(
                channel, scan.schemas.get(channel.schema_id))
        topic.count += 1
        report.message_count += 1
        if report.first_log_ns is None or message.log_time < report.first_log_ns:
            report.first_log_ns = message.log_time
        if report.last_log_ns is None or message.log_time > report.last_log_ns:
            report.last_log_ns = message.log_time
    if scan.damage is not None and not scan.truncated:
        raise UnrepairableBagError('{}; not a cut recording, so nothing was changed (a '
                                   're-index would drop everything after it)'.format(
                                       scan.damage))
    if scan.header is None and path.stat().st_size > 0:
        raise UnrepairableBagError('{} is not an MCAP file; nothing was changed'.format(path))
    for channel in scan.channels.values():  # topics without a complete message stay listed
        if channel.topic not in report.topics:
            report.topics[channel.topic] = _topic_stats(
                channel, scan.schemas.get(channel.schema_id))
    report.damage = scan.damage
    return report


def _rewrite(path: Path, info: Mapping[str, Any]) -> int:
    """
    Rewrite a file with summary and footer from what a tolerant read of it keeps.

    :param path: the file
    :param info: the bag metadata for its ``rosbag2`` record
    :returns: the number of messages written
    """
    temporary = path.with_name(path.name + TEMPORARY_SUFFIX)
    scan = _FileScan(path)
    records = _scan_records(scan, tolerant=True)
    count = 0
    with open(temporary, 'wb') as stream:
        writer = None
        schema_ids: Dict[int, int] = {0: 0}
        channel_ids: Dict[int, int] = {}

        def started() -> Any:
            nonlocal writer
            if writer is None:
                header = scan.header
                options: Dict[str, str] = {}
                if header is not None:
                    options = {'profile': header.profile, 'library': header.library}
                writer = open_mcap_writer(
                    stream, 'zstd' if scan.compression == 'zstd' else 'none', **options)
            return writer

        def channel_id(old: int) -> int:
            new = channel_ids.get(old)
            if new is None:
                channel = scan.channels[old]
                schema = scan.schemas.get(channel.schema_id)
                if channel.schema_id not in schema_ids and schema is not None:
                    schema_ids[channel.schema_id] = started().register_schema(
                        name=schema.name, encoding=schema.encoding, data=schema.data)
                new = channel_ids[old] = started().register_channel(
                    topic=channel.topic, message_encoding=channel.message_encoding,
                    schema_id=schema_ids.get(channel.schema_id, 0),
                    metadata=dict(channel.metadata))
            return new

        for message in records:
            started().add_message(channel_id=channel_id(message.channel_id),
                                  log_time=message.log_time, data=message.data,
                                  publish_time=message.publish_time,
                                  sequence=message.sequence)
            count += 1
        for old in scan.channels:
            channel_id(old)
        for attachment in scan.attachments:
            started().add_attachment(
                create_time=attachment.create_time, log_time=attachment.log_time,
                name=attachment.name, media_type=attachment.media_type, data=attachment.data)
        for record in scan.metadata:
            if record.name != 'rosbag2':
                started().add_metadata(record.name, dict(record.metadata))
        add_rosbag2_record(started(), info)
        started().finish()
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(temporary, path)
    return count


def _merge_topics(files: List[FileReport]) -> List[TopicMetadata]:
    merged: Dict[str, _TopicStats] = {}
    for report in files:
        for name, stats in report.topics.items():
            known = merged.get(name)
            if known is None:
                merged[name] = _TopicStats(stats.type_name, stats.serialization_format,
                                           stats.offered_qos_profiles, stats.type_hash,
                                           stats.count)
            else:
                known.count += stats.count
    return [TopicMetadata(name, s.type_name, s.serialization_format, s.offered_qos_profiles,
                          s.type_hash, s.count) for name, s in merged.items()]


def _reports(files: List[Path]) -> Iterator[FileReport]:
    for path in files:
        report = _complete_file(path)
        yield report if report is not None else _scan_damaged(path)


def reindex_bag(path: Union[str, Path]) -> ReindexReport:
    """
    Repair a bag in place: complete every storage file and write ``metadata.yaml``.

    :param path: the bag folder
    :returns: what was found and written
    :raises BagError: not a bag folder of MCAP files
    :raises UnrepairableBagError: a file's content is damaged (nothing is changed)
    """
    folder = Path(path)
    files = bag_files(folder)
    for stale in folder.glob('*' + TEMPORARY_SUFFIX):
        stale.unlink()
    previous = _previous_metadata(folder)
    reports = list(_reports(files))  # every file checked before anything is changed
    ros_distro = previous.get('ros_distro') or default_ros_distro()
    custom_data = previous.get('custom_data') if isinstance(previous.get('custom_data'),
                                                            dict) else None
    info = bag_metadata(
        _merge_topics(reports),
        [FileMetadata(r.name, r.message_count, r.first_log_ns, r.last_log_ns)
         for r in reports], str(ros_distro), custom_data)
    for report, file_path in zip(reports, files):
        if report.rewritten:
            written = _rewrite(file_path, info)
            if written != report.message_count:  # the two reads of the file must agree
                raise BagError('{}: {} messages rewritten, {} counted'.format(
                    file_path, written, report.message_count))
    write_metadata_yaml(folder, info)
    return ReindexReport(folder, reports, info)

"""
A rosbag2-compatible MCAP bag writer that needs no ROS install.

Layout and records follow rosbag2_storage_mcap (Jazzy): ``<dir>/<dir>_0.mcap`` with
profile ``ros2``, one ``ros2msg`` schema per type, ``cdr`` channels carrying
``offered_qos_profiles`` and ``topic_type_hash``, a ``rosbag2`` metadata record with
``serialized_metadata``, and ``metadata.yaml`` (version 9) beside it, written
atomically at :meth:`BagWriter.close`. :func:`bag_metadata`, :func:`write_metadata_yaml`
and :func:`open_mcap_writer` are the one implementation of those, which
:mod:`wmr_backstepping.bag.repair` (``bag_reindex``) uses too.

Crash safety: chunks are closed when they reach the size limit *or* when the oldest
message in them is older than ``flush_period`` [s], and the file is then flushed to
the operating system, so a killed process loses at most about ``flush_period`` plus
the time to the next write or :meth:`BagWriter.flush_if_due` call.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import stat
import time
from types import MappingProxyType
from typing import Any, BinaryIO, Callable, Dict, List, Mapping, Optional, Sequence, Union

from mcap.writer import CompressionType, IndexType, Writer
import yaml

from .schema import BagError, MessageSchema, SchemaSource

#: Bag metadata version written (rosbag2 Jazzy).
METADATA_VERSION = 9

#: Chunk size of rosbag2_storage_mcap's default writer options [bytes].
DEFAULT_CHUNK_SIZE = 768 * 1024

#: Default age after which an open chunk is closed and the file flushed [s].
DEFAULT_FLUSH_PERIOD = 0.5

#: Allowed ``compression`` values.
COMPRESSIONS = ('none', 'zstd')

#: The library named in the MCAP header of the files written here.
LIBRARY = 'wmr_backstepping BagWriter (mcap-python)'

# Policy spellings of bag version 9 (rmw's *_to_str names), indexed by the rmw enum
# value that bag versions <= 8 wrote.
_POLICY_NAMES = MappingProxyType({
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown',
                   'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic',
                   'unknown', 'best_available'),
})

_DURATION_KEYS = ('deadline', 'lifespan', 'liveliness_lease_duration')

_MAX_TIME_NS = 2 ** 63 - 1


def _policy(profile: Mapping[str, Any], key: str, default: str) -> str:
    names = _POLICY_NAMES[key]
    value = profile.get(key, default)
    if hasattr(value, 'value') and not isinstance(value, (str, int)):
        value = value.value  # an enum (rclpy or rosbags)
    if isinstance(value, bool):
        raise ValueError('qos {} must be one of {} (got {!r})'.format(
            key, ', '.join(names), value))
    if isinstance(value, int):
        if 0 <= value < len(names):
            return names[value]
    elif isinstance(value, str) and value.lower() in names:
        return value.lower()
    raise ValueError('qos {} must be one of {} or 0..{} (got {!r})'.format(
        key, ', '.join(names), len(names) - 1, value))


def _duration(profile: Mapping[str, Any], key: str) -> Dict[str, int]:
    value = profile.get(key, {'sec': 0, 'nsec': 0})
    if isinstance(value, Mapping):
        sec, nsec = value.get('sec', 0), value.get('nsec', 0)
    elif isinstance(value, int) and not isinstance(value, bool):
        sec, nsec = divmod(value, 10 ** 9)
    else:
        raise ValueError('qos {} must be {{sec, nsec}} or nanoseconds (got {!r})'.format(
            key, value))
    if not (isinstance(sec, int) and isinstance(nsec, int)) or sec < 0 or \
            not 0 <= nsec < 10 ** 9:
        raise ValueError(
            'qos {} needs integer sec >= 0 and 0 <= nsec < 1e9 (got {!r})'.format(key, value))
    return {'sec': sec, 'nsec': nsec}


def normalize_qos_profile(profile: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Bring one QoS profile into the form of bag version 9.

    Policies may be given as version-9 strings (``'reliable'``) or as the rmw enum
    integers of older bags; durations as ``{sec, nsec}`` or nanoseconds. Missing keys
    take rosbag2's defaults (keep_last 10, reliable, volatile, unspecified durations).

    :param profile: the profile
    :returns: a new dict with every key rosbag2 writes, in rosbag2's order
    :raises ValueError: a value is not a known policy (message names the field)
    """
    depth = profile.get('depth', 10)
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise ValueError('qos depth must be an integer >= 0 (got {!r})'.format(depth))
    return {
        'history': _policy(profile, 'history', 'keep_last'),
        'depth': depth,
        'reliability': _policy(profile, 'reliability', 'reliable'),
        'durability': _policy(profile, 'durability', 'volatile'),
        'deadline': _duration(profile, 'deadline'),
        'lifespan': _duration(profile, 'lifespan'),
        'liveliness': _policy(profile, 'liveliness', 'system_default'),
        'liveliness_lease_duration': _duration(profile, 'liveliness_lease_duration'),
        'avoid_ros_namespace_conventions': bool(
            profile.get('avoid_ros_namespace_conventions', False)),
    }


class _RosbagDumper(yaml.SafeDumper):
    """YAML dumper laid out like yaml-cpp's output (indented lists, ``~`` for null)."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        """Indent block sequences inside mappings, as rosbag2's files do."""
        super().increase_indent(flow, False)


def _represent_null(dumper: yaml.SafeDumper, _: None) -> yaml.Node:
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


_RosbagDumper.add_representer(type(None), _represent_null)


def dump_yaml(data: Any) -> str:
    """
    Serialize data the way rosbag2's YAML looks (block style, key order kept).

    :param data: plain lists, dicts, strings and numbers
    :returns: the YAML text, without a trailing newline
    """
    text = yaml.dump(data, Dumper=_RosbagDumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=2 ** 16)
    if text.endswith('\n...\n'):
        text = text[:-len('\n...\n')]
    return text.rstrip('\n')


def serialize_qos_profiles(profiles: Sequence[Mapping[str, Any]]) -> str:
    """
    Serialize offered QoS profiles as stored in an MCAP channel's metadata.

    :param profiles: profiles (normalized by :func:`normalize_qos_profile`)
    :returns: a YAML list, ``[]`` when empty
    """
    return dump_yaml([normalize_qos_profile(p) for p in profiles])


def check_output_folder(path: Union[str, Path]) -> Path:
    """
    Check that a new bag folder can be created at ``path``.

    A folder whose write bits are all cleared, or on a read-only mount, counts as
    read-only even for root (who would otherwise write through the mode bits).

    :param path: the bag folder to create
    :returns: the absolute path
    :raises BagError: the bag exists, or the parent folder is missing or read-only
    """
    bag = Path(os.path.abspath(os.fspath(path)))
    if not bag.name:
        raise BagError('bag path {!r} has no folder name'.format(str(path)))
    if bag.exists() or bag.is_symlink():
        if not bag.is_dir() or any(bag.iterdir()):
            raise BagError('bag {} already exists; refusing to overwrite it'.format(bag))
    parent = bag.parent
    if not parent.is_dir():
        raise BagError('output folder {} does not exist'.format(parent))
    mode = parent.stat().st_mode
    read_only_mount = bool(os.statvfs(parent).f_flag & os.ST_RDONLY)
    if read_only_mount or not mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) or \
            not os.access(parent, os.W_OK | os.X_OK):
        raise BagError('output folder {} is read-only'.format(parent))
    return bag


@dataclass(frozen=True)
class TopicMetadata:
    """
    One topic as ``metadata.yaml`` lists it.

    :param name: topic name
    :param type_name: ``pkg/msg/Type``
    :param serialization_format: the messages' encoding, ``cdr``
    :param offered_qos_profiles: the publishers' QoS, version-9 dicts
    :param type_hash: ``RIHS01_...`` or empty
    :param message_count: messages on it in the whole bag
    """

    name: str
    type_name: str
    serialization_format: str
    offered_qos_profiles: Sequence[Mapping[str, Any]]
    type_hash: str
    message_count: int


@dataclass(frozen=True)
class FileMetadata:
    """
    One storage file as ``metadata.yaml`` lists it.

    :param path: file name, relative to the bag folder
    :param message_count: messages in it
    :param first_log_ns: smallest log time [ns], None without messages
    :param last_log_ns: largest log time [ns], None without messages
    """

    path: str
    message_count: int
    first_log_ns: Optional[int] = None
    last_log_ns: Optional[int] = None


def _time_span(first: Optional[int], last: Optional[int]) -> Dict[str, Dict[str, int]]:
    if first is None or last is None:
        start, duration = _MAX_TIME_NS, 0  # what rosbag2 writes for an empty bag
    else:
        start, duration = first, last - first
    return {'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': duration}}


def bag_metadata(topics: Sequence[TopicMetadata], files: Sequence[FileMetadata],
                 ros_distro: str, custom_data: Optional[Mapping[str, str]] = None
                 ) -> Dict[str, Any]:
    """
    Build a bag's ``rosbag2_bagfile_information`` as rosbag2 Jazzy writes it (version 9).

    :param topics: its topics, in the order to list them
    :param files: its storage files, in split order
    :param ros_distro: the ``ros_distro`` field
    :param custom_data: the ``custom_data`` field (``~`` when None)
    :returns: the mapping, keys in rosbag2's order
    """
    firsts = [f.first_log_ns for f in files if f.first_log_ns is not None]
    lasts = [f.last_log_ns for f in files if f.last_log_ns is not None]
    span = _time_span(min(firsts) if firsts else None, max(lasts) if lasts else None)
    listed = []
    for topic in topics:
        listed.append({
            'topic_metadata': {
                'name': topic.name,
                'type': topic.type_name,
                'serialization_format': topic.serialization_format,
                'offered_qos_profiles': [normalize_qos_profile(p)
                                         for p in topic.offered_qos_profiles],
                'type_description_hash': topic.type_hash,
            },
            'message_count': topic.message_count,
        })
    entries = []
    for item in files:
        times = _time_span(item.first_log_ns, item.last_log_ns)
        entries.append({'path': item.path, 'starting_time': times['starting_time'],
                        'duration': times['duration'], 'message_count': item.message_count})
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': span['duration'],
        'starting_time': span['starting_time'],
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': listed,
        # rosbag2-level (file/message) compression; MCAP chunk compression is not it.
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': entries,
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }


def default_ros_distro() -> str:
    """Return the ``ros_distro`` to write: ``$ROS_DISTRO``, else ``jazzy``."""
    return os.environ.get('ROS_DISTRO', 'jazzy')


def write_metadata_yaml(folder: Union[str, Path], info: Mapping[str, Any]) -> Path:
    """
    Write ``<folder>/metadata.yaml`` atomically (a temporary file, fsync, rename).

    :param folder: the bag folder
    :param info: the ``rosbag2_bagfile_information`` mapping (:func:`bag_metadata`)
    :returns: the file written
    """
    folder = Path(folder)
    text = dump_yaml({'rosbag2_bagfile_information': dict(info)}) + '\n'
    temporary = folder / 'metadata.yaml.tmp'
    with open(temporary, 'w', encoding='utf-8') as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    target = folder / 'metadata.yaml'
    os.replace(temporary, target)
    return target


def open_mcap_writer(stream: BinaryIO, compression: str = 'none',
                     chunk_size: int = DEFAULT_CHUNK_SIZE, profile: str = 'ros2',
                     library: str = LIBRARY) -> Writer:
    """
    Start an MCAP file with rosbag2_storage_mcap's options (chunks, every index, summary).

    :param stream: the open file
    :param compression: chunk compression, one of :data:`COMPRESSIONS`
    :param chunk_size: chunk size limit [bytes]
    :param profile: the header's profile
    :param library: the header's library
    :returns: the started writer
    """
    writer = Writer(
        stream, chunk_size=chunk_size,
        compression=CompressionType.ZSTD if compression == 'zstd' else CompressionType.NONE,
        index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
        use_chunking=True, use_statistics=True, use_summary_offsets=True)
    writer.start(profile=profile, library=library)
    return writer


def add_rosbag2_record(writer: Writer, info: Mapping[str, Any]) -> None:
    """
    Add the ``rosbag2`` metadata record that rosbag2_storage_mcap writes at close.

    :param writer: the MCAP writer, before ``finish()``
    :param info: the bag metadata (:func:`bag_metadata`)
    """
    writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(dict(info))})


class _Topic:
    """Book-keeping of one recorded topic."""

    def __init__(self, name: str, schema: MessageSchema, channel_id: int,
                 profiles: List[Dict[str, Any]]) -> None:
        self.name = name
        self.schema = schema
        self.channel_id = channel_id
        self.profiles = profiles
        self.count = 0


class BagWriter:
    """
    Write a rosbag2 bag (MCAP storage) from serialized CDR messages.

    :param path: bag folder to create; it must not exist (or be empty), its parent
        folder must exist and be writable
    :param compression: chunk compression, ``'none'`` (rosbag2's default) or ``'zstd'``
    :param chunk_size: chunk size limit [bytes], > 0
    :param flush_period: age of the oldest message of the open chunk at which the chunk
        is closed and the file flushed [s], > 0
    :param schema_source: where message definitions are found; the installed ones when
        None
    :param ros_distro: ``ros_distro`` written to the metadata; ``$ROS_DISTRO`` or
        ``jazzy`` when None
    :param clock: monotonic clock [s] for the flush period (tests replace it)
    :raises BagError: the bag exists or the folder cannot be written
    :raises ValueError: a bad argument (message names it and the allowed range)
    """

    def __init__(self, path: Union[str, Path], compression: str = 'none',
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_period: float = DEFAULT_FLUSH_PERIOD,
                 schema_source: Optional[SchemaSource] = None,
                 ros_distro: Optional[str] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError('compression must be one of {} (got {!r})'.format(
                ', '.join(COMPRESSIONS), compression))
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size <= 0:
            raise ValueError('chunk_size must be an integer > 0 [bytes] (got {!r})'.format(
                chunk_size))
        if not flush_period > 0:
            raise ValueError('flush_period must be > 0 [s] (got {!r})'.format(flush_period))
        self._path = check_output_folder(path)
        self._compression = compression
        self._flush_period = float(flush_period)
        self._schemas = schema_source if schema_source is not None else SchemaSource()
        self._ros_distro = ros_distro if ros_distro is not None else default_ros_distro()
        self._clock = clock
        self._file_name = self._path.name + '_0.mcap'
        self._topics: Dict[str, _Topic] = {}
        self._schema_ids: Dict[str, int] = {}
        self._count = 0
        self._first_log_ns: Optional[int] = None
        self._last_log_ns: Optional[int] = None
        self._chunk_since: Optional[float] = None
        self._closed = False
        try:
            self._path.mkdir(exist_ok=True)
            self._stream = open(self._path / self._file_name, 'xb')
        except OSError as exc:
            raise BagError('cannot create bag {}: {}'.format(
                self._path, exc.strerror or exc)) from None
        self._writer = open_mcap_writer(self._stream, compression, chunk_size)
        self._stream.flush()

    @property
    def path(self) -> Path:
        """Return the bag folder."""
        return self._path

    @property
    def mcap_path(self) -> Path:
        """Return the MCAP file being written."""
        return self._path / self._file_name

    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        return self._count

    @property
    def closed(self) -> bool:
        """Return True once :meth:`close` has run."""
        return self._closed

    def topics(self) -> Dict[str, str]:
        """Return topic name -> type name of the topics added so far."""
        return {name: topic.schema.name for name, topic in self._topics.items()}

    def has_topic(self, name: str) -> bool:
        """
        Tell whether a topic was added.

        :param name: fully qualified topic name
        :returns: True when :meth:`add_topic` accepted it
        """
        return name in self._topics

    def add_topic(self, name: str, type_name: str,
                  offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
                  schema: Optional[MessageSchema] = None) -> int:
        """
        Add a topic (an MCAP channel; its schema on first use of the type).

        :param name: fully qualified topic name, e.g. ``/odom``
        :param type_name: ``pkg/msg/Type``
        :param offered_qos_profiles: the publishers' QoS, rosbag2 version-9 dicts (or
            anything :func:`normalize_qos_profile` accepts)
        :param schema: the schema to store; looked up from the installed definitions
            when None
        :returns: the channel id
        :raises BagError: the bag is closed, or the type's definition is not installed
        :raises ValueError: a bad name, a QoS value, or the topic exists with another type
        """
        self._check_open()
        if not isinstance(name, str) or not name.startswith('/') or len(name) < 2:
            raise ValueError('topic name must be fully qualified, e.g. /odom (got {!r})'.format(
                name))
        if schema is None:
            schema = self._schemas.schema(type_name)
        existing = self._topics.get(name)
        if existing is not None:
            if existing.schema.name != schema.name:
                raise ValueError('topic {} already recorded as {} (got {})'.format(
                    name, existing.schema.name, schema.name))
            return existing.channel_id
        profiles = [normalize_qos_profile(p) for p in offered_qos_profiles]
        schema_id = self._schema_ids.get(schema.name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=schema.name, encoding=schema.encoding, data=schema.text.encode('utf-8'))
            self._schema_ids[schema.name] = schema_id
        channel_id = self._writer.register_channel(
            topic=name, message_encoding='cdr', schema_id=schema_id,
            metadata={'offered_qos_profiles': dump_yaml(profiles),
                      'topic_type_hash': schema.type_hash})
        self._topics[name] = _Topic(name, schema, channel_id, profiles)
        return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """
        Write one serialized message.

        :param topic: a topic added with :meth:`add_topic`
        :param data: the CDR bytes
        :param log_time_ns: receive time [ns]; raised to the previous one if earlier, so
            that log times never decrease
        :param publish_time_ns: source time [ns]; ``log_time_ns`` when None
        :param sequence: publisher sequence number, 0 when unknown
        :raises BagError: the bag is closed
        :raises ValueError: an unknown topic or a negative time
        """
        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise ValueError('topic {!r} was not added to the bag'.format(topic))
        if log_time_ns < 0:
            raise ValueError('log_time_ns must be >= 0 (got {})'.format(log_time_ns))
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        if publish_time_ns < 0:
            raise ValueError('publish_time_ns must be >= 0 (got {})'.format(publish_time_ns))
        log_time_ns = int(log_time_ns)
        if self._last_log_ns is not None and log_time_ns < self._last_log_ns:
            log_time_ns = self._last_log_ns
        self._writer.add_message(
            channel_id=entry.channel_id, log_time=log_time_ns, data=bytes(data),
            publish_time=int(publish_time_ns), sequence=int(sequence) & 0xFFFFFFFF)
        entry.count += 1
        self._count += 1
        if self._first_log_ns is None:
            self._first_log_ns = log_time_ns
        self._last_log_ns = log_time_ns
        if self._chunk_since is None:
            self._chunk_since = self._clock()
        self.flush_if_due()

    def flush_if_due(self) -> bool:
        """
        Close the open chunk and flush the file when its oldest message is too old.

        Call it periodically (a timer) so that a quiet period does not keep messages
        in memory.

        :returns: True when a flush happened
        """
        if self._closed or self._chunk_since is None:
            return False
        if self._clock() - self._chunk_since < self._flush_period:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the open chunk now and hand everything written to the operating system."""
        if self._closed:
            return
        self._writer.flush()
        self._chunk_since = None

    def metadata(self) -> Dict[str, Any]:
        """
        Return the bag metadata as written to ``metadata.yaml`` (version 9).

        :returns: the ``rosbag2_bagfile_information`` mapping
        """
        topics = [TopicMetadata(topic.name, topic.schema.name, 'cdr', topic.profiles,
                                topic.schema.type_hash, topic.count)
                  for topic in self._topics.values()]
        files = [FileMetadata(self._file_name, self._count, self._first_log_ns,
                              self._last_log_ns)]
        return bag_metadata(topics, files, self._ros_distro)

    def close(self) -> None:
        """Finish the MCAP file (summary, indexes) and write ``metadata.yaml`` atomically."""
        if self._closed:
            return
        self._closed = True
        info = self.metadata()
        try:
            add_rosbag2_record(self._writer, info)
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
        write_metadata_yaml(self._path, info)

    def _check_open(self) -> None:
        if self._closed:
            raise BagError('bag {} is already closed'.format(self._path))

    def __enter__(self) -> 'BagWriter':
        """Return the writer itself."""
        return self

    def __exit__(self, *exc_info: Any) -> None:
        """Close the bag, also when the block raised."""
        self.close()

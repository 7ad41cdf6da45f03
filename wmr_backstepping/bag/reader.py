"""
Read rosbag2 MCAP bags (ours or rosbag2's own) without a ROS install.

A bag is a folder (with or without ``metadata.yaml``, possibly split over several
``.mcap`` files) or a bare ``.mcap`` file. Messages come out in log-time order, decoded
with a ``rosbags`` typestore built from the ``ros2msg``/``ros2idl`` schemas stored in
the files themselves, so any type decodes, installed or not.

The files are read with the MCAP streaming reader, record by record. In the default
strict mode any damage raises :class:`BagError`; with ``tolerant=True`` (a killed
recording, a file still being written) reading stops cleanly at the first damaged or
missing record, keeps everything before it (of a chunk cut short by the end of the
file, every complete record), and :attr:`BagReader.damage` says what was found.

Only ``cdr`` messages are decoded: a topic recorded in another serialization format
(``serialization_format`` in ``metadata.yaml``, the channel's ``message_encoding``) is
refused with the format named, never decoded as CDR. An empty message type (e.g.
``test_msgs/msg/Empty``) has an empty ``ros2msg`` schema, which defines it.
"""

from dataclasses import dataclass, replace
import heapq
import io
from pathlib import Path
import re
import struct
from typing import (
    Any, BinaryIO, Callable, Dict, Iterable, Iterator, List, NamedTuple, Optional, Set,
    Tuple, Union)

from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk, StreamReader
import yaml

from .schema import BagError
from .writer import normalize_qos_profile

_MAGIC = b'\x89MCAP0\r\n'

#: The only serialization format decoded (rosbag2 with every Jazzy rmw writes it).
CDR = 'cdr'

# A chunk record's fixed fields: start and end time, uncompressed size, CRC, then the
# compression name (uint32 length) and the records (uint64 length).
_CHUNK_FIXED = struct.Struct('<QQQI')

_SPLIT_INDEX = re.compile(r'_(\d+)\.mcap(?:\.zstd)?$')

_SERVICE_EVENT = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/srv/([a-zA-Z][a-zA-Z0-9_]*)_Event$')

_SECTION_SEPARATOR = re.compile(r'^={80}$', re.MULTILINE)

# Definitions a service event refers to; rosbag2 stores only the .srv text for it.
_SERVICE_EVENT_INFO = (
    'uint8 REQUEST_SENT = 0\n'
    'uint8 REQUEST_RECEIVED = 1\n'
    'uint8 RESPONSE_SENT = 2\n'
    'uint8 RESPONSE_RECEIVED = 3\n'
    'uint8 event_type\n'
    'builtin_interfaces/Time stamp\n'
    'char[16] client_gid\n'
    'int64 sequence_number\n')
_TIME = 'int32 sec\nuint32 nanosec\n'


class BagMessage(NamedTuple):
    """One decoded message; unpacks as (topic, type_name, log_time_ns, publish_time_ns, msg)."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    message: Any


class RawMessage(NamedTuple):
    """One message as stored: CDR bytes instead of the decoded message."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    """
    A topic of the bag.

    :param name: topic name
    :param type_name: message type, ``pkg/msg/Type``
    :param message_count: messages readable on it
    :param offered_qos_profiles: publisher QoS in bag-version-9 form
    :param type_hash: ``RIHS01_...`` or empty
    :param serialization_format: ``cdr`` (another one is refused by
        :meth:`BagReader.messages`)
    """

    name: str
    type_name: str
    message_count: int
    offered_qos_profiles: Tuple[Dict[str, Any], ...]
    type_hash: str
    serialization_format: str


def _zstd_decompress(data: bytes, size: int) -> bytes:
    """Decompress zstd data with whichever zstd module is installed."""
    try:
        import zstandard
    except ImportError:
        pass
    else:
        if size > 0:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        # Size unknown (a whole compressed file): stream it, frames need no size field.
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    try:
        from compression import zstd
    except ImportError:
        try:
            from backports import zstd
        except ImportError:
            raise BagError('zstd-compressed data needs the zstandard package') from None
    return zstd.decompress(data)


def _chunk_records(chunk: Chunk) -> List[Any]:
    """Split a chunk into its records, checking its CRC."""
    if chunk.compression == 'zstd':
        chunk = replace(chunk, compression='',
                        data=_zstd_decompress(chunk.data, chunk.uncompressed_size))
    if chunk.compression == '' and len(chunk.data) != chunk.uncompressed_size:
        raise BagError('chunk holds {} bytes, its header says {}'.format(
            len(chunk.data), chunk.uncompressed_size))
    return breakup_chunk(chunk, validate_crc=True)


class _ExactReader:
    """File wrapper whose short reads raise, so that truncation is never parsed."""

    def __init__(self, handle: BinaryIO) -> None:
        self._handle = handle

    def read(self, size: int = -1) -> bytes:
        data = self._handle.read(size)
        if size is not None and size > 0 and len(data) != size:
            raise EOFError('file ends {} bytes into a {}-byte read'.format(len(data), size))
        return data

    def tell(self) -> int:
        return self._handle.tell()


def _open_data(path: Path) -> BinaryIO:
    """Open an MCAP file; a rosbag2 file-compressed ``.mcap.zstd`` is inflated in memory."""
    if path.name.endswith('.zstd'):
        raw = path.read_bytes()
        return io.BytesIO(_zstd_decompress(raw, 0))
    return open(path, 'rb')


def _has_footer(path: Path) -> bool:
    if path.name.endswith('.zstd'):
        return True
    with open(path, 'rb') as handle:
        handle.seek(0, io.SEEK_END)
        if handle.tell() < 2 * len(_MAGIC):
            return False
        handle.seek(-len(_MAGIC), io.SEEK_END)
        return handle.read(len(_MAGIC)) == _MAGIC


class _FileScan:
    """
    What streaming one file met: its header, schemas, channels, other records, damage.

    ``truncated`` tells a file that simply ends too early (a killed or unfinished
    recording) from one with damaged content; ``salvaged`` counts the messages kept
    from a chunk cut short by the end of the file.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.header: Optional[Header] = None
        self.schemas: Dict[int, Schema] = {}
        self.channels: Dict[int, Channel] = {}
        self.metadata: List[Metadata] = []
        self.attachments: List[Attachment] = []
        self.compression: Optional[str] = None  # of the first chunk
        self.damage: Optional[str] = None
        self.truncated = False
        self.salvaged = 0
        self.message_count = 0


def _complete_records(data: bytes) -> bytes:
    """Return the longest prefix of serialized records that holds only whole records."""
    end = 0
    while end + 9 <= len(data):
        length = struct.unpack_from('<Q', data, end + 1)[0]
        if end + 9 + length > len(data):
            break
        end += 9 + length
    return data[:end]


def _salvage_chunk(path: Path, position: int) -> List[Any]:
    """
    Return the whole records of a chunk that the end of the file cuts short.

    A killed process leaves the chunk it was writing incomplete, but every record in it
    before the cut is intact. Only uncompressed and zstd chunks (rosbag2's choices).

    :param path: the file
    :param position: where the cut chunk record starts
    :returns: its complete records (schemas, channels, messages), possibly none
    """
    try:
        with _open_data(path) as handle:
            handle.seek(position)
            tail = handle.read()
    except OSError:
        return []
    if len(tail) < 9 or tail[0] != Opcode.CHUNK:
        return []
    body = tail[9:]
    fixed = _CHUNK_FIXED.size
    if len(body) < fixed + 4:
        return []
    start, end, _, _ = _CHUNK_FIXED.unpack_from(body, 0)
    name_length = struct.unpack_from('<I', body, fixed)[0]
    offset = fixed + 4 + name_length
    if len(body) < offset + 8:
        return []
    compression = body[fixed + 4:offset].decode('utf-8', errors='replace')
    data = body[offset + 8:offset + 8 + struct.unpack_from('<Q', body, offset)[0]]
    if compression == 'zstd':
        try:
            import zstandard
            data = zstandard.ZstdDecompressor().decompressobj().decompress(data)
        except Exception:  # no zstandard, or not even one whole block: nothing to keep
            return []
    elif compression:
        return []
    data = _complete_records(data)
    if not data:
        return []
    try:
        return breakup_chunk(Chunk(compression='', data=data, message_end_time=end,
                                   message_start_time=start, uncompressed_crc=0,
                                   uncompressed_size=len(data)), validate_crc=False)
    except Exception:  # whatever the cut left is not parseable: keep nothing of it
        return []


def _scan_item(scan: _FileScan, item: Any) -> bool:
    """Record a schema, channel or other record; return True for a message to yield."""
    if isinstance(item, Schema):
        scan.schemas[item.id] = item
    elif isinstance(item, Channel):
        scan.channels[item.id] = item
    elif isinstance(item, Message):
        if item.channel_id not in scan.channels:
            raise BagError('message on unknown channel {}'.format(item.channel_id))
        scan.message_count += 1
        return True
    elif isinstance(item, Header):
        scan.header = item
    elif isinstance(item, Metadata):
        scan.metadata.append(item)
    elif isinstance(item, Attachment):
        scan.attachments.append(item)
    return False


def _scan_records(scan: _FileScan, tolerant: bool) -> Iterator[Message]:
    """
    Stream one file, keep its schemas and channels, yield its messages in file order.

    :param scan: where schemas, channels and damage are recorded
    :param tolerant: stop at damage (noting it in ``scan.damage``) instead of raising
    """
    path = scan.path
    try:
        handle = _open_data(path)
    except OSError as exc:
        raise BagError('cannot open {}: {}'.format(path, exc.strerror or exc)) from None
    with handle:
        wrapped = _ExactReader(handle)
        position = 0
        try:
            reader = StreamReader(wrapped, emit_chunks=True, record_size_limit=2 ** 32)
            for record in reader.records:
                position = wrapped.tell()
                if isinstance(record, Chunk):
                    if scan.compression is None:
                        scan.compression = record.compression
                    records = _chunk_records(record)
                else:
                    records = [record]
                for item in records:
                    if _scan_item(scan, item):
                        yield item
                if isinstance(record, Footer):
                    break
        except BagError as exc:
            problem = '{}: damaged after byte {}: {}'.format(path.name, position, exc)
        except Exception as exc:  # truncated or corrupt records raise many kinds of error
            if isinstance(exc, (EOFError, EndOfFile)):
                scan.truncated = True
                problem = '{}: ends after byte {} without a complete footer ' \
                          '(unfinished or killed recording)'.format(path.name, position)
            else:
                problem = '{}: damaged after byte {}: {}: {}'.format(
                    path.name, position, type(exc).__name__, exc)
        else:
            return
    if not tolerant:
        raise BagError(problem + '; open it with tolerant=True to read what precedes')
    if scan.truncated and position > 0:
        for item in _salvage_chunk(path, position):
            if isinstance(item, Message) and item.channel_id not in scan.channels:
                break
            if _scan_item(scan, item):
                scan.salvaged += 1
                yield item
        if scan.salvaged:
            problem += '; {} messages kept from its last, cut chunk'.format(scan.salvaged)
    scan.damage = problem


def service_event_definition(type_name: str, text: str) -> Optional[str]:
    """
    Turn the ``.srv`` text that rosbag2 stores for a service event into ``.msg`` form.

    rosbag2 records ``pkg/srv/Name_Event`` topics with the service's request and
    response definitions (split by ``---``) as schema; the event message itself is
    ``info`` + at most one request + at most one response.

    :param type_name: schema name, ``pkg/srv/Name_Event``
    :param text: the stored schema text
    :returns: a ``ros2msg`` text defining the event and its parts, or None when the
        schema is not a service event in that form
    """
    match = _SERVICE_EVENT.match(type_name)
    if match is None:
        return None
    sections = _SECTION_SEPARATOR.split(text)
    own = sections[0]
    lines = own.split('\n')
    try:
        split_at = next(i for i, line in enumerate(lines) if line.strip() == '---')
    except StopIteration:
        return None
    package, service = match.groups()
    base = '{}/srv/{}'.format(package, service)
    parts = [
        'service_msgs/msg/ServiceEventInfo info\n'
        '{0}_Request[<=1] request\n{0}_Response[<=1] response\n'.format(base),
        'MSG: {}_Request\n{}\n'.format(base, '\n'.join(lines[:split_at])),
        'MSG: {}_Response\n{}\n'.format(base, '\n'.join(lines[split_at + 1:])),
    ]
    rest = ''.join(sections[1:])
    if 'MSG: service_msgs/' not in rest:
        parts.append('MSG: service_msgs/msg/ServiceEventInfo\n' + _SERVICE_EVENT_INFO)
    if 'MSG: builtin_interfaces/Time\n' not in rest and \
            'MSG: builtin_interfaces/msg/Time\n' not in rest:
        parts.append('MSG: builtin_interfaces/msg/Time\n' + _TIME)
    parts.extend(section.lstrip('\n') for section in sections[1:])
    return ('\n' + '=' * 80 + '\n').join(parts)


def _parse_qos(text: str) -> Tuple[Dict[str, Any], ...]:
    """Parse a channel's ``offered_qos_profiles`` into version-9 dicts (best effort)."""
    if not text:
        return ()
    try:
        items = yaml.safe_load(text)
        return tuple(normalize_qos_profile(item) for item in items or [])
    except (yaml.YAMLError, TypeError, ValueError, AttributeError):
        return ()


def _natural_key(path: Path) -> Tuple[int, str]:
    match = _SPLIT_INDEX.search(path.name)
    return (int(match.group(1)) if match else -1, path.name)


def _summary_of(path: Path) -> Any:
    """Return a complete file's MCAP summary (with statistics and channels), else None."""
    if path.name.endswith('.zstd') or not _has_footer(path):
        return None
    try:
        with open(path, 'rb') as handle:
            summary = make_reader(handle).get_summary()
    except Exception:  # a footer that does not lead to a valid summary: scan instead
        return None
    if summary is None or summary.statistics is None or not summary.channels:
        return None
    return summary


class BagReader:
    """
    Open a bag folder or a bare ``.mcap`` file for reading.

    :param path: bag folder (``metadata.yaml`` optional) or ``.mcap`` file
    :param tolerant: read a damaged or unfinished bag up to the damage instead of raising
    :raises BagError: the path is not a readable bag (strict mode also: a damaged file)
    """

    def __init__(self, path: Union[str, Path], tolerant: bool = False) -> None:
        self._path = Path(path)
        self._tolerant = tolerant
        self._metadata: Optional[Dict[str, Any]] = None
        self._damage: Dict[str, str] = {}
        self._typestore: Any = None
        self._undecodable: Dict[str, str] = {}
        self._registered: Set[Tuple[str, str, bytes]] = set()
        self._aliases: Dict[str, str] = {}
        self._files = self._find_files()

    def _find_files(self) -> List[Path]:
        path = self._path
        if path.is_file():
            return [path]
        if not path.is_dir():
            raise BagError('no bag at {}'.format(path))
        meta_path = path / 'metadata.yaml'
        if meta_path.is_file():
            try:
                document = yaml.safe_load(meta_path.read_text(encoding='utf-8'))
                self._metadata = dict(document['rosbag2_bagfile_information'])
                storage = self._metadata.get('storage_identifier', 'mcap')
                if storage != 'mcap':
                    raise BagError('bag {} uses storage {!r}; only mcap is read'.format(
                        path, storage))
                names = [Path(str(name)).name
                         for name in self._metadata.get('relative_file_paths', [])]
            except BagError:
                raise
            except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
                if not self._tolerant:
                    raise BagError('unreadable {}: {}'.format(meta_path, exc)) from None
                self._damage['metadata.yaml'] = 'metadata.yaml unreadable: {}'.format(exc)
                self._metadata = None
            else:
                files = []
                for name in names:
                    candidate = path / name
                    if candidate.is_file():
                        files.append(candidate)
                    elif self._tolerant:
                        self._damage[name] = '{}: listed in metadata.yaml but missing'.format(
                            name)
                    else:
                        raise BagError('{} lists {} but the file is missing'.format(
                            meta_path, name))
                if files or names:
                    return files
        files = sorted((p for p in path.iterdir()
                        if p.is_file() and (p.name.endswith('.mcap') or
                                            p.name.endswith('.mcap.zstd'))),
                       key=_natural_key)
        if not files:
            raise BagError('no .mcap file in {}'.format(path))
        return files

    @property
    def path(self) -> Path:
        """Return the bag path as given."""
        return self._path

    @property
    def files(self) -> List[Path]:
        """Return the storage files, in split order."""
        return list(self._files)

    @property
    def metadata(self) -> Optional[Dict[str, Any]]:
        """Return ``rosbag2_bagfile_information`` from metadata.yaml, or None without one."""
        return None if self._metadata is None else dict(self._metadata)

    @property
    def tolerant(self) -> bool:
        """Return True when damage stops reading instead of raising."""
        return self._tolerant

    @property
    def damage(self) -> List[str]:
        """Return the problems found so far (tolerant mode), one line each."""
        return list(self._damage.values())

    def _scan_files(self) -> Iterator[Tuple[_FileScan, Iterator[Message]]]:
        for path in self._files:
            scan = _FileScan(path)
            yield scan, _scan_records(scan, self._tolerant)

    def _note(self, scan: _FileScan) -> None:
        if scan.damage is not None:
            self._damage[scan.path.name] = scan.damage

    def topics(self) -> Dict[str, TopicInfo]:
        """
        List the topics with their types, QoS and readable message counts.

        :returns: topic name -> info, in order of first appearance
        """
        counts: Dict[str, int] = {}
        channels: Dict[str, Tuple[Channel, Optional[Schema]]] = {}
        for path in self._files:
            summary = self._summary(path)
            if summary is not None:
                file_channels = summary.channels
                file_schemas = summary.schemas
                file_counts = {cid: summary.statistics.channel_message_counts.get(cid, 0)
                               for cid in file_channels}
            else:
                scan = _FileScan(path)
                file_counts = {}
                for message in _scan_records(scan, self._tolerant):
                    file_counts[message.channel_id] = file_counts.get(message.channel_id, 0) + 1
                self._note(scan)
                file_channels, file_schemas = scan.channels, scan.schemas
            for cid, channel in file_channels.items():
                if channel.topic not in channels:
                    channels[channel.topic] = (channel, file_schemas.get(channel.schema_id))
                counts[channel.topic] = counts.get(channel.topic, 0) + file_counts.get(cid, 0)
        result = {}
        for topic, (channel, schema) in channels.items():
            result[topic] = TopicInfo(
                name=topic, type_name=schema.name if schema is not None else '',
                message_count=counts[topic],
                offered_qos_profiles=_parse_qos(channel.metadata.get('offered_qos_profiles', '')),
                type_hash=channel.metadata.get('topic_type_hash', ''),
                serialization_format=self._format(topic, channel.message_encoding))
        return result

    def _listed_formats(self) -> Dict[str, str]:
        """Return topic -> ``serialization_format`` as ``metadata.yaml`` lists them."""
        formats: Dict[str, str] = {}
        entries = (self._metadata or {}).get('topics_with_message_count') or []
        for entry in entries if isinstance(entries, list) else []:
            try:
                topic = entry['topic_metadata']
                formats[str(topic['name'])] = str(topic.get('serialization_format') or CDR)
            except (KeyError, TypeError, AttributeError):
                continue
        return formats

    def _format(self, topic: str, message_encoding: str) -> str:
        """Return a topic's serialization format: a non-cdr one wherever it is stated."""
        listed = self._listed_formats().get(topic, CDR)
        if listed != CDR:
            return listed
        return message_encoding or CDR

    def _summary(self, path: Path) -> Any:
        """Return a complete file's MCAP summary (with statistics), else None."""
        return _summary_of(path)

    @property
    def message_count(self) -> int:
        """Return the number of readable messages."""
        return sum(info.message_count for info in self.topics().values())

    def raw_messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[RawMessage]:
        """
        Iterate the stored messages in log-time order (file order among equal times).

        :param topics: only these topic names; all when None
        :returns: an iterator of :class:`RawMessage`
        """
        for raw, _ in self._raw_items(topics):
            yield raw

    def _raw_items(self, topics: Optional[Iterable[str]]) -> Iterator[Tuple[RawMessage, str]]:
        """Iterate (message, its channel's message encoding) in log-time order."""
        wanted = None if topics is None else set(topics)
        streams = []
        for order, (scan, records) in enumerate(self._scan_files()):
            items = []
            for index, message in enumerate(records):
                channel = scan.channels[message.channel_id]
                if wanted is not None and channel.topic not in wanted:
                    continue
                schema = scan.schemas.get(channel.schema_id)
                items.append((message.log_time, order, index, RawMessage(
                    channel.topic, schema.name if schema is not None else '',
                    message.log_time, message.publish_time, message.data),
                    channel.message_encoding))
            self._note(scan)
            self._register_schemas(scan.schemas.values())
            items.sort(key=lambda item: item[:3])
            streams.append(items)
        for item in heapq.merge(*streams, key=lambda item: item[:3]):
            yield item[3], item[4]

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """
        Iterate the messages decoded, in log-time order.

        :param topics: only these topic names; all when None
        :returns: an iterator of :class:`BagMessage`
        :raises BagError: a message's type has no usable definition in the bag, or its
            topic is not serialized as ``cdr`` (the message names the format)
        """
        checked: Dict[Tuple[str, str], None] = {}
        for raw, encoding in self._raw_items(topics):
            if (raw.topic, encoding) not in checked:
                found = self._format(raw.topic, encoding)
                if found != CDR:
                    raise BagError(
                        'topic {} ({}) is serialized as {!r}, not {!r}: its messages cannot '
                        'be decoded, only {} is'.format(raw.topic, raw.type_name or 'no type',
                                                        found, CDR, CDR))
                checked[(raw.topic, encoding)] = None
            yield BagMessage(raw.topic, raw.type_name, raw.log_time_ns, raw.publish_time_ns,
                             self.decode(raw.type_name, raw.data))

    def decode(self, type_name: str, data: bytes) -> Any:
        """
        Decode CDR bytes of a type whose schema was read from this bag.

        :param type_name: ``pkg/msg/Type``
        :param data: CDR bytes
        :returns: the message, a dataclass with attribute access
        :raises BagError: no usable definition of the type
        """
        if self._typestore is None:
            for scan, records in self._scan_files():
                for _ in records:
                    pass
                self._register_schemas(scan.schemas.values())
        reason = self._undecodable.get(type_name)
        if reason is not None:
            raise BagError('cannot decode {}: {}'.format(type_name, reason))
        try:
            return self._store().deserialize_cdr(data, self._aliases.get(type_name, type_name))
        except Exception as exc:  # rosbags raises several error types
            raise BagError('cannot decode a {} message: {}'.format(type_name, exc)) from None

    def _store(self) -> Any:
        if self._typestore is None:
            from rosbags.typesys import get_typestore, Stores
            self._typestore = get_typestore(Stores.EMPTY)
        return self._typestore

    def _register_schemas(self, schemas: Iterable[Schema]) -> None:
        from rosbags.typesys import get_types_from_idl, get_types_from_msg
        store = self._store()
        parsers: Dict[str, Callable[[str, str], Any]] = {
            'ros2msg': get_types_from_msg,
            'ros2idl': lambda text, name: get_types_from_idl(text),
            'omgidl': lambda text, name: get_types_from_idl(text),
        }
        for schema in schemas:
            key = (schema.name, schema.encoding, bytes(schema.data))
            if key in self._registered:
                continue
            self._registered.add(key)
            parser = parsers.get(schema.encoding)
            # An empty ros2msg text is a definition: the message without fields (Empty).
            if parser is None or (not schema.data and schema.encoding != 'ros2msg'):
                self._undecodable[schema.name] = 'schema encoding {!r} with {} bytes'.format(
                    schema.encoding, len(schema.data))
                continue
            text = bytes(schema.data).decode('utf-8', errors='replace')
            if schema.encoding == 'ros2msg':
                text = service_event_definition(schema.name, text) or text
            try:
                types = parser(text, schema.name)
                store.register(types)
            except Exception as exc:  # a definition rosbags cannot parse or that conflicts
                self._undecodable[schema.name] = '{}: {}'.format(type(exc).__name__, exc)
            else:
                self._undecodable.pop(schema.name, None)
                # rosbags may respell a name (pkg/srv/X -> pkg/srv/msg/X); keep the mapping.
                if schema.name not in types and types:
                    self._aliases[schema.name] = next(iter(types))

    def __enter__(self) -> 'BagReader':
        """Return the reader itself (files are opened per read, nothing to release)."""
        return self

    def __exit__(self, *exc_info: Any) -> None:
        """Nothing to release; present for ``with`` use."""


def read_messages(path: Union[str, Path], topics: Optional[Iterable[str]] = None,
                  tolerant: bool = False) -> Iterator[BagMessage]:
    """
    Iterate a bag's decoded messages in log-time order (shortcut for :class:`BagReader`).

    :param path: bag folder or ``.mcap`` file
    :param topics: only these topic names; all when None
    :param tolerant: stop at damage instead of raising
    :returns: an iterator of :class:`BagMessage`
    """
    return BagReader(path, tolerant=tolerant).messages(topics)

"""
Message definitions for MCAP schemas, found on disk the way rosbag2 finds them.

rosbag2_storage_mcap stores one ``ros2msg`` schema per type: the type's own ``.msg``
text, then every type it depends on, each introduced by a line of 80 ``=`` and a
``MSG: <name>`` line, where the name is spelled as in the field that uses it
(``std_msgs/Header``; a same-package type written bare gets its package prepended).
Dependencies are visited depth first, each type's own dependencies in sorted order,
each type once. The RIHS01 type hash comes from the ``.json`` type description that
the message packages ship beside the ``.msg`` file. Nothing here imports rclpy.
"""

from dataclasses import dataclass
import importlib.util
import json
import os
from pathlib import Path
import re
import site
import sys
from typing import Dict, Iterable, List, Optional, Sequence, Set, Tuple

#: Schema encoding of ``.msg`` based definitions (MCAP well-known ros2 profile).
SCHEMA_ENCODING = 'ros2msg'

#: Line between two definitions in a ``ros2msg`` schema.
SEPARATOR = '=' * 80

# First token of each line of a .msg file, optionally with an array suffix; the same
# rule rosbag2 applies, so that the dependency set (and hence the text) is identical.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')

_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))

_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(r'^({0})/(?:({0})/)?({0})$'.format(_NAME))

# rosbag2 stops resolving after this many nested levels (a cycle guard).
_MAX_DEPTH = 50


class BagError(Exception):
    """A bag cannot be written or read; the message is one line that says why."""


class DefinitionNotFoundError(BagError):
    """The definition of a message type is not installed where it was looked for."""


@dataclass(frozen=True)
class MessageSchema:
    """
    The schema stored for one message type.

    :param name: type name, e.g. ``nav_msgs/msg/Odometry``
    :param encoding: schema encoding, ``ros2msg``
    :param text: the full definition text (own text plus dependencies)
    :param type_hash: ``RIHS01_...`` type hash, empty when no type description is shipped
    """

    name: str
    encoding: str
    text: str
    type_hash: str


def split_type_name(type_name: str) -> Tuple[str, str, str]:
    """
    Split a type name into package, interface kind and type.

    :param type_name: ``pkg/msg/Type`` or ``pkg/Type`` (kind ``msg`` implied)
    :returns: (package, kind, type)
    :raises ValueError: the name has another form
    """
    match = _TYPE_NAME.match(type_name or '')
    if match is None:
        raise ValueError(
            'type_name must look like pkg/msg/Type or pkg/Type (got {!r})'.format(type_name))
    package, kind, name = match.groups()
    return package, kind or 'msg', name


def share_search_paths() -> List[Path]:
    """
    List the ``share`` folders searched for interface files, in search order.

    ``AMENT_PREFIX_PATH`` entries first (a ROS install or a colcon workspace), then this
    interpreter's prefix (where the PyPI message wheels put their ``share``), then the
    prefixes and ``share`` folders beside every site-packages folder (user and
    ``--prefix`` installs).

    :returns: existing folders, without duplicates
    """
    candidates: List[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share')
    candidates.append(Path(sys.prefix) / 'share')
    site_dirs = list(site.getsitepackages()) if hasattr(site, 'getsitepackages') else []
    user_site = site.getusersitepackages() if hasattr(site, 'getusersitepackages') else None
    if user_site:
        site_dirs.append(user_site)
    for site_dir in site_dirs:
        path = Path(site_dir)
        candidates.append(path / 'share')
        # <prefix>/lib/pythonX.Y/site-packages -> <prefix>/share
        if len(path.parents) >= 3:
            candidates.append(path.parents[2] / 'share')
    return _existing_unique(candidates)


def _existing_unique(paths: Iterable[Path]) -> List[Path]:
    seen: Set[str] = set()
    result = []
    for path in paths:
        key = str(path)
        if key not in seen and path.is_dir():
            seen.add(key)
            result.append(path)
    return result


def _package_share_guess(package: str) -> Optional[Path]:
    """Return ``<prefix>/share`` of the prefix holding the package's Python module."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin:
        return None
    origin = Path(spec.origin)
    # <prefix>/lib/pythonX.Y/site-packages/<pkg>/__init__.py -> <prefix>
    if len(origin.parents) < 5:
        return None
    return origin.parents[4] / 'share'


class SchemaSource:
    """
    Finds interface files and builds schemas, caching what it has read.

    :param search_paths: ``share`` folders to search; :func:`share_search_paths` when None
    """

    def __init__(self, search_paths: Optional[Sequence[Path]] = None) -> None:
        self._explicit = search_paths is not None
        self._paths = [Path(p) for p in search_paths] if search_paths is not None else \
            share_search_paths()
        self._texts: Dict[str, Tuple[str, str]] = {}
        self._schemas: Dict[str, MessageSchema] = {}

    @property
    def search_paths(self) -> List[Path]:
        """Return the ``share`` folders searched, in order."""
        return list(self._paths)

    def find_file(self, type_name: str, extension: str = '.msg') -> Path:
        """
        Find an interface file of a type.

        :param type_name: ``pkg/msg/Type`` or ``pkg/Type``
        :param extension: ``.msg``, ``.json`` or ``.idl``
        :returns: the file path
        :raises DefinitionNotFoundError: no such file in any searched folder
        """
        package, kind, name = split_type_name(type_name)
        paths = list(self._paths)
        if not self._explicit:
            guess = _package_share_guess(package)
            if guess is not None and guess.is_dir() and guess not in paths:
                paths.append(guess)
        for share in paths:
            candidate = share / package / kind / (name + extension)
            if candidate.is_file():
                return candidate
        raise DefinitionNotFoundError(
            'no {} definition of {} in {} (is the {} package installed? '
            'AMENT_PREFIX_PATH={!r})'.format(
                extension, type_name, ', '.join(str(p) for p in paths) or 'no share folder',
                package, os.environ.get('AMENT_PREFIX_PATH', '')))

    def _own_text(self, type_name: str) -> Tuple[str, str]:
        """Return (package, .msg text) of one type, read once."""
        cached = self._texts.get(type_name)
        if cached is None:
            package = split_type_name(type_name)[0]
            path = self.find_file(type_name, '.msg')
            try:
                text = path.read_text(encoding='utf-8')
            except (OSError, UnicodeDecodeError) as exc:
                raise DefinitionNotFoundError(
                    'cannot read {}: {}'.format(path, exc)) from None
            cached = (package, text)
            self._texts[type_name] = cached
        return cached

    def full_text(self, type_name: str) -> str:
        """
        Build the ``ros2msg`` schema text of a type, dependencies included.

        :param type_name: ``pkg/msg/Type`` or ``pkg/Type``
        :returns: the text, byte for byte what rosbag2 stores
        :raises DefinitionNotFoundError: the type or one of its dependencies is missing
        """
        seen: Set[str] = set()

        def expand(name: str, depth: int) -> str:
            if depth <= 0:
                raise DefinitionNotFoundError(
                    'definition of {} nests deeper than {} levels'.format(type_name, _MAX_DEPTH))
            package, text = self._own_text(name)
            parts = [text]
            for dependency in sorted(parse_dependencies(text, package)):
                if dependency in seen:
                    continue
                seen.add(dependency)
                parts.append('\n{}\nMSG: {}\n'.format(SEPARATOR, dependency))
                parts.append(expand(dependency, depth - 1))
            return ''.join(parts)

        return expand(type_name, _MAX_DEPTH)

    def type_hash(self, type_name: str) -> str:
        """
        Read a type's RIHS01 hash from its shipped ``.json`` type description.

        :param type_name: ``pkg/msg/Type`` or ``pkg/Type``
        :returns: ``RIHS01_<64 hex>``, or an empty string when no description is shipped
        """
        package, kind, name = split_type_name(type_name)
        full_name = '{}/{}/{}'.format(package, kind, name)
        try:
            path = self.find_file(type_name, '.json')
            description = json.loads(path.read_text(encoding='utf-8'))
        except (DefinitionNotFoundError, OSError, ValueError):
            return ''
        for entry in description.get('type_hashes', []):
            if entry.get('type_name') == full_name:
                return str(entry.get('hash_string', ''))
        return ''

    def schema(self, type_name: str) -> MessageSchema:
        """
        Return the schema of a type (text and hash), building it once.

        :param type_name: ``pkg/msg/Type`` or ``pkg/Type``
        :returns: the schema, named in the ``pkg/msg/Type`` form
        :raises DefinitionNotFoundError: the definition is not installed
        """
        package, kind, name = split_type_name(type_name)
        full_name = '{}/{}/{}'.format(package, kind, name)
        schema = self._schemas.get(full_name)
        if schema is None:
            schema = MessageSchema(
                name=full_name, encoding=SCHEMA_ENCODING, text=self.full_text(full_name),
                type_hash=self.type_hash(full_name))
            self._schemas[full_name] = schema
        return schema


def parse_dependencies(text: str, package: str) -> Set[str]:
    """
    List the non-primitive field types of a ``.msg`` text, as written.

    :param text: the ``.msg`` text
    :param package: package of the type, prepended to bare same-package names
    :returns: type names such as ``std_msgs/Header`` or ``geometry_msgs/Pose``
    """
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if '/' in field_type else package + '/' + field_type)
    return found


def load_schema(type_name: str, search_paths: Optional[Sequence[Path]] = None) -> MessageSchema:
    """
    Build the schema of one type (convenience for :meth:`SchemaSource.schema`).

    :param type_name: ``pkg/msg/Type`` or ``pkg/Type``
    :param search_paths: ``share`` folders to search; the default search when None
    :returns: the schema
    :raises DefinitionNotFoundError: the definition is not installed
    """
    return SchemaSource(search_paths).schema(type_name)

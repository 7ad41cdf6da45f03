"""
rosbag2-compatible recording and reading (MCAP storage), without rclpy.

- :class:`BagWriter` writes ``<dir>/<dir>_0.mcap`` + ``metadata.yaml`` the way
  rosbag2_storage_mcap does, from serialized CDR messages;
- :class:`BagReader` reads such bags, rosbag2's own ones (split, with or without
  ``metadata.yaml``) and bare ``.mcap`` files, decoding with the schemas stored inside;
  ``tolerant=True`` reads a killed recording up to the damage;
- :class:`SchemaSource` builds the ``ros2msg`` schema texts and RIHS01 hashes from
  the installed interface files.
"""

from .reader import BagMessage, BagReader, RawMessage, read_messages, TopicInfo
from .schema import BagError, DefinitionNotFoundError, load_schema, MessageSchema, SchemaSource
from .writer import BagWriter, normalize_qos_profile

__all__ = [
    'BagError', 'BagMessage', 'BagReader', 'BagWriter', 'DefinitionNotFoundError',
    'MessageSchema', 'RawMessage', 'SchemaSource', 'TopicInfo', 'load_schema',
    'normalize_qos_profile', 'read_messages',
]

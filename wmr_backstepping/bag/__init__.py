"""
rosbag2-compatible recording and reading (MCAP storage), without rclpy.

- :class:`BagWriter` writes ``<dir>/<dir>_0.mcap`` + ``metadata.yaml`` the way
  rosbag2_storage_mcap does, from serialized CDR messages;
- :class:`BagReader` reads such bags, rosbag2's own ones (split, with or without
  ``metadata.yaml``) and bare ``.mcap`` files, decoding with the schemas stored inside;
  ``tolerant=True`` reads a killed recording up to the damage;
- :class:`SchemaSource` builds the ``ros2msg`` schema texts and RIHS01 hashes from
  the installed interface files;
- :func:`reindex_bag` repairs a killed recording in place (summary, footer,
  ``metadata.yaml``), as ``ros2 bag reindex`` does (the ``bag_reindex`` command).
"""

from .reader import BagMessage, BagReader, RawMessage, read_messages, TopicInfo
from .repair import reindex_bag, ReindexReport, UnrepairableBagError
from .schema import BagError, DefinitionNotFoundError, load_schema, MessageSchema, SchemaSource
from .writer import BagWriter, normalize_qos_profile

__all__ = [
    'BagError', 'BagMessage', 'BagReader', 'BagWriter', 'DefinitionNotFoundError',
    'MessageSchema', 'RawMessage', 'ReindexReport', 'SchemaSource', 'TopicInfo',
    'UnrepairableBagError', 'load_schema', 'normalize_qos_profile', 'read_messages',
    'reindex_bag',
]

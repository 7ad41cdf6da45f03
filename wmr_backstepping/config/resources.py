"""
Find the package's installed data (``config/``, ``launch/``) however it was installed.

One lookup serves a colcon/ament install (``share/wmr_backstepping`` found through the
ament index), a pip install into a virtual environment (``<prefix>/share/...``, no ament
prefix) and a source checkout.
"""

import os
from pathlib import Path
import sys
from typing import List

PACKAGE = 'wmr_backstepping'


def share_directories() -> List[Path]:
    """
    List the candidate share directories of the package, best first.

    :returns: existing directories that hold ``package.xml`` or ``config/``
    """
    candidates = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / PACKAGE)
    candidates.append(Path(sys.prefix) / 'share' / PACKAGE)
    # A source checkout (or an editable install): the repository root.
    candidates.append(Path(__file__).resolve().parents[2])
    found = []
    for path in candidates:
        if (path / 'config').is_dir() and path not in found:
            found.append(path)
    return found


def find_config(name: str) -> Path:
    """
    Return the path of a file in the package's ``config/``.

    :param name: file name, e.g. ``paper_circle.yaml``
    :returns: its path
    :raises FileNotFoundError: when no share directory has it
    """
    for share in share_directories():
        path = share / 'config' / name
        if path.is_file():
            return path
    searched = ', '.join(str(p / 'config') for p in share_directories()) or 'nowhere'
    raise FileNotFoundError('config file {!r} not found (searched {})'.format(name, searched))

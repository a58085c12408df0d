"""Message definitions and type hashes for a bag's schemas, as ``ros2 bag record`` writes them.

rosbag2 (``rosbag2_cpp/.../local_message_definition_source.cpp``, Jazzy) stores in each MCAP
schema the installed ``.msg`` file of the type, verbatim (comments included), followed by each
dependency not yet written, depth first in sorted order, each after a line of 80 ``=`` and a
line ``MSG: pkg/Type``. :func:`message_definition` does the same with the ``.msg`` files it
finds under the ament prefixes (``AMENT_PREFIX_PATH``, then this Python's prefix, where the
ROS wheels install them); for a type whose files are not installed it falls back to the
definition the Jazzy type store of ``rosbags`` generates (same layout, no comments).

No rclpy here: the recorder and ``bag recover`` share it.
"""

from __future__ import annotations

import functools
import os
import pathlib
import re
import sys
from typing import Any

DELIMITER = '=' * 80 + '\n'
# rosbag2's regular expressions, unchanged.
_PACKAGE_TYPENAME = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$')
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVE = {
    'bool',
    'byte',
    'char',
    'float32',
    'float64',
    'int8',
    'uint8',
    'int16',
    'uint16',
    'int32',
    'uint32',
    'int64',
    'uint64',
    'string',
}


class DefinitionNotFound(LookupError):
    """No installed ``.msg`` file for a type (or a dependency of it)."""


def _prefixes() -> list[pathlib.Path]:
    paths = [
        pathlib.Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p
    ]
    return paths + [pathlib.Path(sys.prefix)]


@functools.lru_cache(maxsize=None)
def _msg_text(msgtype: str) -> tuple[str, str]:
    """(text of the .msg file, package) of ``pkg/Type`` or ``pkg/msg/Type``."""
    m = _PACKAGE_TYPENAME.match(msgtype)
    if m is None:
        raise DefinitionNotFound(msgtype)
    package, name = m.group(1), m.group(2)
    for prefix in _prefixes():
        f = prefix / 'share' / package / 'msg' / f'{name}.msg'
        if f.is_file():
            return f.read_bytes().decode(), package
    raise DefinitionNotFound(msgtype)


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        kind = m.group(1)
        if kind in _PRIMITIVE:
            continue
        deps.add(kind if '/' in kind else f'{package}/{kind}')
    return sorted(deps)  # std::set<std::string> order


def installed_definition(msgtype: str) -> str:
    """The full definition rosbag2 writes for ``msgtype`` from the installed ``.msg`` files.

    Raises
    ------
    DefinitionNotFound
        If the file of the type or of one of its dependencies is not installed.
    """
    seen: set[str] = set()

    def append(kind: str, depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFound(f'{msgtype}: recursion too deep')
        text, package = _msg_text(kind)
        out = text
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + DELIMITER + f'MSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(msgtype, 50)


def message_definition(msgtype: str, store: Any) -> tuple[str, str]:
    """``(definition, source)`` for a schema: the installed files (``'msg files'``) as
    rosbag2 does, else the type store's generated text (``'type store'``)."""
    try:
        return installed_definition(msgtype), 'msg files'
    except (DefinitionNotFound, OSError, UnicodeDecodeError):
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        return text, 'type store'


def type_hash(msgtype: str, store: Any) -> str:
    """RIHS01 type-description hash of ``msgtype`` (Jazzy type store)."""
    return str(store.hash_rihs01(msgtype))

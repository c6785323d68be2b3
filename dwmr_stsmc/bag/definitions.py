"""Message definitions and RIHS01 type hashes for the schemas of the bags this package writes.

From rosbags' type store (ROS 2 Jazzy), or from the ``.msg`` files of an installed ROS
(``AMENT_PREFIX_PATH``, this Python's prefix) for types it lacks.
"""

from __future__ import annotations

import functools
import os
import re
import sys
from pathlib import Path
from typing import NamedTuple

from dwmr_stsmc.bag.errors import BagError


class MessageDefinition(NamedTuple):
    """A message type's ``ros2msg`` definition text (with dependencies) and RIHS01 hash."""

    msgtype: str
    text: str
    rihs01: str
    encoding: str = "ros2msg"


_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
               "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}


@functools.lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _share_dirs() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _find_msg_file(msgtype: str) -> Path | None:
    pkg, _, name = msgtype.partition("/msg/")
    for share in _share_dirs():
        candidate = share / pkg / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def _msg_dependencies(text: str, pkg: str) -> set[str]:
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        token = re.split(r"[\[<\s]", line, maxsplit=1)[0]
        if token in _PRIMITIVES or "=" in token:
            continue
        if token == "Header":
            deps.add("std_msgs/msg/Header")
        elif "/" in token:
            dpkg, dname = token.split("/")[0], token.split("/")[-1]
            deps.add(f"{dpkg}/msg/{dname}")
        else:
            deps.add(f"{pkg}/msg/{token}")
    return deps


def _register_from_share(msgtype: str) -> None:
    """Load ``msgtype`` and what it depends on from installed ``.msg`` files into the store."""
    from rosbags.typesys import get_types_from_msg

    store = _typestore()
    pending, seen, types = [msgtype], set(), {}
    while pending:
        name = pending.pop()
        if name in seen or name in store.fielddefs:
            continue
        seen.add(name)
        path = _find_msg_file(name)
        if path is None:
            where = ", ".join(map(str, _share_dirs()))
            raise BagError(f"no message definition for {name}: not in rosbags' Jazzy store "
                           f"and no {name.split('/')[-1]}.msg under {where}")
        text = path.read_text(encoding="utf-8")
        types.update(get_types_from_msg(text, name))
        pending.extend(_msg_dependencies(text, name.split("/")[0]))
    store.register(types)


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> MessageDefinition:
    """``ros2msg`` definition and RIHS01 hash of a ROS 2 type (``pkg/msg/Name``).

    Raises :class:`BagError` if neither rosbags nor the installed ROS knows the type.
    """
    from rosbags.typesys import TypesysError

    store = _typestore()
    if msgtype not in store.fielddefs:
        try:
            _register_from_share(msgtype)
        except (TypesysError, OSError) as err:
            raise BagError(f"cannot load the definition of {msgtype}: {err}") from err
    try:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        return MessageDefinition(msgtype, text, store.hash_rihs01(msgtype))
    except (TypesysError, KeyError) as err:
        raise BagError(f"cannot build the definition of {msgtype}: {err}") from err


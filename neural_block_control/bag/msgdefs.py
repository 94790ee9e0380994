"""Message definitions and type hashes for the MCAP schemas (ROS-free).

A rosbag2 MCAP file carries, per message type, a schema: encoding `ros2msg` and the
definition text with its dependencies appended after `====...` / `MSG: pkg/Name` lines (what
`ros2 bag record` writes, and what rosbags and Foxglove read back). The definitions come from
rosbags' Jazzy type store; a type it does not know is read from the `.msg` files of its
installed package (share/<pkg>/msg/<Name>.msg under the Python prefix or AMENT_PREFIX_PATH).
"""
from __future__ import annotations

import os
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

_TYPESTORE: Any = None


def typestore() -> Any:
    """rosbags' Jazzy type store (one per process), extended with any type loaded from disk."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def normalize(msgtype: str) -> str:
    """'sensor_msgs/JointState' or 'sensor_msgs/msg/JointState' -> the latter."""
    parts = msgtype.strip("/").split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return "/".join(parts)


def _share_dirs() -> list[Path]:
    prefixes = [sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    return [Path(p) / "share" for p in prefixes if p]


def _msg_file(msgtype: str) -> Path | None:
    package, kind, name = normalize(msgtype).split("/")
    for share in _share_dirs():
        candidate = share / package / kind / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def _load_from_disk(msgtype: str, depth: int = 0) -> bool:
    """Register msgtype (and what it uses) in the type store from its .msg file."""
    from rosbags.typesys import get_types_from_msg

    path = _msg_file(msgtype)
    if path is None or depth > 20:
        return False
    store = typestore()
    types = get_types_from_msg(path.read_text(), normalize(msgtype))
    store.register(types)
    for _, fields in types.values():
        for _, field in fields:
            for sub in _referenced(field):
                if sub not in store.types:
                    _load_from_disk(sub, depth + 1)
    return True


def _referenced(field: Any) -> list[str]:
    """Type names a rosbags field description refers to (nested, array or sequence)."""
    found: list[str] = []

    def walk(node: Any) -> None:
        if isinstance(node, str) and node.count("/") == 2:
            found.append(node)
        elif isinstance(node, (tuple, list)):
            for item in node:
                walk(item)

    walk(field)
    return found


@lru_cache(maxsize=None)
def definition(msgtype: str) -> tuple[str, str]:
    """(encoding, text) of the schema; ('', '') when the type cannot be found anywhere (the
    bag stays readable by tools that know the type, as with rosbag2)."""
    msgtype = normalize(msgtype)
    store = typestore()
    if msgtype not in store.types and not _load_from_disk(msgtype):
        return "", ""
    try:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
    except Exception:  # a dependency missing: load it and retry once
        for name in list(store.types.get(msgtype, ((), ()))[1]):
            for sub in _referenced(name):
                if sub not in store.types:
                    _load_from_disk(sub)
        try:
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
        except Exception:
            return "", ""
    return "ros2msg", text


@lru_cache(maxsize=None)
def type_hash(msgtype: str) -> str:
    """RIHS01 hash of the type ('' when unknown); discovery reports the same string."""
    msgtype = normalize(msgtype)
    if not definition(msgtype)[0]:
        return ""
    try:
        return str(typestore().hash_rihs01(msgtype))
    except Exception:
        return ""

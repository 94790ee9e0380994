"""QoS profiles as rosbag2 stores them (ROS-free).

rosbag2 (Jazzy, metadata version 9) keeps, per topic, the QoS profiles its publishers
*offered*, as a list of mappings with lower-case enum names and durations as {sec, nsec}:

    - history: unknown          # what discovery reports: history and depth are not
      depth: 0                  # part of the offered QoS a subscriber can see
      reliability: reliable
      durability: volatile
      deadline: {sec: 9223372036, nsec: 854775807}     # infinite (RMW_DURATION_INFINITE)
      lifespan: {sec: 9223372036, nsec: 854775807}
      liveliness: automatic
      liveliness_lease_duration: {sec: 9223372036, nsec: 854775807}
      avoid_ros_namespace_conventions: false

In metadata.yaml (version 9) that list is YAML structure; in the MCAP channel metadata
(key `offered_qos_profiles`) it is the same list serialized as one YAML string.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

import yaml

INFINITE_NS = 2**63 - 1
HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown", 5: "best_available"}
QosDict = dict[str, Any]


def duration(ns: int) -> dict[str, int]:
    """rmw_time_t as rosbag2 writes it; infinite stays {9223372036, 854775807}."""
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def duration_ns(value: Mapping[str, int]) -> int:
    return int(value["sec"]) * 1_000_000_000 + int(value["nsec"])


def _name(table: Mapping[int, str], value: Any) -> str:
    if isinstance(value, str):
        return value.lower()
    return table.get(int(value), "unknown")


def profile(*, history: Any = 3, depth: int = 0, reliability: Any = 1, durability: Any = 2,
            deadline_ns: int = INFINITE_NS, lifespan_ns: int = INFINITE_NS, liveliness: Any = 1,
            liveliness_lease_duration_ns: int = INFINITE_NS,
            avoid_ros_namespace_conventions: bool = False) -> QosDict:
    """One profile in rosbag2's v9 form; enums as rmw integers or names."""
    return {
        "history": _name(HISTORY, history),
        "depth": int(depth),
        "reliability": _name(RELIABILITY, reliability),
        "durability": _name(DURABILITY, durability),
        "deadline": duration(deadline_ns),
        "lifespan": duration(lifespan_ns),
        "liveliness": _name(LIVELINESS, liveliness),
        "liveliness_lease_duration": duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def to_yaml(profiles: Iterable[QosDict]) -> str:
    """The MCAP channel-metadata form: the list as one YAML string ('' when empty)."""
    profiles = list(profiles)
    if not profiles:
        return ""
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).strip()


# the integer codes of metadata version <= 8 (rmw enum values), for reading old bags
_V8 = {"history": HISTORY, "reliability": RELIABILITY, "durability": DURABILITY, "liveliness": LIVELINESS}


def parse(value: Any) -> list[QosDict]:
    """Profiles from metadata.yaml (a list, or the YAML string of versions <= 8) or from an
    MCAP channel's `offered_qos_profiles`; enum integers become names."""
    if value in (None, ""):
        return []
    if isinstance(value, str):
        value = yaml.safe_load(value) or []
    out = []
    for item in value:
        item = dict(item)
        for key, table in _V8.items():
            if key in item:
                item[key] = _name(table, item[key])
        out.append(item)
    return out


def reliable(profiles: Iterable[QosDict]) -> bool:
    """Whether a reliable subscription matches every publisher (none is best effort)."""
    return all(p.get("reliability") != "best_effort" for p in profiles)


def transient_local(profiles: Iterable[QosDict]) -> bool:
    profiles = list(profiles)
    return bool(profiles) and all(p.get("durability") == "transient_local" for p in profiles)

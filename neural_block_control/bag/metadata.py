"""metadata.yaml of a rosbag2 bag, version 9 (what `ros2 bag record` of Jazzy writes).

    rosbag2_bagfile_information:
      version: 9
      storage_identifier: mcap
      duration: {nanoseconds: ...}
      starting_time: {nanoseconds_since_epoch: ...}
      message_count: ...
      topics_with_message_count:
        - topic_metadata: {name, type, serialization_format, offered_qos_profiles (a list),
                           type_description_hash}
          message_count: ...
      compression_format: ''          # per-chunk MCAP compression is not rosbag2 compression
      compression_mode: ''
      relative_file_paths: [<bag>_0.mcap]
      files: [{path, starting_time, duration, message_count}]
      custom_data: {key: value}        # strings
      ros_distro: jazzy
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from neural_block_control.bag import qos as qos_

VERSION = 9
STORAGE = "mcap"
FILE_NAME = "metadata.yaml"


@dataclass
class TopicInfo:
    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0


@dataclass
class FileInfo:
    path: str
    starting_time_ns: int
    duration_ns: int
    message_count: int


def data_file_name(bag: Path | str, index: int = 0) -> str:
    """`<bagname>_<N>.mcap`: the only names `ros2 bag reindex` finds."""
    return f"{Path(bag).name}_{index}.mcap"


def document(topics: Iterable[TopicInfo], files: Iterable[FileInfo],
             custom_data: Mapping[str, str] | None = None, ros_distro: str = "jazzy") -> dict[str, Any]:
    topics, files = list(topics), list(files)
    start = min((f.starting_time_ns for f in files if f.message_count), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in files if f.message_count), default=0)
    return {"rosbag2_bagfile_information": {
        "version": VERSION,
        "storage_identifier": STORAGE,
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(t.message_count for t in topics),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type,
                                "serialization_format": t.serialization_format,
                                "offered_qos_profiles": list(t.offered_qos_profiles),
                                "type_description_hash": t.type_description_hash},
             "message_count": t.message_count}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [{"path": f.path,
                   "starting_time": {"nanoseconds_since_epoch": f.starting_time_ns},
                   "duration": {"nanoseconds": f.duration_ns},
                   "message_count": f.message_count} for f in files],
        "custom_data": {str(k): str(v) for k, v in (custom_data or {}).items()},
        "ros_distro": ros_distro,
    }}


def dumps(doc: Mapping[str, Any]) -> str:
    return yaml.safe_dump(dict(doc), sort_keys=False, default_flow_style=False, width=1000)


def inner_yaml(doc: Mapping[str, Any]) -> str:
    """The `serialized_metadata` rosbag2 stores in the MCAP 'rosbag2' metadata record."""
    return dumps(doc["rosbag2_bagfile_information"]).strip()


def write(bag: Path | str, doc: Mapping[str, Any]) -> Path:
    """Atomically (write a temporary file, rename): a reader never sees half a file."""
    path = Path(bag) / FILE_NAME
    tmp = path.with_name(FILE_NAME + ".tmp")
    tmp.write_text(dumps(doc))
    os.replace(tmp, path)
    return path


def read(bag: Path | str) -> dict[str, Any]:
    """The bag's rosbag2_bagfile_information; FileNotFoundError when there is none."""
    text = (Path(bag) / FILE_NAME).read_text()
    # libyaml's safe loader when there is one: the same document, a tenth of the time (a
    # run's metadata.yaml takes ~20 ms in pure Python, and loading a bag reads it 5 times)
    doc = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader)) or {}
    info = doc.get("rosbag2_bagfile_information")
    if not isinstance(info, dict):
        raise ValueError(f"{Path(bag) / FILE_NAME}: no rosbag2_bagfile_information")
    return info


def topics_of(info: Mapping[str, Any]) -> list[TopicInfo]:
    out = []
    for entry in info.get("topics_with_message_count", []):
        meta = entry["topic_metadata"]
        out.append(TopicInfo(name=meta["name"], type=meta["type"],
                             serialization_format=meta.get("serialization_format", "cdr"),
                             offered_qos_profiles=qos_.parse(meta.get("offered_qos_profiles")),
                             type_description_hash=meta.get("type_description_hash", ""),
                             message_count=int(entry.get("message_count", 0))))
    return out

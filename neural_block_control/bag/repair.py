"""`nbc bag repair BAG`: make a bag whose writer was killed whole again (ROS-free).

A killed writer leaves an MCAP file without summary and footer (its last chunk possibly cut
short) and no metadata.yaml. Repair reads every complete record on disk (chunks whose CRC
checks, up to the first truncated or damaged record), writes a new MCAP with the same
header, schemas, channels (their QoS metadata included), messages in the same order,
attachments and metadata, plus a summary; moves the original aside as `<file>.bak` (a hard
link, then an atomic rename of the new file over the old name) and regenerates
metadata.yaml from what the files hold (message counts, start and duration, topics with
their types, QoS and type hashes; custom_data from the old metadata.yaml or, failing that,
from the `custom_data` MCAP metadata record the recorder writes when it starts).
"""
from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from neural_block_control.bag import metadata as meta
from neural_block_control.bag import msgdefs
from neural_block_control.bag import qos as qos_
from neural_block_control.bag.reader import data_files, has_summary, iter_records

CUSTOM_DATA_RECORD = "custom_data"


@dataclass
class FileScan:
    """What one MCAP file holds."""

    path: Path
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    good_bytes: int = 0        # offset after the last complete record
    size: int = 0


@dataclass
class RepairReport:
    bag: Path
    rebuilt: list[Path] = field(default_factory=list)
    backups: list[Path] = field(default_factory=list)
    dropped_bytes: dict[str, int] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    metadata_written: bool = False
    start_ns: int = 0
    duration_ns: int = 0

    def summary(self) -> str:
        total = sum(self.counts.values())
        lines = [f"bag {self.bag}: {total} messages on {len(self.counts)} topics, "
                 f"{self.duration_ns / 1e9:.3f} s"]
        for path in self.rebuilt:
            lines.append(f"  rebuilt {path.name} ({self.dropped_bytes.get(path.name, 0)} trailing bytes "
                         "were incomplete and dropped)")
        for path in self.backups:
            lines.append(f"  original kept as {path.name}")
        if self.metadata_written:
            lines.append(f"  wrote {meta.FILE_NAME}")
        for topic, count in sorted(self.counts.items()):
            lines.append(f"  {topic}: {count}")
        return "\n".join(lines)


def scan(path: Path) -> FileScan:
    """Every complete record of one MCAP file (see reader.iter_records)."""
    result = FileScan(path, size=path.stat().st_size)
    with open(path, "rb") as stream:
        last_offset = 0
        for record, offset in iter_records(stream):
            last_offset = stream.tell()
            if isinstance(record, Header):
                result.header = record
            elif isinstance(record, Schema):
                result.schemas[record.id] = record
            elif isinstance(record, Channel):
                result.channels[record.id] = record
            elif isinstance(record, Message):
                if record.channel_id in result.channels:
                    result.messages.append(record)
            elif isinstance(record, Attachment):
                result.attachments.append(record)
            elif isinstance(record, Metadata):
                result.metadata.append(record)
        result.good_bytes = last_offset
    return result


def _backup_name(path: Path) -> Path:
    candidate = path.with_name(path.name + ".bak")
    n = 1
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.bak.{n}")
        n += 1
    return candidate


def rebuild(found: FileScan, *, compression: str = "zstd") -> Path:
    """Write the scanned content as a complete MCAP; returns the backup of the original."""
    from neural_block_control.bag.writer import COMPRESSIONS

    tmp = found.path.with_name(found.path.name + ".repair.tmp")
    with open(tmp, "wb") as stream:
        writer = Writer(stream, compression=COMPRESSIONS.get(compression, CompressionType.ZSTD))
        header = found.header
        writer.start(profile=header.profile if header else "ros2",
                     library=(header.library if header else "") + " (repaired by nbc bag repair)")
        schema_ids = {0: 0}
        for old_id in sorted(found.schemas):
            s = found.schemas[old_id]
            schema_ids[old_id] = writer.register_schema(s.name, s.encoding, s.data)
        channel_ids = {}
        for old_id in sorted(found.channels):
            c = found.channels[old_id]
            channel_ids[old_id] = writer.register_channel(c.topic, c.message_encoding,
                                                          schema_ids.get(c.schema_id, 0), dict(c.metadata))
        for m in found.messages:
            writer.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        for a in found.attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for md in found.metadata:
            if md.name != "rosbag2":
                writer.add_metadata(md.name, dict(md.metadata))
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    backup = _backup_name(found.path)
    os.link(found.path, backup)
    os.replace(tmp, found.path)
    return backup


def _topics(scans: list[FileScan], old: dict[str, meta.TopicInfo]) -> list[meta.TopicInfo]:
    """Topic list of metadata.yaml, in channel order of the first file that has each topic."""
    counts: Counter[str] = Counter()
    infos: dict[str, meta.TopicInfo] = {}
    for found in scans:
        for c in found.channels.values():
            if c.topic in infos:
                continue
            schema = found.schemas.get(c.schema_id)
            msgtype = schema.name if schema else (old[c.topic].type if c.topic in old else "")
            profiles = qos_.parse(c.metadata.get("offered_qos_profiles", ""))
            if c.topic in old and old[c.topic].offered_qos_profiles:
                profiles = old[c.topic].offered_qos_profiles
            type_hash = c.metadata.get("topic_type_hash") or (msgdefs.type_hash(msgtype) if msgtype else "")
            infos[c.topic] = meta.TopicInfo(c.topic, msgtype, c.message_encoding or "cdr", profiles, type_hash)
        for m in found.messages:
            counts[found.channels[m.channel_id].topic] += 1
    for topic, info in infos.items():
        info.message_count = counts[topic]
    return list(infos.values())


def repair(bag: Path | str, *, force: bool = False, compression: str = "zstd") -> RepairReport:
    """Repair a bag directory in place (see the module text). A file that already has its
    summary is left alone unless `force`; metadata.yaml is always regenerated."""
    bag = Path(bag)
    if bag.is_file():
        bag = bag.parent
    if not bag.is_dir():
        raise ValueError(f"bag {bag}: no such directory")
    report = RepairReport(bag)
    try:
        old_info = meta.read(bag)
    except Exception:  # none, or unreadable: rebuilt from the data
        old_info = {}
    old_topics = {t.name: t for t in meta.topics_of(old_info)} if old_info else {}
    scans: list[FileScan] = []
    try:
        files = data_files(bag)
    except FileNotFoundError:
        files = []
    if not files:
        raise ValueError(f"bag {bag}: no .mcap data file to repair")
    for path in files:
        found = scan(path)
        if force or not has_summary(path):
            report.dropped_bytes[path.name] = max(0, found.size - found.good_bytes)
            report.backups.append(rebuild(found, compression=compression))
            report.rebuilt.append(path)
        scans.append(found)
    file_infos = []
    for found in scans:
        times = [m.log_time for m in found.messages]
        start = min(times) if times else 0
        file_infos.append(meta.FileInfo(found.path.name, start, (max(times) - start) if times else 0, len(times)))
    topics = _topics(scans, old_topics)
    custom = dict(old_info.get("custom_data") or {})
    if not custom:
        for found in scans:
            for md in found.metadata:
                if md.name == CUSTOM_DATA_RECORD:
                    custom.update(md.metadata)
    doc = meta.document(topics, file_infos, custom, ros_distro=str(old_info.get("ros_distro", "jazzy")))
    if (bag / meta.FILE_NAME).exists():
        backup = _backup_name(bag / meta.FILE_NAME)
        os.replace(bag / meta.FILE_NAME, backup)
        report.backups.append(backup)
    meta.write(bag, doc)
    report.metadata_written = True
    report.counts = {t.name: t.message_count for t in topics}
    info = doc["rosbag2_bagfile_information"]
    report.start_ns = info["starting_time"]["nanoseconds_since_epoch"]
    report.duration_ns = info["duration"]["nanoseconds"]
    return report


def needs_repair(bag: Path | str) -> bool:
    bag = Path(bag)
    if not (bag / meta.FILE_NAME).is_file():
        return True
    return any(not has_summary(p) for p in data_files(bag))


def verify(bag: Path | str) -> dict[str, Any]:
    """Cross-check metadata.yaml against the data (used by tests and `nbc bag info`)."""
    info = meta.read(bag)
    counts: Counter[str] = Counter()
    for path in data_files(bag):
        with open(path, "rb") as stream:
            summary = SeekingReader(stream).get_summary()
            if summary is None or summary.statistics is None:
                raise ValueError(f"{path}: no summary")
            for cid, n in summary.statistics.channel_message_counts.items():
                counts[summary.channels[cid].topic] += n
    declared = {t.name: t.message_count for t in meta.topics_of(info)}
    return {"metadata": declared, "data": dict(counts), "consistent": declared == dict(counts)}

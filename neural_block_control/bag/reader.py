"""Reading a bag's raw messages (ROS-free), with the `mcap` library.

A bag is a rosbag2 directory (metadata.yaml + `<bag>_<N>.mcap`, ours or `ros2 bag
record`'s) or a bare `.mcap` file. A data file without summary (its writer was killed) is
read linearly up to the last complete record, so an unrepaired bag can still be looked at.
"""
from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from neural_block_control.bag import metadata as meta


@dataclass(frozen=True)
class RawMessage:
    topic: str
    msgtype: str
    log_time: int        # ns: when the recorder received it
    publish_time: int    # ns: when the publisher sent it (= log_time when unknown)
    data: bytes          # serialized CDR, as received
    sequence: int = 0


def data_files(bag: Path | str) -> list[Path]:
    """The MCAP files of a bag, in order: metadata.yaml's list when present, else every
    `*.mcap` of the directory sorted by its `_<N>` index; a `.mcap` path is itself."""
    bag = Path(bag)
    if bag.is_file():
        return [bag]
    if not bag.is_dir():
        raise FileNotFoundError(f"bag {bag}: no such directory or file")
    try:
        info = meta.read(bag)
        files = [bag / p for p in info.get("relative_file_paths", [])]
        if files and all(f.is_file() for f in files):
            return files
    except (FileNotFoundError, ValueError):
        pass
    found = sorted(bag.glob("*.mcap"), key=_file_index)
    if not found:
        raise FileNotFoundError(f"bag {bag}: no .mcap file in it")
    return found


def _file_index(path: Path) -> tuple[int, str]:
    match = re.search(r"_(\d+)\.mcap$", path.name)
    return (int(match.group(1)) if match else -1, path.name)


def has_summary(path: Path) -> bool:
    """Whether the MCAP file ends with a footer pointing at a summary (a cleanly closed file)."""
    try:
        with open(path, "rb") as stream:
            return SeekingReader(stream).get_summary() is not None
    except Exception:  # no footer, a bad one, a truncated file: not cleanly closed
        return False


def iter_records(stream: io.BufferedIOBase, *, validate_crcs: bool = True
                 ) -> Iterator[tuple[Any, int]]:
    """Every complete record of an MCAP stream, chunks broken up, in file order, with the
    offset of the record (chunk) it came from; stops quietly at a truncated or damaged record
    (what a killed writer leaves). A chunk whose CRC fails is skipped."""
    reader = StreamReader(stream, emit_chunks=True, record_size_limit=1 << 32)
    records = reader.records
    while True:
        offset = stream.tell()
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception:  # EndOfFile, struct.error, a bad record length: the end of good data
            return
        if isinstance(record, Chunk):
            try:
                inner = breakup_chunk(record, validate_crc=validate_crcs)
            except Exception:
                continue
            for item in inner:
                yield item, offset
        else:
            yield record, offset


def _linear(path: Path, topics: set[str] | None) -> Iterator[tuple[Schema | None, Channel, Message]]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as stream:
        for record, _ in iter_records(stream):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (topics is not None and channel.topic not in topics):
                    continue
                yield schemas.get(channel.schema_id), channel, record


def iter_messages(bag: Path | str, topics: Iterable[str] | None = None, *,
                  log_time_order: bool = True) -> Iterator[RawMessage]:
    """The bag's messages (optionally only some topics). log_time_order=False gives file
    order, which is faster (no merge) and, for our recorder's bags, the arrival order."""
    wanted = None if topics is None else set(topics)
    for path in data_files(bag):
        if has_summary(path):
            with open(path, "rb") as stream:
                reader = SeekingReader(stream)
                for schema, channel, msg in reader.iter_messages(
                        topics=None if wanted is None else list(wanted), log_time_order=log_time_order):
                    yield RawMessage(channel.topic, schema.name if schema else "", msg.log_time,
                                     msg.publish_time, msg.data, msg.sequence)
        else:
            items = _linear(path, wanted)
            if log_time_order:
                items = iter(sorted(items, key=lambda item: item[2].log_time))
            for schema, channel, msg in items:
                yield RawMessage(channel.topic, schema.name if schema else "", msg.log_time,
                                 msg.publish_time, msg.data, msg.sequence)


def channels(bag: Path | str) -> dict[str, tuple[str, dict[str, str]]]:
    """topic -> (type, channel metadata) from the data files (summary or linear scan)."""
    out: dict[str, tuple[str, dict[str, str]]] = {}
    for path in data_files(bag):
        with open(path, "rb") as stream:
            summary = None
            if has_summary(path):
                summary = SeekingReader(stream).get_summary()
            if summary is not None:
                for ch in summary.channels.values():
                    schema = summary.schemas.get(ch.schema_id)
                    out.setdefault(ch.topic, (schema.name if schema else "", dict(ch.metadata)))
                continue
            stream.seek(0)
            schemas: dict[int, Schema] = {}
            for record, _ in iter_records(stream):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id)
                    out.setdefault(record.topic, (schema.name if schema else "", dict(record.metadata)))
    return out


def custom_data(bag: Path | str) -> dict[str, str]:
    """metadata.yaml's custom_data (the run's description written by the recorder)."""
    bag = Path(bag)
    if bag.is_dir():
        try:
            return {str(k): str(v) for k, v in (meta.read(bag).get("custom_data") or {}).items()}
        except (FileNotFoundError, ValueError):
            pass
    return {}


def bag_name(bag: Path | str) -> str:
    bag = Path(bag)
    return bag.stem if bag.is_file() else bag.name

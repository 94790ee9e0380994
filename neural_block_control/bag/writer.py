"""Writing a rosbag2 bag: metadata version 9, MCAP storage, data file `<bag>/<bag>_0.mcap`
(ROS-free: messages arrive as serialized CDR bytes).

rosbags' Writer would name the data file `<bag>.mcap`, which `ros2 bag reindex` does not
find, and closes chunks only by size; so the MCAP is written with the `mcap` library, laid
out as rosbag2's MCAP plugin does it: profile `ros2`, one schema per type (`ros2msg`), one
channel per topic with metadata `offered_qos_profiles` (YAML string) and `topic_type_hash`,
log_time = receive time, publish_time = the publisher's send time, a `rosbag2` metadata
record (the serialized metadata.yaml) at the end.

Durability: a chunk is closed (compressed, written and flushed to the OS) when it reaches
`chunk_size` bytes or when it has been open for `chunk_time` seconds, whichever comes first,
so a writer killed with SIGKILL loses at most the last `chunk_time` seconds (plus whatever
was still queued); `nbc bag repair` then rebuilds the summary and metadata.yaml.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

from mcap.writer import CompressionType, Writer

from neural_block_control.bag import metadata as meta
from neural_block_control.bag import msgdefs
from neural_block_control.bag import qos as qos_

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
LIBRARY = "neural_block_control bag writer"


class BagWriter:
    """One bag being written. Not thread-safe: see ThreadedBagWriter."""

    def __init__(self, path: Path | str, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 chunk_time: float = 0.25, custom_data: Mapping[str, str] | None = None,
                 fsync: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f"bag {self.path} exists already; not overwriting")
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: must be one of {', '.join(COMPRESSIONS)}")
        self.path.mkdir(parents=True, exist_ok=True)
        self.file_name = meta.data_file_name(self.path)
        self.data_path = self.path / self.file_name
        self._stream = open(self.data_path, "xb")
        self._mcap = Writer(self._stream, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._mcap.start(profile="ros2", library=LIBRARY)
        self.chunk_time = float(chunk_time)
        self.fsync = fsync
        self.custom_data: dict[str, str] = {str(k): str(v) for k, v in (custom_data or {}).items()}
        if self.custom_data:  # at the start, so a repaired bag still knows what run it holds
            self._mcap.add_metadata("custom_data", self.custom_data)
        self.topics: dict[int, meta.TopicInfo] = {}
        self._by_name: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.first_ns: int | None = None
        self.last_ns = 0
        self.count = 0
        self._chunk_opened: float | None = None
        self.closed = False

    # -- topics -----------------------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, *, qos_profiles: Iterable[dict[str, Any]] = (),
                  type_hash: str = "", serialization_format: str = "cdr") -> int:
        """Register a topic; returns its channel id (one channel per topic name)."""
        if name in self._by_name:
            raise ValueError(f"topic {name} is registered already")
        msgtype = msgdefs.normalize(msgtype)
        profiles = list(qos_profiles)
        type_hash = type_hash or msgdefs.type_hash(msgtype)
        if msgtype not in self._schemas:
            encoding, text = msgdefs.definition(msgtype)
            # schema id 0 = no schema (a type whose definition is nowhere to be found)
            self._schemas[msgtype] = (self._mcap.register_schema(msgtype, encoding, text.encode())
                                      if encoding else 0)
        channel = self._mcap.register_channel(
            name, serialization_format, self._schemas[msgtype],
            {"offered_qos_profiles": qos_.to_yaml(profiles), "topic_type_hash": type_hash})
        self.topics[channel] = meta.TopicInfo(name, msgtype, serialization_format, profiles, type_hash)
        self._by_name[name] = channel
        self._sequence[channel] = 0
        return channel

    def channel(self, name: str) -> int | None:
        return self._by_name.get(name)

    def set_qos(self, channel: int, profiles: Iterable[dict[str, Any]]) -> None:
        """Publishers that appeared later: metadata.yaml gets the final list."""
        self.topics[channel].offered_qos_profiles = list(profiles)

    # -- messages ---------------------------------------------------------------------------
    def write(self, channel: int, log_time_ns: int, data: bytes, publish_time_ns: int = 0) -> None:
        self._sequence[channel] += 1
        self._mcap.add_message(channel, log_time_ns, data, publish_time_ns or log_time_ns,
                               self._sequence[channel])
        self.topics[channel].message_count += 1
        self.count += 1
        if self.first_ns is None or log_time_ns < self.first_ns:
            self.first_ns = log_time_ns
        if log_time_ns > self.last_ns:
            self.last_ns = log_time_ns
        if self._chunk_opened is None:
            self._chunk_opened = time.monotonic()

    def flush_due(self, now: float | None = None) -> bool:
        """Close the open chunk if it is older than chunk_time; True when it did."""
        if self._chunk_opened is None:
            return False
        if (now if now is not None else time.monotonic()) - self._chunk_opened < self.chunk_time:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (fsync when asked)."""
        self._mcap.flush()
        self._chunk_opened = None
        if self.fsync:
            os.fsync(self._stream.fileno())

    # -- the end ----------------------------------------------------------------------------
    def document(self) -> dict[str, Any]:
        start = self.first_ns or 0
        duration = max(0, self.last_ns - start) if self.count else 0
        files = [meta.FileInfo(self.file_name, start, duration, self.count)]
        return meta.document(self.topics.values(), files, self.custom_data)

    def close(self) -> dict[str, Any]:
        """Summary, footer, metadata.yaml; returns the metadata document."""
        if self.closed:
            return self.document()
        doc = self.document()
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": meta.inner_yaml(doc)})
        self._mcap.finish()
        self._stream.flush()
        if self.fsync:
            os.fsync(self._stream.fileno())
        self._stream.close()
        meta.write(self.path, doc)
        self.closed = True
        return doc

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


_STOP = object()
POLL = 0.02  # s between two drains of the queue


class ThreadedBagWriter:
    """A BagWriter fed from other threads through a queue: the thread that takes messages
    from DDS only enqueues (about a microsecond), compression and disk writes happen here."""

    def __init__(self, writer: BagWriter) -> None:
        self.writer = writer
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._thread.start()

    def add_topic(self, name: str, msgtype: str, **kwargs: Any) -> int:
        with self._lock:
            return self.writer.add_topic(name, msgtype, **kwargs)

    def set_qos(self, channel: int, profiles: Iterable[dict[str, Any]]) -> None:
        with self._lock:
            self.writer.set_qos(channel, profiles)

    def write(self, channel: int, log_time_ns: int, data: bytes, publish_time_ns: int = 0) -> None:
        self._queue.put((channel, log_time_ns, data, publish_time_ns))

    def write_many(self, items: list[tuple[int, int, bytes, int]]) -> None:
        """Enqueue a batch (one queue operation for many messages)."""
        if items:
            self._queue.put(items)

    @property
    def pending(self) -> int:
        return self._queue.qsize()

    def _run(self) -> None:
        # Poll every POLL seconds and drain the queue: blocking on each put would wake this
        # thread (and move the GIL) for every small batch the receiving thread enqueues.
        w, get = self.writer, self._queue.get_nowait
        poll = min(POLL, max(0.001, w.chunk_time / 4))
        try:
            while True:
                time.sleep(poll)
                stop = False
                with self._lock:
                    while True:
                        try:
                            item = get()
                        except queue.Empty:
                            break
                        if item is _STOP:
                            stop = True
                            break
                        if isinstance(item, list):
                            for channel, log_ns, data, pub_ns in item:
                                w.write(channel, log_ns, data, pub_ns)
                        else:
                            w.write(*item)
                    w.flush_due()
                if stop:
                    return
        except BaseException as error:  # reported by close(); the recorder logs it
            self.error = error

    def close(self) -> dict[str, Any]:
        """Write what is queued, then close the bag."""
        self._queue.put(_STOP)
        self._thread.join()
        with self._lock:
            doc = self.writer.close()
        if self.error is not None:
            raise RuntimeError(f"bag writer failed: {self.error!r}") from self.error
        return doc

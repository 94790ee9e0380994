"""`recorder`: records a run's topics into a rosbag2 bag (version 9, MCAP, `<bag>_0.mcap`).

    recorder --ros-args -p output:=bags/run1 [-p joints:="[shoulder, elbow]"]
             [-p topics:="[/imu:sensor_msgs/msg/Imu]"] [-p discover:=true]

What it does (parameters: params/schema.py RECORDER):
- subscribes to a topic once a publisher of it is discovered, with the QoS that matches its
  publishers: reliable with a deep history (`depth`) when every publisher is reliable, best
  effort when one is best effort (a reliable subscription would not match it);
  transient-local when all are. Publishers that appear later are added to the topic's
  offered QoS; a best-effort one turns a reliable subscription into a best-effort one.
- stores the serialized CDR bytes as received (raw subscriptions), log time = the time of
  reception (system time, or the latest /clock with use_sim_time), publish time = the
  publisher's send time, the publishers' offered QoS in metadata.yaml and in the MCAP
  channel metadata (`offered_qos_profiles`), as rosbag2 does.
- takes messages with its own wait-set loop rather than an executor: per message that costs
  about 20 us instead of the 70 us of rclpy's SingleThreadedExecutor, which could not keep up
  with a two-joint run at 1 kHz on two cores. Each batch is ordered by reception time and
  handed to a writer thread (compression, disk).
- closes a chunk at least every `chunk_time` (0.25 s) so a SIGKILL loses at most that much;
  on SIGINT/SIGTERM it takes what DDS still holds, closes the bag (summary, metadata.yaml)
  and exits, in well under 2 s; it logs the per-topic counts.
"""
from __future__ import annotations

import datetime
import importlib
import json
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from neural_block_control.bag import qos as qos_
from neural_block_control.bag.writer import BagWriter, ThreadedBagWriter
from neural_block_control.loop import codec
from neural_block_control.loop.teardown import bounded_teardown
from neural_block_control.loop.topics import CLOCK, run_topics
from neural_block_control.nodes.common import declare_from_schema as declare
from neural_block_control.nodes.common import stop_on_signals

TAKE_LIMIT = 2000  # messages taken from one subscription per wake-up (no topic starves)


def message_class(msgtype: str) -> Any:
    """The Python class of 'pkg/msg/Name' (ImportError / AttributeError when not installed)."""
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def offered_profile(qos: QoSProfile) -> dict[str, Any]:
    """A discovered publisher's QoS in rosbag2's v9 form (history/depth read 'unknown', 0)."""
    return qos_.profile(
        history=qos.history.value, depth=qos.depth, reliability=qos.reliability.value,
        durability=qos.durability.value, deadline_ns=qos.deadline.nanoseconds,
        lifespan_ns=qos.lifespan.nanoseconds, liveliness=qos.liveliness.value,
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


@dataclass
class Recorded:
    """One topic being recorded."""

    name: str
    msgtype: str
    channel: int
    subscription: Any
    reliable: bool
    profiles: list[dict[str, Any]] = field(default_factory=list)
    publishers: set[str] = field(default_factory=set)
    received: int = 0


def default_output() -> Path:
    return Path(datetime.datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))


def parse_custom_data(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"custom_data {item!r}: expected key=value")
        key, value = item.split("=", 1)
        out[key.strip()] = value.strip()
    return out


class Recorder:
    def __init__(self, node: Node, p: dict[str, Any]) -> None:
        self.node = node
        self.p = p
        self.log = node.get_logger()
        self.wanted: dict[str, str | None] = dict(run_topics(p["joints"])) if p["run_topics"] else {}
        for item in p["topics"]:
            name, _, msgtype = item.partition(":")
            self.wanted[name if name.startswith("/") else "/" + name] = msgtype or None
        self.exclude = [re.compile(x) for x in p["exclude"]]
        output = Path(p["output"]) if p["output"] else default_output()
        writer = BagWriter(output, compression=p["compression"], chunk_size=p["chunk_size"],
                           chunk_time=p["chunk_time"], custom_data=parse_custom_data(p["custom_data"]),
                           fsync=p["fsync"])
        self.bag = ThreadedBagWriter(writer)
        self.path = output
        self.topics: dict[str, Recorded] = {}
        self.unavailable: set[str] = set()
        self.use_sim_time = bool(node.get_parameter("use_sim_time").value)
        self.sim_now = 0
        self.malformed_clock = 0  # /clock messages that did not decode (sim time not moved)
        self._clock_sub = None
        if self.use_sim_time and CLOCK not in self.wanted:
            from rosgraph_msgs.msg import Clock
            self._clock_sub = node.create_subscription(Clock, CLOCK, lambda m: None,
                                                       QoSProfile(depth=10), raw=True)
        self.stop = False
        self._ready_written = False
        self._waitset: Any = None
        self._handles: list[tuple[Any, Any, Recorded | None]] = []  # (handle, type, topic)
        self.log.info(f"recording into {output} ({writer.file_name}); expecting "
                      f"{len(self.wanted)} topics{' and any discovered' if p['discover'] else ''}")

    # -- discovery --------------------------------------------------------------------------
    def _excluded(self, name: str) -> bool:
        return any(x.fullmatch(name) for x in self.exclude)

    def discover(self) -> None:
        node = self.node
        for name, types in node.get_topic_names_and_types():
            if name in self.wanted:
                msgtype = self.wanted[name] or types[0]
                if types and msgtype not in types:
                    self.log.warning(f"{name}: expected type {msgtype}, publishers offer {types}; "
                                     f"recording {types[0]}")
                    msgtype = types[0]
            elif self.p["discover"] and not self._excluded(name):
                msgtype = types[0]
                if len(types) > 1:
                    self.log.warning(f"{name}: several types {types}; recording {msgtype}")
            else:
                continue
            infos = node.get_publishers_info_by_topic(name)
            if not infos:
                continue
            self._update(name, msgtype, infos)
        if not self._ready_written and self.p["ready_file"] and self.all_subscribed():
            Path(self.p["ready_file"]).write_text(json.dumps(
                {t: r.msgtype for t, r in self.topics.items()}, indent=1))
            self._ready_written = True

    def all_subscribed(self) -> bool:
        return all(name in self.topics or name in self.unavailable for name in self.wanted)

    def _update(self, name: str, msgtype: str, infos: list[Any]) -> None:
        rec = self.topics.get(name)
        new = [i for i in infos if bytes(i.endpoint_gid) not in (rec.publishers if rec else set())]
        if rec is not None and not new:
            return
        profiles = [offered_profile(i.qos_profile) for i in new]
        if rec is None:
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                if name not in self.unavailable:
                    self.log.error(f"{name}: type {msgtype} is not installed; not recorded")
                    self.unavailable.add(name)
                return
            type_hash = str(infos[0].topic_type_hash) if infos[0].topic_type_hash else ""
            channel = self.bag.add_topic(name, msgtype, qos_profiles=profiles,
                                         type_hash=type_hash if type_hash.startswith("RIHS") else "")
            rec = Recorded(name, msgtype, channel, None, qos_.reliable(profiles), profiles)
            rec.subscription = self._subscribe(name, cls, profiles)
            self.topics[name] = rec
            self.log.info(f"subscribed to {name} [{msgtype}], "
                          f"{'reliable' if rec.reliable else 'best effort'}, {len(infos)} publisher(s)")
        else:
            rec.profiles.extend(profiles)
            self.bag.set_qos(rec.channel, rec.profiles)
            if rec.reliable and not qos_.reliable(profiles):
                self.log.warning(f"{name}: a best-effort publisher appeared; resubscribing best effort")
                if self._waitset is not None:
                    self.take_all()  # what the old subscription holds
                self.node.destroy_subscription(rec.subscription)
                rec.reliable = False
                rec.subscription = self._subscribe(name, message_class(rec.msgtype), rec.profiles)
        rec.publishers.update(bytes(i.endpoint_gid) for i in new)
        self._waitset = None  # the set of subscriptions changed

    def _subscribe(self, name: str, cls: Any, profiles: list[dict[str, Any]]) -> Any:
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.p["depth"],
            reliability=ReliabilityPolicy.RELIABLE if qos_.reliable(profiles) else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if qos_.transient_local(profiles)
            else DurabilityPolicy.VOLATILE)
        return self.node.create_subscription(cls, name, lambda _msg: None, qos, raw=True)

    # -- the loop ---------------------------------------------------------------------------
    def _build_waitset(self) -> None:
        self._handles = [(r.subscription.handle, r.subscription.msg_type, r) for r in self.topics.values()]
        if self._clock_sub is not None:  # sim time without recording /clock
            self._handles.append((self._clock_sub.handle, self._clock_sub.msg_type, None))
        self._waitset = _rclpy.WaitSet(max(1, len(self._handles)), 0, 0, 0, 0, 0,
                                       self.node.context.handle)

    def take_all(self) -> int:
        """Take what every subscription holds; one batch, ordered by reception time. With
        use_sim_time a message's log time is the latest /clock received before it."""
        batch: list[tuple[int, int, bytes, int, bool]] = []
        for handle, msg_type, rec in self._handles:
            for _ in range(TAKE_LIMIT):
                taken = handle.take_message(msg_type, True)
                if taken is None:
                    break
                data, info = taken
                is_clock = rec is None or rec.name == CLOCK
                if rec is not None:
                    rec.received += 1
                # an RMW that does not fill the reception time: now, as rosbag2 would take it
                received = info["received_timestamp"] or time.time_ns()
                batch.append((received, rec.channel if rec is not None else 0, data,
                              info["source_timestamp"], is_clock))
        if not batch:
            return 0
        batch.sort(key=lambda item: item[0])
        out = []
        for received, channel, data, source, is_clock in batch:
            if is_clock:
                self._clock(data)
            if channel:
                out.append((channel, self.sim_now if self.use_sim_time else received, data, source))
        self.bag.write_many(out)
        return len(out)

    def _clock(self, data: bytes) -> None:
        """Sim time from a /clock message; a malformed one is recorded as received (when
        /clock is recorded) but moves no time."""
        try:
            self.sim_now = codec.decode_clock(data)
        except codec.CodecError:
            self.malformed_clock += 1

    def spin(self) -> None:
        p = self.p
        start = time.monotonic()
        next_discovery = 0.0
        while not self.stop:
            now = time.monotonic()
            if p["max_duration"] and now - start >= p["max_duration"]:
                break
            if now >= next_discovery:
                self.discover()
                # poll fast until every expected topic is there, then at the configured period
                next_discovery = now + (p["discovery_period"] if self.all_subscribed() else 0.05)
            if self._waitset is None:
                self._build_waitset()
            if not self._handles:
                time.sleep(0.05)
                continue
            ws = self._waitset
            ws.clear_entities()
            for handle, _, _ in self._handles:
                ws.add_subscription(handle)
            ws.wait(min(100_000_000, max(1, int((next_discovery - time.monotonic()) * 1e9))))
            # let the batch of several samples arrive and take it in one pass (batch_period)
            if p["batch_period"]:
                time.sleep(p["batch_period"])
            self.take_all()
        if self.topics or self._clock_sub is not None:
            self._build_waitset()  # the subscriptions as they are now
            self.take_all()  # what DDS delivered before the stop

    def close(self) -> dict[str, Any]:
        doc = self.bag.close()
        counts = {name: rec.received for name, rec in self.topics.items()}
        total = sum(counts.values())
        lines = [f"recorded {total} messages on {len(counts)} topics into {self.path}"]
        lines += [f"  {name}: {count}" for name, count in counts.items()]
        missing = [name for name in self.wanted if name not in self.topics]
        if missing:
            lines.append(f"  never published: {', '.join(missing)}")
        if self.malformed_clock:
            lines.append(f"  /clock messages that did not decode (no time step): {self.malformed_clock}")
        self.log.info("\n".join(lines))
        return doc


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("recorder")
    recorder = None
    try:
        try:
            params = declare(node, "recorder")
            recorder = Recorder(node, params)
        except (ValueError, FileExistsError) as error:
            node.get_logger().error(str(error))
            return 2

        stop_on_signals(recorder)
        recorder.spin()
        return 0
    finally:
        if recorder is not None:
            recorder.close()  # the bag is whole before the middleware's teardown starts
        with bounded_teardown():
            node.destroy_node()
            rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

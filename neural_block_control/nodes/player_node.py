"""`player`: publishes a bag's messages again (raw CDR, as recorded).

    player --ros-args -p bag:=bags/paper_neural_lockstep [-p rate:=2.0] [-p clock:=true]
           [-p topics:="[/shoulder/state, /elbow/state]"] [-p fast:=true]

- The serialized bytes are published as they were recorded (rclpy's Publisher.publish takes
  bytes and calls publish_raw), so header stamps and every field are exactly the recorded
  ones; messages go out in the bag's log-time order from one thread, so each topic keeps its
  order.
- Timing: message i is published at start + (t_i - t_0) / rate, t = the recorded log time;
  `fast` ignores the timing and publishes as fast as the subscribers take the messages:
  reliable topics then get keep-all publishers, so DDS's reliability protocol paces the
  delivery and a reliable subscriber loses nothing (waiting for acknowledgements every few
  messages would not do: Fast DDS acknowledges on its heartbeat, every 3 s by default).
  Before exiting, the player waits (up to 5 s) until every reliable message is acknowledged.
- `clock`: publishes /clock (rosgraph_msgs/Clock) with the bag's log time, before every
  message with a newer time (or at `clock_frequency` Hz); the recorded /clock is then not
  played. Subscribers with use_sim_time then run on the bag's time.
- Publishers get each topic's recorded QoS (reliability and durability of the offered
  profiles; history keep-last `depth`). Before playing, it can wait for subscribers
  (`wait_for_subscribers`).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Sequence

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from neural_block_control.bag import metadata as meta
from neural_block_control.bag import qos as qos_
from neural_block_control.bag import reader
from neural_block_control.loop.teardown import bounded_teardown
from neural_block_control.loop.topics import CLOCK
from neural_block_control.nodes.common import declare_from_schema as declare
from neural_block_control.nodes.common import stop_on_signals
from neural_block_control.nodes.recorder_node import message_class

SLEEP_SLICE = 0.05  # s: the longest sleep between two checks of the stop flag
ACK_TIMEOUT = 5.0   # s: at the end, the longest wait for the subscribers' acknowledgements


def recorded_qos(bag: Path) -> dict[str, tuple[str, list[dict[str, Any]]]]:
    """topic -> (type, offered QoS profiles), from metadata.yaml, else the MCAP channels."""
    out: dict[str, tuple[str, list[dict[str, Any]]]] = {}
    try:
        for t in meta.topics_of(meta.read(bag)):
            out[t.name] = (t.type, t.offered_qos_profiles)
    except (FileNotFoundError, ValueError, NotADirectoryError):
        pass
    for topic, (msgtype, metadata) in reader.channels(bag).items():
        if topic not in out or not out[topic][1]:
            out[topic] = (out.get(topic, (msgtype, []))[0] or msgtype,
                          qos_.parse(metadata.get("offered_qos_profiles", "")))
    return out


class Player:
    def __init__(self, node: Node, p: dict[str, Any]) -> None:
        if not p["bag"]:
            raise ValueError("player: parameter bag is empty; it must name the bag to play")
        self.node = node
        self.p = p
        self.log = node.get_logger()
        self.bag = Path(p["bag"])
        available = recorded_qos(self.bag)
        wanted = set(p["topics"]) if p["topics"] else set(available)
        unknown = wanted - set(available)
        if unknown:
            raise ValueError(f"player: topics {', '.join(sorted(unknown))} are not in {self.bag} "
                             f"(it has {', '.join(sorted(available))})")
        wanted -= set(p["exclude"])
        if p["clock"]:
            wanted.discard(CLOCK)
        self.publishers: dict[str, Any] = {}
        self.reliable: dict[str, bool] = {}
        for topic in sorted(wanted):
            msgtype, profiles = available[topic]
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError):
                self.log.error(f"{topic}: type {msgtype!r} is not installed; not played")
                continue
            reliable = qos_.reliable(profiles)
            keep_all = p["fast"] and reliable
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
                             depth=p["depth"],
                             reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if qos_.transient_local(profiles)
                             else DurabilityPolicy.VOLATILE)
            self.publishers[topic] = node.create_publisher(cls, topic, qos)
            self.reliable[topic] = reliable
        self.clock_pub = None
        if p["clock"]:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = node.create_publisher(Clock, CLOCK, QoSProfile(
                history=HistoryPolicy.KEEP_ALL if p["fast"] else HistoryPolicy.KEEP_LAST, depth=p["depth"]))
            self._clock_msg = Clock()
        self.counts = {topic: 0 for topic in self.publishers}
        self.stop = False

    def wait_for_subscribers(self) -> bool:
        need, timeout = self.p["wait_for_subscribers"], self.p["wait_timeout"]
        if not need:
            return True
        deadline = time.monotonic() + timeout
        while not self.stop and time.monotonic() < deadline:
            if all(pub.get_subscription_count() >= need for pub in self.publishers.values()):
                time.sleep(0.2)  # the subscribers' side of the match
                return True
            time.sleep(0.02)
        missing = [t for t, pub in self.publishers.items() if pub.get_subscription_count() < need]
        if missing:
            self.log.warning(f"playing without {need} subscriber(s) on: {', '.join(missing)}")
        return False

    def _sleep_until(self, target: float) -> None:
        while not self.stop:
            left = target - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, SLEEP_SLICE))

    def _publish_clock(self, ns: int) -> None:
        msg = self._clock_msg
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
        self.clock_pub.publish(msg)

    def _acked(self) -> None:
        """Wait (up to ACK_TIMEOUT) until every reliable message is acknowledged."""
        deadline = time.monotonic() + ACK_TIMEOUT
        pubs = [pub for topic, pub in self.publishers.items() if self.reliable.get(topic)]
        if self.clock_pub is not None:
            pubs.append(self.clock_pub)
        for pub in pubs:
            left = deadline - time.monotonic()
            if left <= 0 or not pub.wait_for_all_acked(Duration(seconds=left)):
                self.log.warning("not every message was acknowledged before the timeout")
                return

    def play(self) -> dict[str, int]:
        p = self.p
        self.wait_for_subscribers()
        rate, fast = p["rate"], p["fast"]
        clock_period_ns = int(1e9 / p["clock_frequency"]) if p["clock_frequency"] > 0 else 0
        last_clock = -1
        t0_bag: int | None = None
        t0_wall = 0.0
        started = time.monotonic()
        for msg in reader.iter_messages(self.bag, topics=list(self.publishers) or None):
            if self.stop:
                break
            if t0_bag is None:
                t0_bag = msg.log_time + int(p["start_offset"] * 1e9)
                t0_wall = time.monotonic()
            if msg.log_time < t0_bag:
                continue
            pub = self.publishers.get(msg.topic)
            if pub is None:
                continue
            if not fast:
                self._sleep_until(t0_wall + (msg.log_time - t0_bag) / 1e9 / rate)
                if self.stop:
                    break
            if self.clock_pub is not None and msg.log_time > last_clock and \
                    (clock_period_ns == 0 or last_clock < 0 or msg.log_time - last_clock >= clock_period_ns):
                self._publish_clock(msg.log_time)
                last_clock = msg.log_time
            pub.publish(msg.data)
            self.counts[msg.topic] += 1
        self._acked()  # nothing still in flight when we exit
        total = sum(self.counts.values())
        self.log.info(f"played {total} messages of {self.bag} in {time.monotonic() - started:.2f} s"
                      + "".join(f"\n  {t}: {n}" for t, n in self.counts.items()))
        return self.counts


def run(params: dict[str, Any], args: Sequence[str] | None = None) -> int:
    """Play with the given parameter values (nbc play), or those of the command line."""
    rclpy.init(args=list(args) if args is not None else None,
               signal_handler_options=SignalHandlerOptions.NO)
    overrides = [Parameter(k, value=v) for k, v in params.items()
                 if not (isinstance(v, list) and not v)]
    node = Node("player", parameter_overrides=overrides)
    try:
        try:
            player = Player(node, declare(node, "player"))
        except (ValueError, FileNotFoundError) as error:
            node.get_logger().error(str(error))
            return 2

        stop_on_signals(player)
        player.play()
        return 0
    finally:
        with bounded_teardown():
            node.destroy_node()
            rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    return run({}, list(sys.argv if argv is None else argv))


if __name__ == "__main__":
    sys.exit(main())

"""The live monitor of `nbc run`: an rclpy node in the runner's process that shows the
progress and, live (`--no-bag`, or `--live-monitor` as a check of the record), takes the
run's topics

    /<joint>/controller_signals, /plant_sim/step_timing, /joint_states

as raw CDR bytes while the run goes on. After the run they are decoded by the same
MessageFeed as a bag's (bag/loader.py) into the one series model (loop/series.py), so live
and recorded metrics follow one rule for alignment and late counts.
"""
from __future__ import annotations

import time
from typing import Callable, Sequence

from neural_block_control.bag.loader import MessageFeed
from neural_block_control.loop.series import Collector, RunSeries
from neural_block_control.loop.stamps import period_ns, sample_index
from neural_block_control.loop.topics import JOINT_STATE_TYPE, STEP_TIMING

#: the monitor subscribes to this topic once its other subscriptions are matched; the plant
#: waits for a subscriber here (plant_sim.wait_for_subscribers) before publishing sample 0
READY_TOPIC = "/nbc_monitor/ready"
#: after the monitor's readers see their publishers: time for the writers to see the readers
#: (DDS matches each side separately; transient-local back-fill proved unreliable here)
MATCH_SETTLE_S = 0.3
#: the monitor takes its topics at most this often (s): it only sums up after the run
MONITOR_POLL_S = 0.02


class Monitor:
    """The run's monitor: a node in this process for the progress (from /clock when a bag is
    recorded, else from step_timing) and, live, the run's topics as serialized messages,
    decoded after the run (taking raw bytes costs a fraction of deserializing them while the
    loop runs on the same two cores)."""

    def __init__(self, joints: Sequence[str], domain: int, live: bool = True) -> None:
        """live=False: subscribe to /clock only (progress); the run's topics come from its
        bag after the run (bag/loader.py)."""
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState

        from neural_block_control.nodes.common import JOINT_STATES_QOS, RECORD_QOS
        from neural_block_control.nodes.executor import LeanExecutor

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("nbc_monitor", context=self.context,
                                      start_parameter_services=False)
        self.executor = LeanExecutor(context=self.context, take_limit=200)
        self.executor.add_node(self.node)
        self.raw: dict[str, list[bytes]] = {}
        self.topics = [*(f"/{j}/controller_signals" for j in joints), STEP_TIMING, "/joint_states"]
        self.live = live
        self.live_topics = self.topics if live else []
        self.joints = list(joints)
        self._clock_ns = -1
        for topic in self.topics:
            self.raw.setdefault(topic, [])
        for topic in self.live_topics:
            buffer = self.raw[topic]
            qos = JOINT_STATES_QOS if topic == "/joint_states" else RECORD_QOS
            sub = self.node.create_subscription(JointState, topic, buffer.append, qos, raw=True)
            # a sink: drained in batches (depth 1000 holds MONITOR_POLL_S of samples)
            self.executor.throttle(sub, MONITOR_POLL_S)
        if not live:
            from rosgraph_msgs.msg import Clock

            from neural_block_control.loop import codec
            from neural_block_control.nodes.common import CLOCK_QOS

            def on_clock(data: bytes) -> None:
                try:
                    self._clock_ns = max(self._clock_ns, codec.decode_clock(data))
                except codec.CodecError:
                    pass  # progress only: a malformed tick is no tick

            self.node.create_subscription(Clock, "/clock", on_clock, CLOCK_QOS, raw=True)
        #: messages taken live that did not decode, by topic (series)
        self.malformed: dict[str, int] = {}
        self._matched_at: float | None = None
        self.ready = False
        #: a further condition before the run may start (the recorder's readiness)
        self.also_ready: Callable[[], bool] = lambda: True

    def check_ready(self) -> bool:
        """Subscribe to READY_TOPIC once every recording subscription has had a matched
        publisher for MATCH_SETTLE_S (so no sample of the run is missed)."""
        if self.ready:
            return True
        if not self.also_ready():
            return False
        subs = [s for s in self.node.subscriptions if s.topic_name in self.live_topics + ["/clock"]
                and s.topic_name != "/joint_states"]
        if not all(s.get_publisher_count() >= 1 for s in subs):
            self._matched_at = None
            return False
        now = time.monotonic()
        if self._matched_at is None:
            self._matched_at = now
        if now - self._matched_at >= MATCH_SETTLE_S:
            from std_msgs.msg import Empty

            self.node.create_subscription(Empty, READY_TOPIC, lambda _msg: None, 10)
            self.ready = True
        return self.ready

    def samples(self, sample_time: float) -> int:
        """Samples done so far: step_timing messages, or (recording) the newest /clock."""
        if self.live:
            return len(self.raw[STEP_TIMING])
        return sample_index(self._clock_ns, period_ns(sample_time)) + 1 if self._clock_ns >= 0 else 0

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(min(left, 0.05))

    def received(self) -> int:
        return sum(len(v) for v in self.raw.values())

    def complete(self, steps: int) -> bool:
        return all(len(self.raw[t]) >= steps for t in self.live_topics if t != "/joint_states")

    def series(self, sample_time: float) -> RunSeries:
        """The run's series from the messages taken live: decoded by the bag loader's
        MessageFeed into the one Collector (loop/series.py), as a bag of the run is."""
        feed = MessageFeed(Collector(self.joints, sample_time))
        for topic, messages in self.raw.items():
            if topic in self.live_topics:
                for data in messages:
                    feed.add(topic, JOINT_STATE_TYPE, data)
        self.malformed = dict(feed.malformed)
        return feed.collector(self.joints, sample_time).build()

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

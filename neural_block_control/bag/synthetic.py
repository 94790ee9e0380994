"""The messages a run over ROS would publish, made from an in-process run (ROS-free).

`run_messages(log, ...)` yields, sample by sample and in the order of a lockstep loop
(/clock, /joint_states, each joint's state and reference window, its command and signals,
then step timing), the run's topics as (topic, type, stamp_ns, CDR bytes), serialized with
rosbags' type store. Used by tests (a bag whose figures are known: the in-process metrics)
and as the fallback for making a reference bag without `nbc run`.
"""
from __future__ import annotations

import math
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from neural_block_control.bag import msgdefs
from neural_block_control.bag import qos as qos_
from neural_block_control.bag.writer import BagWriter
from neural_block_control.loop.stamps import period_ns
from neural_block_control.loop.topics import (
    CLOCK,
    CLOCK_TYPE,
    JOINT_STATE_TYPE,
    JOINT_STATES,
    STEP_TIMING,
    TRAJECTORY_TYPE,
    joint_topic,
)

Message = tuple[str, str, int, bytes]


class _Types:
    def __init__(self) -> None:
        store = msgdefs.typestore()
        self.store = store
        t = store.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Duration = t["builtin_interfaces/msg/Duration"]
        self.Header = t["std_msgs/msg/Header"]
        self.JointState = t[JOINT_STATE_TYPE]
        self.Traj = t[TRAJECTORY_TYPE]
        self.Point = t["trajectory_msgs/msg/JointTrajectoryPoint"]
        self.Clock = t[CLOCK_TYPE]

    def time(self, ns: int) -> Any:
        sec, nsec = divmod(int(ns), 1_000_000_000)
        return self.Time(sec=sec, nanosec=nsec)

    def joint_state(self, ns: int, names: Sequence[str], position: Sequence[float] = (),
                    velocity: Sequence[float] = (), effort: Sequence[float] = ()) -> bytes:
        msg = self.JointState(header=self.Header(stamp=self.time(ns), frame_id=""), name=list(names),
                              position=np.asarray(position, dtype=np.float64),
                              velocity=np.asarray(velocity, dtype=np.float64),
                              effort=np.asarray(effort, dtype=np.float64))
        return bytes(self.store.serialize_cdr(msg, JOINT_STATE_TYPE))

    def trajectory(self, ns: int, joint: str, T_ns: int, positions: Sequence[float]) -> bytes:
        empty = np.zeros(0)
        points = [self.Point(positions=np.array([p]), velocities=empty, accelerations=empty, effort=empty,
                             time_from_start=self.Duration(sec=0, nanosec=i * T_ns))
                  for i, p in enumerate(positions)]
        msg = self.Traj(header=self.Header(stamp=self.time(ns), frame_id=""), joint_names=[joint],
                        points=points)
        return bytes(self.store.serialize_cdr(msg, TRAJECTORY_TYPE))

    def clock(self, ns: int) -> bytes:
        return bytes(self.store.serialize_cdr(self.Clock(clock=self.time(ns)), CLOCK_TYPE))


def run_messages(log: Any, references: Mapping[str, Any] | None = None, *, preview_points: int = 3,
                 topics: Sequence[str] | None = None, latency_s: float = math.nan) -> Iterator[Message]:
    """The run's messages (see module text). `log` is an experiment.RunLog; `references`
    (joint -> core Reference) gives the preview windows, else they repeat the logged x_d."""
    types = _Types()
    T_ns = period_ns(log.sample_time)
    joints = list(log.joints)
    keep = None if topics is None else set(topics)
    sig_names = {j: tuple(log.signals.get(j, {}).keys()) for j in joints}
    sig_table = {j: np.column_stack([log.signals[j][n] for n in sig_names[j]]) if sig_names[j] else None
                 for j in joints}
    timing_names = [f"{j}_latency_s" for j in joints] + ["late_or_missing"]
    N = log.time.size

    def want(topic: str) -> bool:
        return keep is None or topic in keep

    for k in range(N):
        ns = k * T_ns
        applied = log.effort[k - 1] if k > 0 else np.zeros(len(joints))
        if want(CLOCK):
            yield CLOCK, CLOCK_TYPE, ns, types.clock(ns)
        if want(JOINT_STATES):
            yield (JOINT_STATES, JOINT_STATE_TYPE, ns,
                   types.joint_state(ns, joints, log.position[k], log.velocity[k], applied))
        for i, j in enumerate(joints):
            topic = joint_topic(j, "state")
            if want(topic):
                velocity = [] if math.isnan(log.velocity[k, i]) else [log.velocity[k, i]]
                yield topic, JOINT_STATE_TYPE, ns, types.joint_state(ns, [j], [log.position[k, i]], velocity,
                                                                      [applied[i]])
            topic = joint_topic(j, "reference")
            if want(topic):
                if references is not None:
                    window = references[j].preview(k, log.sample_time)[:preview_points]
                else:
                    window = [log.reference[min(k + m, N - 1), i] for m in range(preview_points)]
                yield topic, TRAJECTORY_TYPE, ns, types.trajectory(ns, j, T_ns, [float(x) for x in window])
        for i, j in enumerate(joints):
            topic = joint_topic(j, "effort_command")
            if want(topic):
                yield topic, JOINT_STATE_TYPE, ns, types.joint_state(ns, [j], effort=[log.effort[k, i]])
            topic = joint_topic(j, "controller_signals")
            if want(topic) and sig_table[j] is not None:
                yield topic, JOINT_STATE_TYPE, ns, types.joint_state(ns, sig_names[j], sig_table[j][k])
        if want(STEP_TIMING):
            yield (STEP_TIMING, JOINT_STATE_TYPE, ns,
                   types.joint_state(ns, timing_names, [latency_s] * len(joints) + [0.0]))


def write_bag(path: Any, messages: Iterator[Message], *, custom_data: Mapping[str, str] | None = None,
              start_ns: int = 0, log_time_per_sample_ns: int | None = None) -> dict[str, Any]:
    """Write messages straight into a bag (no DDS): log time = start + stamp (or a scaled
    stamp), every topic reliable as in a lockstep run."""
    writer = BagWriter(path, custom_data=custom_data)
    channels: dict[str, int] = {}
    profile = [qos_.profile(reliability="reliable", durability="volatile")]
    for topic, msgtype, stamp, data in messages:
        channel = channels.get(topic)
        if channel is None:
            channel = channels[topic] = writer.add_topic(topic, msgtype, qos_profiles=profile)
        log_time = start_ns + stamp
        writer.write(channel, log_time, data, log_time)
    return writer.close()

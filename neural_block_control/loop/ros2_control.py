"""The ROS-free rules of the ros2_control adapter (nodes/ros2_control_bridge.py;
docs/hardware_bridge.md, "ros2_control"): joint order between the bridge and a controller,
and the sample the bridge reads from a stream of joint states stamped at update times.

joint_state_broadcaster stamps /joint_states with the controller_manager's update time, not
a sample time, and publishes at the update rate (e.g. 1 kHz), in its own joint order. The
bridge's sample k is the newest joint state at k T on its own clock, re-ordered to the
bridge's joints; its effort is the mean of the reported efforts over the time between the
states read at k - 1 and k (each reported effort held over the update period before its
stamp), so a torque that switched within the sample shows as its mean. A reported effort that
is missing or not finite is unknown: the sample whose interval it falls in reports NaN for that
joint (the controllers' "not known", never a torque of 0 that would feed the identifier a
torque that was not applied), counted `efforts_unknown`.

A joint state not newer than the newest is refused (a duplicate, or one that came late),
unless it is RESYNC_S or more older: that is a new timeline (a controller_manager restarted
on sim time, a clock stepped back), which would otherwise be refused for ever and leave the
bridge without states; the stream starts again from it, counted `resyncs`.
"""
from __future__ import annotations

import math
from typing import Sequence

from neural_block_control.loop.backend import Sample

NAN = math.nan
#: a joint state at least this much older than the newest starts a new timeline (s)
RESYNC_S = 0.1


class JointOrder:
    """Indices from one joint list into another (names must match one to one)."""

    def __init__(self, ours: Sequence[str], theirs: Sequence[str]) -> None:
        missing = [j for j in ours if j not in theirs]
        if missing or len(set(theirs)) != len(theirs):
            raise ValueError(f"joints {list(ours)} are not each exactly once in {list(theirs)}")
        self.ours, self.theirs = tuple(ours), tuple(theirs)
        self.index = [list(theirs).index(j) for j in ours]

    def to_theirs(self, values: Sequence[float], fill: float = 0.0) -> list[float]:
        """Our per-joint values in their order (their joints we do not drive get `fill`)."""
        out = [fill] * len(self.theirs)
        for i, v in zip(self.index, values):
            out[i] = float(v)
        return out


class StateStream:
    """The newest joint state, re-ordered, and the reported effort's integral over stamps."""

    def __init__(self, joints: Sequence[str]) -> None:
        self.joints = tuple(joints)
        n = len(self.joints)
        self.q, self.dq, self.effort = [NAN] * n, [NAN] * n, [NAN] * n
        self.stamp_ns: int | None = None
        self.impulse = [0.0] * n         # N m s since the first state, over the known efforts
        self.unknown = [0] * n           # intervals whose reported effort was unknown, per joint
        self.received = 0
        self.refused = 0
        self.resyncs = 0
        self.efforts_unknown = 0         # states with a missing or non-finite effort
        self._orders: dict[tuple[str, ...], list[int] | None] = {}
        self._used: tuple[int, list[float], list[int]] | None = None

    def _order(self, names: Sequence[str]) -> list[int] | None:
        key = tuple(names)
        if key not in self._orders:
            try:
                self._orders[key] = [key.index(j) for j in self.joints]
            except ValueError:
                self._orders[key] = None
        return self._orders[key]

    def add(self, stamp_ns: int, names: Sequence[str], q: Sequence[float], dq: Sequence[float],
            effort: Sequence[float]) -> bool:
        """A joint state; False (counted) if it lacks one of our joints, its positions, or is
        not newer than the previous one (by less than RESYNC_S: a new timeline otherwise)."""
        order = self._order(names)
        if order is None or len(q) != len(names):
            self.refused += 1
            return False
        if self.stamp_ns is not None and stamp_ns <= self.stamp_ns:
            if self.stamp_ns - stamp_ns < RESYNC_S * 1e9:
                self.refused += 1
                return False
            self.resyncs += 1   # a new timeline: start again from this state
            self.stamp_ns, self._used = None, None
            self.impulse = [0.0] * len(self.joints)
        has_dq, has_effort = len(dq) == len(names), len(effort) == len(names)
        new_effort = [float(effort[i]) if has_effort else NAN for i in order]
        new_effort = [e if math.isfinite(e) else NAN for e in new_effort]
        known = [e == e for e in new_effort]
        if not all(known):
            self.efforts_unknown += 1
        if self.stamp_ns is not None:
            dt = (stamp_ns - self.stamp_ns) * 1e-9
            self.impulse = [a + e * dt if ok else a for a, e, ok in zip(self.impulse, new_effort, known)]
            self.unknown = [u if ok else u + 1 for u, ok in zip(self.unknown, known)]
        self.stamp_ns = stamp_ns
        self.q = [float(q[i]) for i in order]
        self.dq = [float(dq[i]) if has_dq else NAN for i in order]
        self.effort = new_effort
        self.received += 1
        return True

    def sample(self) -> Sample:
        """The sample to publish now: the newest state, the mean effort since the last call
        (NaN for a joint whose reported effort was unknown in that time)."""
        if self.stamp_ns is None:
            n = len(self.joints)
            return Sample([NAN] * n, [NAN] * n, [NAN] * n)
        used, now = self._used, (self.stamp_ns, list(self.impulse), list(self.unknown))
        self._used = now
        if used is None or now[0] <= used[0]:
            effort = list(self.effort)
        else:
            dt = (now[0] - used[0]) * 1e-9
            effort = [(b - a) / dt if u0 == u1 else NAN
                      for a, b, u0, u1 in zip(used[1], now[1], used[2], now[2])]
        return Sample(list(self.q), list(self.dq), effort, time=self.stamp_ns * 1e-9)

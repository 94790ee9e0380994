"""A deliberately broken bridge for the conformance kit's tests: plant_sim with one rule of
the plant-side contract broken, chosen by the environment variable BROKEN_RULE (the kit's
rule names; `watchdog` breaks both watchdog rules). Run as a script with plant_sim's
arguments. Never a bridge to use."""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from neural_block_control.loop import codec as wire  # noqa: E402
from neural_block_control.loop.gate import FUTURE, LATE, STALE  # noqa: E402
from neural_block_control.nodes.common import main_for  # noqa: E402
from neural_block_control.nodes.plant_node import PlantNode  # noqa: E402

BROKEN = ("disarmed_at_start", "arm_timeout", "joint_names", "effort_echo", "latency", "clamp", "non_finite", "stale",
          "future", "estop", "estop_torque", "chatter", "swing", "watchdog", "watchdog_lag", "safety_state", "stamps")


class Republish:
    """A publisher of raw JointState bytes that rewrites each message first."""

    def __init__(self, pub, rewrite) -> None:
        self.pub, self.rewrite = pub, rewrite

    def publish(self, data: bytes) -> None:
        ns, names, q, dq, effort = wire.decode_joint_state(data)
        self.pub.publish(wire.encode_joint_state(*self.rewrite(ns, names, q, dq, effort)))

    def __getattr__(self, name):
        return getattr(self.pub, name)


class BrokenBridge(PlantNode):
    def __init__(self) -> None:
        super().__init__()
        rule = os.environ.get("BROKEN_RULE", "")
        if rule not in BROKEN:
            raise SystemExit(f"BROKEN_RULE={rule!r}: one of {BROKEN}")
        self.get_logger().warn(f"deliberately broken: {rule}")
        core, safety = self.core, self.core.safety
        if rule == "disarmed_at_start":
            safety.arm("broken: armed at start")
        elif rule == "arm_timeout":   # waits armed for a silent joint as long as it takes
            safety.config = dataclasses.replace(safety.config, arm_periods=10**6)
        elif rule == "joint_names":
            self._joint_states_pub = Republish(self._joint_states_pub,
                                               lambda ns, n, q, dq, e: (ns, [x.upper() for x in n], q, dq, e))
        elif rule == "effort_echo":
            self._joint_states_pub = Republish(self._joint_states_pub,
                                               lambda ns, n, q, dq, e: (ns, n, q, dq, [0.5 * x for x in e]))
        elif rule == "latency":
            core.backend.actuation_delay = 0.008   # SimulatedArm: commands act 8 ms after they arrive
        elif rule == "clamp":
            safety._limit = tuple(10.0 * x for x in safety._limit)   # the arm still saturates, uncounted
        elif rule == "non_finite":
            def check(joint, names, efforts):
                return float(efforts[0]) if len(names) == 1 and names[0] == safety.config.joints[joint] else None
            safety.check = check
        elif rule in ("stale", "future"):
            classify, verdict = core.gate.classify, {"stale": STALE, "future": FUTURE}[rule]

            def accept(joint, ns, now):
                result = classify(joint, ns, now)
                return LATE if result == verdict else result
            core.gate.classify = accept
        elif rule == "estop":
            core.emergency_stop = lambda engaged, now: None
        elif rule == "estop_torque":  # disarms and says so, but the torque in force stays
            core.emergency_stop = lambda engaged, now: core.safety.emergency_stop(engaged) and None
        elif rule == "chatter":
            safety._chatter = None   # the guard off, whatever safety.chatter_window says
        elif rule == "swing":   # the chatter guard at the torque limits only, as before its variation rule
            safety._chatter.swing_at = None
        elif rule == "watchdog":
            safety.config = dataclasses.replace(safety.config, watchdog_periods=10**6)
        elif rule == "watchdog_lag":   # any accepted command feeds the watchdog, however late
            safety.config = dataclasses.replace(safety.config, watchdog_max_lag=safety.config.watchdog_periods)
        elif rule == "safety_state":   # never says its state: the controllers cannot follow it
            self._publish_safety_state = lambda: None
        elif rule == "stamps":
            publish = self._publish_timing
            self._publish_timing = lambda step, wall: None if step.row.k % 50 == 7 else publish(step, wall)


if __name__ == "__main__":
    raise SystemExit(main_for(BrokenBridge))

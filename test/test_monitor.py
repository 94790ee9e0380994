"""monitor.RunData (ROS-free): the messages of a run give back its log and its figures."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from neural_block_control.app.monitor import RunData
from neural_block_control.app.simulate import run_in_process
from neural_block_control.loop.stamps import period_ns
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose


@pytest.fixture(scope="module")
def run():
    exp = compose("paper", "neural", overrides=["plant_sim.duration=1.0"])
    log, metrics = run_in_process(exp)
    return exp, log, metrics


def messages(exp, log):
    """What the topics of a lockstep run carry, as (kind, args) in a shuffled order."""
    t_ns = period_ns(exp.sample_time)
    out = []
    for k in range(log.time.size):
        for i, joint in enumerate(exp.joints):
            names = list(log.signals[joint])
            out.append(("signals", (joint, k * t_ns, names, [log.signals[joint][n][k] for n in names])))
        out.append(("timing", (k * t_ns, ["shoulder_latency_s", "elbow_latency_s", "late_or_missing", "wall_time_s"],
                               [1e-3 * (1 + k % 7), 2e-3, 0.0, 0.001 * k])))
        out.append(("joint_states", (k * t_ns, exp.joints, log.position[k], log.velocity[k], log.effort[k])))
    random.Random(1).shuffle(out)
    return out


def feed(data, items):
    for kind, args in items:
        {"signals": data.add_signals, "timing": data.add_step_timing, "joint_states": data.add_joint_states}[kind](*args)


def test_the_log_and_metrics_equal_the_in_process_ones(run):
    exp, log, metrics = run
    data = RunData(exp.joints, exp.sample_time)
    feed(data, messages(exp, log))
    back = data.run_log()
    for key in ("reference", "position", "effort", "velocity"):
        np.testing.assert_array_equal(getattr(back, key), getattr(log, key))
    np.testing.assert_array_equal(back.saturated, log.saturated)
    limits = {j: link.effort_limit for j, link in zip(exp.joints, factory.arm(exp.plant).links)}
    figures = data.metrics(experiment="paper", controller="neural", mode="lockstep", metrics_from=0.5,
                           effort_limits=limits)
    assert figures["joints"] == metrics["joints"]
    timing = figures["timing"]
    assert timing["late_or_missing_commands"] == 0 and timing["fresh_command_fraction"] == 1.0
    assert timing["latency_p50_s"] == pytest.approx(np.percentile(
        [1e-3 * (1 + k % 7) for k in range(400)] + [2e-3] * 400, 50))
    assert figures["wall_time_s"] == pytest.approx(0.399)
    assert figures["missing_messages"] == {"shoulder_controller_signals": 0, "elbow_controller_signals": 0,
                                           "step_timing": 0}


def test_missing_messages_are_counted_and_late_commands_summed(run):
    exp, log, _ = run
    data = RunData(exp.joints, exp.sample_time)
    items = [m for m in messages(exp, log) if not (m[0] == "signals" and m[1][0] == "elbow" and m[1][1] == 10 * 2_500_000)]
    feed(data, items)
    data.add_step_timing(5 * 2_500_000, ["shoulder_latency_s", "elbow_latency_s", "late_or_missing", "wall_time_s"],
                         [math.nan, 1e-3, 1.0, 0.005])
    assert data.missing()["elbow_controller_signals"] == 1
    assert math.isnan(data.run_log().position[10, 1])
    timing = data.timing_summary()
    assert timing["late_or_missing_commands"] == 1 and timing["fresh_command_fraction"] == pytest.approx(399 / 400)

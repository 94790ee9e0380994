"""The one series model (loop/series.py, ROS-free): a run's messages give back its series
and its figures, whichever way they come (live or from a bag), with one rule for repeated
samples (the first message counts) and one for late counts (a sample without its step
timing row is late for every joint)."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from neural_block_control.app.simulate import run_in_process, write_trajectory_csv
from neural_block_control.bag import loader, synthetic
from neural_block_control.loop.safety import STATE_CODES
from neural_block_control.loop import series
from neural_block_control.loop.series import Collector, safety_summary
from neural_block_control.params import factory
from neural_block_control.params.experiment import compose

T_NS = 2_500_000
TIMING = ["shoulder_latency_s", "elbow_latency_s", "late_or_missing", "wall_time_s"]


@pytest.fixture(scope="module")
def run():
    exp = compose("paper", "neural", overrides=["plant_sim.duration=1.0"])
    log, metrics = run_in_process(exp)
    limits = {j: link.effort_limit for j, link in zip(exp.joints, factory.arm(exp.plant).links)}
    return exp, log, metrics, limits


def messages(exp, log):
    """What the topics of a lockstep run carry, as (kind, args) in a shuffled order."""
    out = []
    for k in range(log.steps):
        for joint in exp.joints:
            names = list(log.signals[joint])
            out.append(("signals", (joint, k * T_NS, names, [log.signals[joint][n][k] for n in names])))
        out.append(("timing", (k * T_NS, TIMING, [1e-3 * (1 + k % 7), 2e-3, 0.0, 0.001 * k])))
        out.append(("joint_states", (k * T_NS, exp.joints, log.position[k], log.velocity[k], log.effort[k])))
    random.Random(1).shuffle(out)
    return out


def feed(collector, items):
    for kind, args in items:
        {"signals": collector.add_signals, "timing": collector.add_step_timing,
         "joint_states": collector.add_joint_states}[kind](*args)


def figures(series, limits):
    return series.metrics(experiment="paper", controller="neural", mode="lockstep", metrics_from=0.5,
                          effort_limits=limits)


def test_the_series_and_metrics_equal_the_in_process_ones(run, tmp_path):
    exp, log, metrics, limits = run
    collector = Collector(exp.joints, exp.sample_time)
    feed(collector, messages(exp, log))
    back = collector.build()
    for key in ("reference", "position", "effort", "velocity", "saturated", "refused"):
        np.testing.assert_array_equal(getattr(back, key), getattr(log, key))
    got = figures(back, limits)
    assert got["joints"] == metrics["joints"]
    timing = got["timing"]
    assert timing["late_or_missing_commands"] == 0 and timing["fresh_command_fraction"] == 1.0
    assert timing["latency_p50_s"] == pytest.approx(np.percentile(
        [1e-3 * (1 + k % 7) for k in range(400)] + [2e-3] * 400, 50))
    assert got["wall_time_s"] == pytest.approx(0.399)
    assert got["missing_messages"] == {"shoulder_controller_signals": 0, "elbow_controller_signals": 0,
                                       "step_timing": 0}
    # trajectory.csv is the same writer for both
    write_trajectory_csv(log, tmp_path / "a.csv")
    write_trajectory_csv(back, tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_the_first_message_of_a_repeated_sample_counts(run):
    """A re-published or spurious message of a sample already seen changes nothing, on every
    stream (signals, step timing, joint states), and is counted."""
    exp, log, metrics, limits = run
    collector = Collector(exp.joints, exp.sample_time)
    ordered = sorted(messages(exp, log), key=lambda m: m[1][1] if m[0] == "signals" else m[1][0])
    feed(collector, ordered)
    names = list(log.signals["elbow"])
    collector.add_signals("elbow", 300 * T_NS, names, [99.0] * len(names))
    collector.add_step_timing(300 * T_NS, TIMING, [5.0, 5.0, 2.0, 0.3])
    collector.add_joint_states(300 * T_NS, exp.joints, [9.0, 9.0], [9.0, 9.0], [9.0, 9.0])
    series = collector.build()
    assert series.repeated == 3
    assert series.position[300, 1] == log.position[300, 1] and series.velocity[300, 0] == log.velocity[300, 0]
    got = figures(series, limits)
    assert got["joints"] == metrics["joints"] and got["timing"]["late_or_missing_commands"] == 0
    assert got["timing"]["latency_max_s"] < 1.0


def test_a_sample_without_step_timing_is_late_for_every_joint(run):
    exp, log, _, limits = run
    collector = Collector(exp.joints, exp.sample_time)
    items = [m for m in messages(exp, log)
             if not (m[0] == "signals" and m[1][0] == "elbow" and m[1][1] == 10 * T_NS)
             and not (m[0] == "timing" and m[1][0] in (20 * T_NS, 21 * T_NS))]
    feed(collector, items)
    collector.add_step_timing(5 * T_NS, TIMING, [math.nan, 1e-3, 1.0, 0.005])  # a repeat: ignored
    series = collector.build()
    assert series.steps == 400
    got = figures(series, limits)
    assert got["missing_messages"] == {"shoulder_controller_signals": 0, "elbow_controller_signals": 1,
                                       "step_timing": 2}
    assert math.isnan(series.position[10, 1]) and not series.saturated[10, 1]
    timing = got["timing"]
    assert timing["late_or_missing_commands"] == 2 * 2  # two rows missing, two joints each
    assert timing["fresh_command_fraction"] == pytest.approx(398 / 400)


def test_a_late_command_is_summed_from_its_row(run):
    exp, log, _, limits = run
    collector = Collector(exp.joints, exp.sample_time)
    collector.add_step_timing(5 * T_NS, TIMING, [math.nan, 1e-3, 1.0, 0.005])  # first: counts
    feed(collector, messages(exp, log))
    timing = figures(collector.build(), limits)["timing"]
    assert timing["late_or_missing_commands"] == 1 and timing["fresh_command_fraction"] == pytest.approx(399 / 400)


ARMED, ACTIVE, DAMPING, STOPPED = (STATE_CODES[s] for s in ("armed", "active", "damping", "stopped"))
NAN = math.nan


@pytest.mark.parametrize("codes, expected", [
    ([ARMED, ACTIVE, ACTIVE, ACTIVE], None),                                         # active to the end
    ([ARMED, ARMED, ACTIVE, DAMPING, STOPPED], {"state": "stopped", "left_active_at_s": 3 * 0.0025}),
    ([ARMED, ACTIVE, NAN, DAMPING], {"state": "damping", "left_active_at_s": 3 * 0.0025}),  # a row lost
    ([ARMED, ACTIVE, ACTIVE, NAN], None),                                            # the last row lost
    ([0.0, 0.0, 0.0], {"state": "disarmed", "left_active_at_s": None}),             # never armed
    ([NAN, NAN], None),                                                              # no rows at all
    # a bridge to an arm starts disarmed and is armed later: when, and the metrics count from there
    ([0.0, 0.0, ARMED, ACTIVE, ACTIVE], {"state": "active", "left_active_at_s": None, "active_from_s": 3 * 0.0025}),
    ([0.0, ACTIVE, DAMPING], {"state": "damping", "left_active_at_s": 2 * 0.0025, "active_from_s": 0.0025}),
    # armed and disarmed again by the armed wait, never active: when
    ([ARMED, ARMED, NAN, 0.0, 0.0], {"state": "disarmed", "left_active_at_s": None,
                                     "disarmed_while_armed_at_s": 3 * 0.0025}),
    ([0.0, ARMED, ARMED], {"state": "armed", "left_active_at_s": None}),             # still waiting
])
def test_the_safety_summary_says_when_the_bridge_left_active(codes, expected):
    assert safety_summary(codes, 0.0025) == expected


def test_a_run_armed_late_is_measured_from_its_arming():
    """metrics_from counts from the first active sample of a run whose bridge started
    disarmed: its disarmed seconds (the arm still, the reference away) are not tracking."""
    T, n = 0.0025, 1200
    position = np.zeros(n)
    position[400:] = 1.0                       # armed at sample 400, then on its reference
    reference = np.ones(n)
    signals = {"j": {"reference": reference, "position": position, "tracking_error": reference - position,
                     "effort": np.zeros(n), "saturated": np.zeros(n), "refused": np.zeros(n)}}
    codes = np.r_[np.zeros(399), STATE_CODES["armed"], np.full(n - 400, ACTIVE)]
    armed_late = series.from_rows(["j"], T, signals, np.zeros((n, 1)))
    armed_late.timing["safety_state"] = codes
    m = armed_late.metrics(experiment="x", controller="pid", mode="realtime", metrics_from=0.5,
                           effort_limits={"j": 1.0})
    assert m["metrics_from_s"] == pytest.approx(1.5) and m["joints"]["j"]["rms_tracking_error_rad"] == 0.0
    assert m["safety"] == {"state": "active", "left_active_at_s": None, "active_from_s": 1.0}
    armed_late.timing["safety_state"] = np.full(n, ACTIVE)   # armed at the start: from 0.5 s as before
    m = armed_late.metrics(experiment="x", controller="pid", mode="realtime", metrics_from=0.5,
                           effort_limits={"j": 1.0})
    assert m["metrics_from_s"] == 0.5 and m["joints"]["j"]["rms_tracking_error_rad"] == pytest.approx(0.2 ** 0.5) and "safety" not in m


def test_a_run_whose_bridge_latched_says_so_in_its_metrics(run):
    """step_timing's safety_state column: the metrics of a run whose bridge left active for
    damping carry `safety` (when, and the state at the end); a run that stayed active has none."""
    exp, log, _, limits = run
    timing = [*TIMING, "safety_state"]
    for latch_at in (None, 300):
        collector = Collector(exp.joints, exp.sample_time)
        for k in range(log.steps):
            state = ACTIVE if latch_at is None or k < latch_at else DAMPING
            collector.add_step_timing(k * T_NS, timing, [1e-3, 1e-3, 0.0, 0.001 * k, state])
            collector.add_joint_states(k * T_NS, exp.joints, log.position[k], log.velocity[k], log.effort[k])
        got = figures(collector.build(), limits)
        if latch_at is None:
            assert "safety" not in got
        else:
            assert got["safety"] == {"state": "damping", "left_active_at_s": pytest.approx(latch_at * 0.0025)}


def test_rows_have_no_gap_when_every_stream_lost_a_sample(run):
    """A state dropped for every joint (realtime, fault.drop_state_every) leaves no signals
    for its sample: the row is there, NaN, and the step count is the plant's."""
    exp, log, metrics, limits = run
    collector = Collector(exp.joints, exp.sample_time)
    feed(collector, [m for m in messages(exp, log) if not (m[0] == "signals" and m[1][1] % (40 * T_NS) == 0
                                                          and m[1][1] > 0)])
    series = collector.build()
    assert series.steps == 400 and np.isnan(series.position[40]).all()
    assert series.missing["shoulder_controller_signals"] == 9
    assert figures(series, limits)["steps"] == 400


def test_the_bag_loader_and_the_live_feed_are_one_decoder(run):
    """loader.MessageFeed decodes a bag's messages and the monitor's raw ones alike: the
    synthetic bag's bytes fed directly give the loader's series."""
    exp, log, metrics, limits = run
    feed_ = loader.MessageFeed()
    for topic, msgtype, _, data in synthetic.run_messages(log, latency_s=1e-3):
        if topic in ("/plant_sim/step_timing", "/joint_states") or topic.endswith("/controller_signals"):
            feed_.add(topic, msgtype, data)
    series = feed_.collector(exp.joints, exp.sample_time).build()
    got = figures(series, limits)
    assert got["joints"] == metrics["joints"] and got["timing"]["latency_p50_s"] == pytest.approx(1e-3)
    np.testing.assert_array_equal(series.velocity, log.velocity)


@pytest.mark.parametrize("safety, says", [
    ({"state": "disarmed", "left_active_at_s": None}, "never active: nothing was tracked (a bridge that starts disarmed"),
    ({"state": "armed", "left_active_at_s": None}, "never active: nothing was tracked (armed, a bridge goes active"),
    ({"state": "active", "left_active_at_s": None, "active_from_s": 2.0}, "armed at 2 s (the figures count from 2.5 s)"),
    ({"state": "stopped", "left_active_at_s": 0.3}, "left active at 0.3 s"),
    ({"state": "disarmed", "left_active_at_s": None,
      "events": ["safety: disarmed -> armed: auto_arm (simulation)", "safety: armed -> disarmed: armed for 40 "
                 "samples (safety.arm_periods) with elbow at 3.7 rad, outside its range [-2, 3.6]"]},
     "(armed, then disarmed again)\n  safety: armed -> disarmed: armed for 40 samples (safety.arm_periods) with "
     "elbow at 3.7 rad"),
    ({"state": "disarmed", "left_active_at_s": None, "disarmed_while_armed_at_s": 0.1},   # over ROS: the rows only
     "never active: nothing was tracked (armed, then disarmed again at 0.1 s: the bridge's log says why)"),
])
def test_the_metrics_table_says_what_the_safety_layer_did(safety, says):
    from neural_block_control.app.output import metrics_table

    joint = {"rms_tracking_error_rad": 0.0, "max_abs_tracking_error_rad": 0.0, "rms_identification_error_rad": math.nan,
             "peak_abs_effort_nm": 0.0, "effort_limit_nm": 1.0, "saturated_fraction": 0.0}
    metrics = {"joints": {"j": joint}, "steps": 10, "sim_time_s": 1.0, "wall_time_s": 1.0, "mode": "realtime",
               "metrics_from_s": 0.5 + safety.get("active_from_s", 0.0), "safety": safety}
    table = metrics_table(metrics)
    assert says in table, table
    assert ("never active" in table) == (safety["state"] in ("disarmed", "armed"))


def test_the_metrics_and_the_table_say_which_guard_refused_which_samples():
    """A run whose controllers refused samples counts them per joint and guard (from the
    guard_reason signal), and the table names them, worst joint first: how a run that never
    went active (its reference generators starved on an overloaded host) says why."""
    from neural_block_control.app.output import metrics_table
    from neural_block_control.loop.series import from_rows

    n = 6
    ones, zeros = np.ones(n), np.zeros(n)
    reason = {"a": np.array([0, 5, 5, 12, 0, math.nan]), "b": zeros, "c": np.array([5, 5, 5, 5, 0, 0])}
    signals = {j: {"reference": zeros, "position": zeros, "tracking_error": zeros, "effort": zeros,
                   "saturated": zeros, "refused": (r > 0).astype(float), "guard_reason": r} for j, r in reason.items()}
    signals["ct"] = {"reference": zeros, "position": zeros, "tracking_error": zeros, "effort": zeros,
                     "saturated": zeros, "refused": ones}   # a controller that reports no reason
    series = from_rows(list(signals), 0.5, signals, np.zeros((n, 4)))
    assert series.refusal_reasons() == {"a": {"reference_short": 2, "suspended": 1}, "c": {"reference_short": 4}}
    metrics = series.metrics(experiment="x", controller="y", mode="realtime", metrics_from=0.0,
                             effort_limits=dict.fromkeys(signals, 1.0))
    assert metrics["refusals"] == series.refusal_reasons() and metrics["refused_samples"] == 3 + 4 + n
    table = metrics_table(metrics)
    assert table.endswith("samples refused by the controllers: c reference_short 4; "
                          "a reference_short 2, suspended 1"), table
    clean = from_rows(["b"], 0.5, {"b": signals["b"]}, np.zeros((n, 1)))
    assert "refusals" not in clean.metrics(experiment="x", controller="y", mode="realtime", metrics_from=0.0,
                                           effort_limits={"b": 1.0})
